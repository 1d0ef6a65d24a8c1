target_sources(physeme PRIVATE sha256.cc surface.cc anatomy_spec.cc builder.cc bundle.cc info.cc)
physeme_test(model_surface_test surface_test.cc)
physeme_test(model_builder_test builder_test.cc)
