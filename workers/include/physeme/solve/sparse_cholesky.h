// Sparse Cholesky (LLᵀ) of a symmetric positive definite matrix with CHOLMOD,
// supernodal, for the Newton systems K_FF p = f.
//
// Input: the UPPER triangle of the matrix as an Eigen column-major compressed
// sparse matrix with int indices (fem::StiffnessMatrix), which CHOLMOD reads
// in place (stype = 1, no copy). Analyze() orders and builds the symbolic
// factor once per sparsity pattern; Factorize() redoes only the numeric part
// (the pattern must be the analyzed one). Solve() solves for a dense block of
// right-hand sides in ONE cholmod_solve call — much faster than one call per
// column (DESIGN §3: 42 separate back-solves cost a factorization).
//
// Factorize() returns false (and the factor is unusable) when the matrix is
// not positive definite; it never throws for that. CHOLMOD's BLAS is whatever
// libblas.so.3 resolves to (install OpenBLAS); the first SparseCholesky of a
// process sets OpenBLAS to one thread (parallelism is TBB's, see
// sparse_cholesky.cc) unless OPENBLAS_NUM_THREADS is set.
//
// Not thread-safe: one instance per thread. Movable, not copyable.
#pragma once

#include <Eigen/Core>
#include <Eigen/SparseCore>
#include <cstdint>
#include <memory>

namespace physeme::solve {

using UpperSparse = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;

class SparseCholesky {
 public:
  SparseCholesky();
  ~SparseCholesky();
  SparseCholesky(SparseCholesky&&) noexcept;
  SparseCholesky& operator=(SparseCholesky&&) noexcept;
  SparseCholesky(const SparseCholesky&) = delete;
  SparseCholesky& operator=(const SparseCholesky&) = delete;

  // Symbolic analysis (fill-reducing ordering + supernodal structure).
  // Throws std::invalid_argument if `upper` is not square and compressed,
  // std::runtime_error if CHOLMOD fails (out of memory).
  void Analyze(const UpperSparse& upper);
  bool analyzed() const;

  // Numeric factorization of a matrix with the analyzed pattern. Returns
  // false if it is not positive definite. Analyzes first if needed.
  bool Factorize(const UpperSparse& upper);
  bool factorized() const;

  // X = A⁻¹ B, B is n × k (any k ≥ 1), in one call. Requires factorized().
  Eigen::MatrixXd Solve(const Eigen::MatrixXd& rhs) const;

  int rows() const;
  // Non-zeros of L (0 before Analyze).
  int64_t factor_nonzeros() const;
  // Wall time of the last Analyze / Factorize, seconds.
  double analyze_seconds() const;
  double factorize_seconds() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace physeme::solve
