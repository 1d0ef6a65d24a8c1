target_sources(physeme PRIVATE sparse_cholesky.cc newton.cc)
physeme_test(sparse_cholesky_test sparse_cholesky_test.cc)
physeme_test(newton_test newton_test.cc)
physeme_test(sensitivity_test sensitivity_test.cc)
