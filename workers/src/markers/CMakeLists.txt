target_sources(physeme PRIVATE embedding.cc head_pose.cc)
physeme_test(markers_test markers_test.cc)
