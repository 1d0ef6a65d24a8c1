#include "physeme/material/fiber.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <random>
#include <vector>

namespace physeme::material {
namespace {

const FiberParams kParams;

double RelativeError(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return (a - b).norm() / std::max(b.norm(), 1e-300);
}

TEST(FiberTest, CurvesMatchTheSpecAndAreC1WithConsistentIntegrals) {
  EXPECT_DOUBLE_EQ(ActiveForceLength(0.0).value, 1.0);
  EXPECT_NEAR(ActiveForceLength(0.4).value, 1.0 / 3.0, 1e-12);
  EXPECT_NEAR(ActiveForceLength(-0.39999999).value, 1.0 / 3.0, 1e-6);
  EXPECT_DOUBLE_EQ(ActiveForceLength(0.7).value, 0.0);
  EXPECT_DOUBLE_EQ(PassiveForceLength(-0.1, kParams).value, 0.0);
  EXPECT_NEAR(PassiveForceLength(0.2, kParams).value, 0.05 * (std::exp(6.6 * 0.2) - 1.0), 1e-15);
  const double h = 1e-7;
  for (double e = -0.75; e < 0.75; e += 0.0123) {
    for (int which = 0; which < 2; ++which) {
      auto curve = [&](double x) {
        return which == 0 ? ActiveForceLength(x) : PassiveForceLength(x, kParams);
      };
      const CurvePoint c = curve(e);
      EXPECT_NEAR((curve(e + h).integral - curve(e - h).integral) / (2 * h), c.value, 1e-7)
          << which << " at " << e;
      EXPECT_NEAR((curve(e + h).value - curve(e - h).value) / (2 * h), c.slope, 1e-5)
          << which << " at " << e;
    }
  }
  // C¹ at the joins.
  for (double e : {-0.6, -0.4, 0.4, 0.6}) {
    EXPECT_NEAR(ActiveForceLength(e - 1e-9).value, ActiveForceLength(e + 1e-9).value, 1e-7);
    EXPECT_NEAR(ActiveForceLength(e - 1e-9).slope, ActiveForceLength(e + 1e-9).slope, 1e-7);
  }
  EXPECT_NEAR(PassiveForceLength(0.4 - 1e-9, kParams).slope,
              PassiveForceLength(0.4 + 1e-9, kParams).slope, 1e-6);
}

struct Sample {
  Eigen::Matrix3d f;
  Eigen::Vector3d d;
  double activation;
};

// Random F (some inverted) and fiber directions, keeping the fiber strain
// away from the kinks (0 passive; the active joins are C¹ so they are fine).
std::vector<Sample> Samples() {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-0.3, 0.3), a(0.0, 1.0);
  std::normal_distribution<double> n;
  std::vector<Sample> out;
  while (out.size() < 16) {
    Sample s;
    s.f = Eigen::Matrix3d::Identity();
    for (int i = 0; i < 9; ++i) s.f(i / 3, i % 3) += u(rng);
    if (out.size() % 3 == 1) s.f.row(out.size() % 3) *= -1.0;  // inverted, det < 0
    s.d = Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
    s.activation = a(rng);
    const double strain = (s.f * s.d).norm() - 1.0;
    if (std::abs(strain) < 1e-3 || std::abs(strain + 0.6) < 1e-3 || strain < -0.58) continue;
    out.push_back(s);
  }
  return out;
}

TEST(FiberTest, StressMatchesEnergyAndHessianMatchesStress) {
  const double h = 1e-6;
  for (const Sample& s : Samples()) {
    auto eval = [&](const Eigen::Matrix3d& f, HessianKind kind) {
      return EvaluateFiber(kParams, f, s.d, s.activation, 1.0, kind);
    };
    const KernelResult r = eval(s.f, HessianKind::kExact);
    Eigen::Matrix3d fd_stress;
    Matrix9d fd_hessian;
    for (int k = 0; k < 9; ++k) {
      Eigen::Matrix3d fp = s.f, fm = s.f;
      fp(k / 3, k % 3) += h;
      fm(k / 3, k % 3) -= h;
      const KernelResult rp = eval(fp, HessianKind::kNone), rm = eval(fm, HessianKind::kNone);
      fd_stress(k / 3, k % 3) = (rp.energy - rm.energy) / (2 * h);
      fd_hessian.col(k) = (Vec(rp.stress) - Vec(rm.stress)) / (2 * h);
    }
    EXPECT_LT(RelativeError(r.stress, fd_stress), 1e-6);
    EXPECT_LT(RelativeError(r.hessian, fd_hessian), 1e-6);
    EXPECT_LT((r.hessian - r.hessian.transpose()).norm(), 1e-12 * r.hessian.norm());
  }
}

TEST(FiberTest, ProjectedHessianIsPsdAndTheEigenClamp) {
  for (const Sample& s : Samples()) {
    const KernelResult exact = EvaluateFiber(kParams, s.f, s.d, s.activation, 1.0, HessianKind::kExact);
    const KernelResult proj =
        EvaluateFiber(kParams, s.f, s.d, s.activation, 1.0, HessianKind::kProjected);
    Eigen::SelfAdjointEigenSolver<Matrix9d> eig(exact.hessian);
    const Matrix9d reference = eig.eigenvectors() *
                               eig.eigenvalues().cwiseMax(0.0).asDiagonal() *
                               eig.eigenvectors().transpose();
    const double scale = kParams.sigma_max;
    EXPECT_LT((proj.hessian - reference).norm(), 1e-9 * scale);
    EXPECT_EQ(proj.projection_changed, eig.eigenvalues().minCoeff() < -1e-9 * scale);
    EXPECT_GE(Eigen::SelfAdjointEigenSolver<Matrix9d>(proj.hessian).eigenvalues().minCoeff(),
              -1e-9 * scale);
  }
}

TEST(FiberTest, RestAndRigidMotionAtZeroActivationAreStressFree) {
  std::mt19937 rng(9);
  std::normal_distribution<double> n;
  for (int s = 0; s < 5; ++s) {
    const Eigen::Matrix3d r =
        Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized().toRotationMatrix();
    const Eigen::Vector3d d = Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
    const KernelResult k = EvaluateFiber(kParams, r, d, 0.0, 1.0, HessianKind::kNone);
    EXPECT_NEAR(k.energy, 0.0, 1e-9);
    EXPECT_LT(k.stress.norm(), 1e-9);
    // With activation, energy is rotation invariant: W(R F) = W(F).
    const Eigen::Matrix3d f = Eigen::Vector3d(1.1, 0.9, 1.0).asDiagonal();
    EXPECT_NEAR(EvaluateFiber(kParams, r * f, d, 0.7, 1.0, HessianKind::kNone).energy,
                EvaluateFiber(kParams, f, d, 0.7, 1.0, HessianKind::kNone).energy, 1e-9);
  }
}

TEST(FiberTest, ActivationEntersLinearly) {
  for (const Sample& s : Samples()) {
    const KernelResult full = EvaluateFiber(kParams, s.f, s.d, s.activation, 1.0, HessianKind::kExact);
    const KernelResult passive = EvaluateFiber(kParams, s.f, s.d, 0.0, 1.0, HessianKind::kExact);
    const KernelResult unit = EvaluateFiber(kParams, s.f, s.d, 1.0, 0.0, HessianKind::kExact);
    EXPECT_NEAR(full.energy, passive.energy + s.activation * unit.energy, 1e-9 * kParams.sigma_max);
    EXPECT_LT((full.stress - passive.stress - s.activation * unit.stress).norm(),
              1e-9 * kParams.sigma_max);
  }
}

TEST(FiberTest, CollapsedFiberIsFiniteAndStressFree) {
  const Eigen::Matrix3d f = Eigen::Matrix3d::Zero();
  const KernelResult k =
      EvaluateFiber(kParams, f, Eigen::Vector3d::UnitX(), 1.0, 1.0, HessianKind::kProjected);
  EXPECT_TRUE(std::isfinite(k.energy));
  EXPECT_TRUE(k.stress.isZero());
  EXPECT_TRUE(k.hessian.isZero());
}

}  // namespace
}  // namespace physeme::material
