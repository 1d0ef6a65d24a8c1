target_sources(physeme PRIVATE jaw.cc sliding.cc pressure.cc assembler.cc)
physeme_test(jaw_test jaw_test.cc)
physeme_test(assembler_test assembler_test.cc)
