target_sources(physeme PRIVATE contact_equilibrium.cc face_model.cc shard_solver.cc)
physeme_test(inverse_test inverse_test.cc)
