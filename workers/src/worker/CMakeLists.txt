target_sources(physeme PRIVATE server.cc simulation.cc)
physeme_test(server_test server_test.cc)
