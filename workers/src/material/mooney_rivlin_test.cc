#include "physeme/material/mooney_rivlin.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <random>
#include <vector>

namespace physeme::material {
namespace {

Eigen::Matrix3d RandomRotation(std::mt19937* rng) {
  std::normal_distribution<double> n;
  Eigen::Quaterniond q(n(*rng), n(*rng), n(*rng), n(*rng));
  return q.normalized().toRotationMatrix();
}

// Deformation gradients that exercise every regime: moderate, large, inverted
// (det < 0), strongly inverted into the Taylor region (J < j_min), near rest.
std::vector<Eigen::Matrix3d> TestGradients() {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-0.35, 0.35);
  std::vector<Eigen::Matrix3d> fs;
  for (int s = 0; s < 6; ++s) {
    Eigen::Matrix3d f = Eigen::Matrix3d::Identity();
    for (int i = 0; i < 9; ++i) f(i / 3, i % 3) += u(rng);
    fs.push_back(f);
    Eigen::Matrix3d inverted = f;
    inverted.row(s % 3) *= -1.0;  // det < 0
    fs.push_back(inverted);
  }
  fs.push_back(RandomRotation(&rng) * Eigen::Vector3d(1.3, 0.8, -0.05).asDiagonal() *
               RandomRotation(&rng));  // J ≈ −0.05 < j_min, inverted
  fs.push_back(RandomRotation(&rng) * Eigen::Vector3d(0.5, 0.4, 0.2).asDiagonal() *
               RandomRotation(&rng));  // J = 0.04 < j_min, not inverted
  fs.push_back(Eigen::Vector3d(1.0, 1.0, -1.0).asDiagonal());  // mirror
  for (const auto& f : fs) EXPECT_GT(std::abs(f.determinant() - 0.1), 1e-3);
  return fs;
}

double RelativeError(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return (a - b).norm() / std::max(b.norm(), 1e-300);
}

const MooneyRivlinParams kParams;

TEST(MooneyRivlinTest, ParamsValidate) {
  std::string why;
  EXPECT_TRUE(kParams.IsValid(&why)) << why;
  MooneyRivlinParams bad;
  bad.j_min = 0.0;
  EXPECT_FALSE(bad.IsValid(&why));
  bad = MooneyRivlinParams();
  bad.kappa = -1.0;
  EXPECT_FALSE(bad.IsValid(&why));
}

TEST(MooneyRivlinTest, StressMatchesEnergyFiniteDifferences) {
  const double h = 1e-6;
  for (const auto& f : TestGradients()) {
    const KernelResult r = EvaluateMooneyRivlin(kParams, f, HessianKind::kNone);
    ASSERT_TRUE(std::isfinite(r.energy));
    Eigen::Matrix3d fd;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        Eigen::Matrix3d fp = f, fm = f;
        fp(i, j) += h;
        fm(i, j) -= h;
        fd(i, j) = (EvaluateMooneyRivlin(kParams, fp, HessianKind::kNone).energy -
                    EvaluateMooneyRivlin(kParams, fm, HessianKind::kNone).energy) /
                   (2 * h);
      }
    EXPECT_LT(RelativeError(r.stress, fd), 1e-6) << "F =\n" << f;
  }
}

TEST(MooneyRivlinTest, ExactHessianMatchesStressFiniteDifferences) {
  const double h = 1e-6;
  for (const auto& f : TestGradients()) {
    const KernelResult r = EvaluateMooneyRivlin(kParams, f, HessianKind::kExact);
    Matrix9d fd;
    for (int k = 0; k < 9; ++k) {
      Eigen::Matrix3d fp = f, fm = f;
      fp(k / 3, k % 3) += h;
      fm(k / 3, k % 3) -= h;
      fd.col(k) = (Vec(EvaluateMooneyRivlin(kParams, fp, HessianKind::kNone).stress) -
                   Vec(EvaluateMooneyRivlin(kParams, fm, HessianKind::kNone).stress)) /
                  (2 * h);
    }
    EXPECT_LT(RelativeError(r.hessian, fd), 1e-6) << "F =\n" << f;
    EXPECT_LT((r.hessian - r.hessian.transpose()).norm(), 1e-12 * r.hessian.norm());
  }
}

TEST(MooneyRivlinTest, RigidMotionHasZeroEnergyAndStress) {
  std::mt19937 rng(3);
  for (int s = 0; s < 5; ++s) {
    const KernelResult r =
        EvaluateMooneyRivlin(kParams, RandomRotation(&rng), HessianKind::kNone);
    EXPECT_NEAR(r.energy, 0.0, 1e-9);
    EXPECT_LT(r.stress.norm(), 1e-9);
  }
}

TEST(MooneyRivlinTest, ProjectedHessianIsTheNearestPsdMatrix) {
  for (const auto& f : TestGradients()) {
    const KernelResult exact = EvaluateMooneyRivlin(kParams, f, HessianKind::kExact);
    const KernelResult proj = EvaluateMooneyRivlin(kParams, f, HessianKind::kProjected);
    Eigen::SelfAdjointEigenSolver<Matrix9d> eig(exact.hessian);
    const Eigen::Matrix<double, 9, 1> clamped = eig.eigenvalues().cwiseMax(0.0);
    const Matrix9d reference =
        eig.eigenvectors() * clamped.asDiagonal() * eig.eigenvectors().transpose();
    const double scale = eig.eigenvalues().cwiseAbs().maxCoeff();
    EXPECT_LT((proj.hessian - reference).norm(), 1e-9 * scale) << "F =\n" << f;
    EXPECT_EQ(proj.projection_changed, eig.eigenvalues().minCoeff() < -1e-10 * scale);
    Eigen::SelfAdjointEigenSolver<Matrix9d> peig(proj.hessian);
    EXPECT_GE(peig.eigenvalues().minCoeff(), -1e-9 * scale);
    EXPECT_DOUBLE_EQ(proj.energy, exact.energy);
  }
}

TEST(MooneyRivlinTest, ProjectionLeavesAPositiveDefiniteHessianAlone) {
  std::mt19937 rng(11);
  const Eigen::Matrix3d f = RandomRotation(&rng) * Eigen::Vector3d(1.2, 1.1, 1.05).asDiagonal() *
                            RandomRotation(&rng);
  const KernelResult exact = EvaluateMooneyRivlin(kParams, f, HessianKind::kExact);
  const KernelResult proj = EvaluateMooneyRivlin(kParams, f, HessianKind::kProjected);
  EXPECT_FALSE(proj.projection_changed);
  EXPECT_LT((proj.hessian - exact.hessian).norm(), 1e-12 * exact.hessian.norm());
}

TEST(MooneyRivlinTest, InvertedElementGetsFiniteRestoringStress) {
  for (double j3 : {-0.5, -0.05, 0.02}) {
    const Eigen::Matrix3d f = Eigen::Vector3d(1.0, 1.0, j3).asDiagonal();
    const KernelResult r = EvaluateMooneyRivlin(kParams, f, HessianKind::kProjected);
    ASSERT_TRUE(std::isfinite(r.energy));
    ASSERT_TRUE(r.stress.allFinite());
    ASSERT_TRUE(r.hessian.allFinite());
    // Moving F along ∂J/∂F = e3 e3ᵀ (increasing J) lowers the energy.
    EXPECT_LT(r.stress(2, 2), 0.0) << "J = " << j3;
  }
}

}  // namespace
}  // namespace physeme::material
