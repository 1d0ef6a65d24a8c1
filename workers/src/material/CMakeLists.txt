target_sources(physeme PRIVATE mooney_rivlin.cc fiber.cc element.cc)
physeme_test(mooney_rivlin_test mooney_rivlin_test.cc)
physeme_test(fiber_test fiber_test.cc)
physeme_test(element_test element_test.cc)
