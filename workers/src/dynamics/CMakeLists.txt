target_sources(physeme PRIVATE dynamics.cc)
physeme_test(dynamics_test dynamics_test.cc)
