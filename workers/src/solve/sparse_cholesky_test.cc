#include "physeme/solve/sparse_cholesky.h"

#include <dlfcn.h>
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <cstdlib>
#include <random>
#include <stdexcept>
#include <vector>

namespace physeme::solve {
namespace {

// Upper triangle of a random sparse SPD matrix (diagonally dominant).
UpperSparse RandomSpd(int n, double shift, int seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::uniform_int_distribution<int> pick(0, n - 1);
  std::vector<Eigen::Triplet<double>> t;
  Eigen::VectorXd row_sum = Eigen::VectorXd::Zero(n);
  for (int k = 0; k < 4 * n; ++k) {
    int i = pick(rng), j = pick(rng);
    if (i == j) continue;
    if (i > j) std::swap(i, j);
    const double v = u(rng);
    t.emplace_back(i, j, v);
    row_sum(i) += std::abs(v);
    row_sum(j) += std::abs(v);
  }
  for (int i = 0; i < n; ++i) t.emplace_back(i, i, row_sum(i) + shift);
  UpperSparse a(n, n);
  a.setFromTriplets(t.begin(), t.end());
  a.makeCompressed();
  return a;
}

Eigen::MatrixXd Full(const UpperSparse& upper) {
  const Eigen::MatrixXd u = Eigen::MatrixXd(upper);
  Eigen::MatrixXd full = u + u.transpose();
  full.diagonal() = u.diagonal();
  return full;
}

TEST(SparseCholeskyTest, BlockSolveMatchesDenseAndColumnByColumn) {
  const UpperSparse a = RandomSpd(300, 1.0, 1);
  SparseCholesky chol;
  ASSERT_TRUE(chol.Factorize(a));
  EXPECT_TRUE(chol.analyzed());
  EXPECT_GT(chol.factor_nonzeros(), 0);
  const Eigen::MatrixXd dense = Full(a);
  const Eigen::MatrixXd b = Eigen::MatrixXd::Random(300, 42);
  const Eigen::MatrixXd x = chol.Solve(b);
  EXPECT_LT((dense * x - b).norm() / b.norm(), 1e-12);
  for (int c : {0, 17, 41}) {
    const Eigen::MatrixXd one = chol.Solve(b.col(c));
    EXPECT_LT((one - x.col(c)).norm(), 1e-12 * x.col(c).norm());
  }
  EXPECT_LT((x - dense.llt().solve(b)).norm(), 1e-10 * x.norm());
}

TEST(SparseCholeskyTest, RefactorsWithNewValuesOnTheSamePattern) {
  UpperSparse a = RandomSpd(120, 1.0, 2);
  SparseCholesky chol;
  chol.Analyze(a);
  ASSERT_TRUE(chol.Factorize(a));
  for (int k = 0; k < a.nonZeros(); ++k) a.valuePtr()[k] *= 2.0;
  ASSERT_TRUE(chol.Factorize(a));
  const Eigen::MatrixXd dense = Full(a);
  const Eigen::VectorXd b = Eigen::VectorXd::Random(120);
  EXPECT_LT((dense * chol.Solve(b) - b).norm(), 1e-12 * b.norm());
}

TEST(SparseCholeskyTest, ReportsNotPositiveDefinite) {
  UpperSparse a = RandomSpd(50, 1.0, 3);
  a.coeffRef(10, 10) = -5.0;
  SparseCholesky chol;
  EXPECT_FALSE(chol.Factorize(a));
  EXPECT_FALSE(chol.factorized());
  EXPECT_THROW(chol.Solve(Eigen::VectorXd::Ones(50)), std::logic_error);
  // Recovers on the next good matrix.
  EXPECT_TRUE(chol.Factorize(RandomSpd(50, 1.0, 3)));
}

TEST(SparseCholeskyTest, RejectsBadShapes) {
  SparseCholesky chol;
  UpperSparse empty;
  EXPECT_THROW(chol.Analyze(empty), std::invalid_argument);
  ASSERT_TRUE(chol.Factorize(RandomSpd(10, 1.0, 4)));
  EXPECT_THROW(chol.Solve(Eigen::VectorXd::Ones(11)), std::invalid_argument);
}


// The build installs OpenBLAS (deploy/setup.sh), so in CI neither skip may
// happen: there the test fails instead.
TEST(SparseCholeskyTest, KeepsOpenBlasSingleThreaded) {
  using GetThreads = int (*)();
  auto get = reinterpret_cast<GetThreads>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"));
  const bool in_ci = std::getenv("CI") != nullptr;
  if (get == nullptr) {
    if (in_ci) FAIL() << "libblas.so.3 is not OpenBLAS in CI";
    GTEST_SKIP() << "libblas.so.3 is not OpenBLAS";
  }
  if (std::getenv("OPENBLAS_NUM_THREADS") != nullptr) {
    if (in_ci) FAIL() << "OPENBLAS_NUM_THREADS is set in CI";
    GTEST_SKIP() << "OPENBLAS_NUM_THREADS is set: the environment's choice wins";
  }
  SparseCholesky cholesky;
  EXPECT_EQ(get(), 1);
}

}  // namespace
}  // namespace physeme::solve
