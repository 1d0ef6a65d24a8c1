#include "physeme/solve/sparse_cholesky.h"

#include <dlfcn.h>
#include <suitesparse/cholmod.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <stdexcept>

namespace physeme::solve {
namespace {

// CHOLMOD's supernodal kernels call BLAS, and OpenBLAS would start a thread
// per core of its own next to the TBB threads that assemble K; every physeme
// binary's parallelism is TBB's (the worker's --threads). The worker's
// launcher used to set OPENBLAS_NUM_THREADS=1 for it while the benchmarks ran
// with OpenBLAS's default, so they measured another configuration; now every
// binary runs the same one. (On the 2-core development machine the two were
// not told apart: three alternating 40-frame runs of physeme-bench-invert on
// the 29.8k-tet face each, medians 0.18-0.31 s per frame either way.) An
// OPENBLAS_NUM_THREADS in the environment wins; a BLAS other than OpenBLAS
// is left as it is.
void KeepBlasSingleThreaded() {
  static const bool kDone = [] {
    if (std::getenv("OPENBLAS_NUM_THREADS") != nullptr) return true;
    using SetThreads = void (*)(int);
    if (auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads")))
      set(1);
    return true;
  }();
  (void)kDone;
}

}  // namespace

struct SparseCholesky::Impl {
  cholmod_common common;
  cholmod_factor* factor = nullptr;
  int rows = 0;
  int64_t pattern_nonzeros = -1;
  bool factorized = false;
  double analyze_seconds = 0.0;
  double factorize_seconds = 0.0;

  Impl() {
    KeepBlasSingleThreaded();
    cholmod_start(&common);
    common.supernodal = CHOLMOD_SUPERNODAL;
    common.print = 0;  // Not-positive-definite is an answer here, not a warning.
    common.final_ll = 1;
  }
  ~Impl() {
    if (factor != nullptr) cholmod_free_factor(&factor, &common);
    cholmod_finish(&common);
  }

  // A read-only CHOLMOD view of the Eigen matrix (no copy).
  static cholmod_sparse View(const UpperSparse& upper) {
    cholmod_sparse a;
    std::memset(&a, 0, sizeof(a));
    a.nrow = static_cast<size_t>(upper.rows());
    a.ncol = static_cast<size_t>(upper.cols());
    a.nzmax = static_cast<size_t>(upper.nonZeros());
    a.p = const_cast<int*>(upper.outerIndexPtr());
    a.i = const_cast<int*>(upper.innerIndexPtr());
    a.x = const_cast<double*>(upper.valuePtr());
    a.stype = 1;
    a.itype = CHOLMOD_INT;
    a.xtype = CHOLMOD_REAL;
    a.dtype = CHOLMOD_DOUBLE;
    a.sorted = 1;
    a.packed = 1;
    return a;
  }
};

SparseCholesky::SparseCholesky() : impl_(std::make_unique<Impl>()) {}
SparseCholesky::~SparseCholesky() = default;
SparseCholesky::SparseCholesky(SparseCholesky&&) noexcept = default;
SparseCholesky& SparseCholesky::operator=(SparseCholesky&&) noexcept = default;

void SparseCholesky::Analyze(const UpperSparse& upper) {
  if (upper.rows() != upper.cols() || !upper.isCompressed() || upper.rows() == 0) {
    throw std::invalid_argument("SparseCholesky: matrix must be square, non-empty and compressed");
  }
  const auto start = std::chrono::steady_clock::now();
  if (impl_->factor != nullptr) cholmod_free_factor(&impl_->factor, &impl_->common);
  cholmod_sparse a = Impl::View(upper);
  impl_->factor = cholmod_analyze(&a, &impl_->common);
  if (impl_->factor == nullptr) throw std::runtime_error("SparseCholesky: cholmod_analyze failed");
  impl_->rows = static_cast<int>(upper.rows());
  impl_->pattern_nonzeros = upper.nonZeros();
  impl_->factorized = false;
  impl_->analyze_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

bool SparseCholesky::analyzed() const { return impl_->factor != nullptr; }
bool SparseCholesky::factorized() const { return impl_->factorized; }
int SparseCholesky::rows() const { return impl_->rows; }

bool SparseCholesky::Factorize(const UpperSparse& upper) {
  if (impl_->factor == nullptr || upper.rows() != impl_->rows ||
      upper.nonZeros() != impl_->pattern_nonzeros) {
    Analyze(upper);
  }
  const auto start = std::chrono::steady_clock::now();
  cholmod_sparse a = Impl::View(upper);
  const int ok = cholmod_factorize(&a, impl_->factor, &impl_->common);
  impl_->factorized = ok && impl_->common.status == CHOLMOD_OK &&
                      impl_->factor->minor == static_cast<size_t>(impl_->rows);
  impl_->factorize_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return impl_->factorized;
}

Eigen::MatrixXd SparseCholesky::Solve(const Eigen::MatrixXd& rhs) const {
  if (!impl_->factorized) throw std::logic_error("SparseCholesky::Solve before a successful Factorize");
  if (rhs.rows() != impl_->rows) throw std::invalid_argument("SparseCholesky::Solve: wrong rhs rows");
  if (rhs.cols() == 0) return Eigen::MatrixXd(rhs.rows(), 0);
  cholmod_dense b;
  std::memset(&b, 0, sizeof(b));
  b.nrow = static_cast<size_t>(rhs.rows());
  b.ncol = static_cast<size_t>(rhs.cols());
  b.nzmax = b.nrow * b.ncol;
  b.d = b.nrow;
  b.x = const_cast<double*>(rhs.data());
  b.xtype = CHOLMOD_REAL;
  b.dtype = CHOLMOD_DOUBLE;
  cholmod_dense* x = cholmod_solve(CHOLMOD_A, impl_->factor, &b, &impl_->common);
  if (x == nullptr) throw std::runtime_error("SparseCholesky: cholmod_solve failed");
  Eigen::MatrixXd out = Eigen::Map<const Eigen::MatrixXd>(static_cast<const double*>(x->x),
                                                         rhs.rows(), rhs.cols());
  cholmod_free_dense(&x, &impl_->common);
  return out;
}

int64_t SparseCholesky::factor_nonzeros() const {
  if (impl_->factor == nullptr) return 0;
  const cholmod_factor* l = impl_->factor;
  if (l->is_super) {
    // Supernodal: Σ over supernodes of (rows × columns).
    const int* super = static_cast<const int*>(l->super);
    const int* pi = static_cast<const int*>(l->pi);
    int64_t nnz = 0;
    for (size_t s = 0; s < l->nsuper; ++s)
      nnz += static_cast<int64_t>(pi[s + 1] - pi[s]) * (super[s + 1] - super[s]);
    return nnz;
  }
  return static_cast<int64_t>(impl_->common.lnz);
}

double SparseCholesky::analyze_seconds() const { return impl_->analyze_seconds; }
double SparseCholesky::factorize_seconds() const { return impl_->factorize_seconds; }

}  // namespace physeme::solve
