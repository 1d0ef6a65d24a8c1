target_sources(physeme PRIVATE tet_mesh.cc generators.cc)
physeme_test(tet_mesh_test tet_mesh_test.cc)
