target_sources(physeme PRIVATE versions.cc)
