target_sources(physeme PRIVATE delimited.cc)
physeme_test(delimited_test delimited_test.cc)
