#include "physeme/material/element.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <random>

#include "physeme/material/fiber.h"
#include "physeme/material/mooney_rivlin.h"

namespace physeme::material {
namespace {

struct Tet {
  TetNodes rest;
  Eigen::Matrix3d dm_inverse;
  double volume;
};

Tet MakeTet() {
  Tet t;
  t.rest << 0.0, 0.0, 0.0, 0.01, 0.001, 0.0, 0.002, 0.012, 0.001, 0.001, 0.002, 0.009;
  Eigen::Matrix3d dm;
  for (int c = 0; c < 3; ++c) dm.col(c) = (t.rest.row(c + 1) - t.rest.row(0)).transpose();
  t.dm_inverse = dm.inverse();
  t.volume = dm.determinant() / 6.0;
  return t;
}

const MooneyRivlinParams kMr;
const FiberParams kFiber;
const Eigen::Vector3d kDir = Eigen::Vector3d(1.0, 0.3, 0.2).normalized();

// Element energy of MR + fiber at activation 0.6.
double Energy(const Tet& t, const TetNodes& x) {
  const Eigen::Matrix3d f = DeformationGradient(x, t.dm_inverse);
  return t.volume * (EvaluateMooneyRivlin(kMr, f, HessianKind::kNone).energy +
                     EvaluateFiber(kFiber, f, kDir, 0.6, 1.0, HessianKind::kNone).energy);
}

Vector12d Forces(const Tet& t, const TetNodes& x) {
  const Eigen::Matrix3d f = DeformationGradient(x, t.dm_inverse);
  const Eigen::Matrix3d p = EvaluateMooneyRivlin(kMr, f, HessianKind::kNone).stress +
                            EvaluateFiber(kFiber, f, kDir, 0.6, 1.0, HessianKind::kNone).stress;
  return ElementForces(p, t.dm_inverse, t.volume);
}

TetNodes Deformed(const Tet& t, int seed, bool invert) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-0.003, 0.003);
  TetNodes x = t.rest;
  for (int i = 0; i < 12; ++i) x(i / 3, i % 3) += u(rng);
  if (invert) x.row(3) = x.row(0) - 0.5 * (x.row(3) - x.row(0));  // push node 3 through
  return x;
}

TEST(ElementTest, ForcesAndStiffnessMatchFiniteDifferences) {
  const Tet t = MakeTet();
  const double h = 1e-8;  // metres; the tet is ~1 cm
  for (int s = 0; s < 6; ++s) {
    const TetNodes x = Deformed(t, s, s % 2 == 1);
    if (s % 2 == 1) {
      ASSERT_LT(DeformationGradient(x, t.dm_inverse).determinant(), 0.0);
    }
    const Vector12d f = Forces(t, x);
    const Eigen::Matrix3d fgrad = DeformationGradient(x, t.dm_inverse);
    const Matrix9d hess = EvaluateMooneyRivlin(kMr, fgrad, HessianKind::kExact).hessian +
                          EvaluateFiber(kFiber, fgrad, kDir, 0.6, 1.0, HessianKind::kExact).hessian;
    const Matrix12d k = ElementStiffness(hess, t.dm_inverse, t.volume);
    Vector12d fd_f;
    Matrix12d fd_k;
    for (int i = 0; i < 12; ++i) {
      TetNodes xp = x, xm = x;
      xp(i / 3, i % 3) += h;
      xm(i / 3, i % 3) -= h;
      fd_f(i) = -(Energy(t, xp) - Energy(t, xm)) / (2 * h);
      fd_k.col(i) = -(Forces(t, xp) - Forces(t, xm)) / (2 * h);
    }
    EXPECT_LT((f - fd_f).norm() / fd_f.norm(), 1e-6) << "sample " << s;
    EXPECT_LT((k - fd_k).norm() / fd_k.norm(), 1e-6) << "sample " << s;
    EXPECT_LT((k - k.transpose()).norm(), 1e-12 * k.norm());
  }
}

TEST(ElementTest, RigidMotionGivesZeroForceAndBalancedForcesOtherwise) {
  const Tet t = MakeTet();
  const Eigen::Matrix3d r = Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  TetNodes x;
  for (int n = 0; n < 4; ++n)
    x.row(n) = (r * t.rest.row(n).transpose() + Eigen::Vector3d(0.1, -0.2, 0.3)).transpose();
  const Eigen::Matrix3d f = DeformationGradient(x, t.dm_inverse);
  const Vector12d forces = ElementForces(EvaluateMooneyRivlin(kMr, f, HessianKind::kNone).stress +
                                             EvaluateFiber(kFiber, f, kDir, 0.0, 1.0, HessianKind::kNone).stress,
                                         t.dm_inverse, t.volume);
  EXPECT_LT(forces.norm(), 1e-12);
  EXPECT_NEAR(Energy(t, t.rest) - t.volume * EvaluateFiber(kFiber, Eigen::Matrix3d::Identity(), kDir, 0.6,
                                                           1.0, HessianKind::kNone).energy,
              0.0, 1e-15);
  // A general deformation: forces sum to zero and exert no net torque.
  const TetNodes y = Deformed(t, 42, false);
  const Vector12d g = Forces(t, y);
  Eigen::Vector3d sum = Eigen::Vector3d::Zero(), torque = Eigen::Vector3d::Zero();
  for (int n = 0; n < 4; ++n) {
    sum += g.segment<3>(3 * n);
    torque += y.row(n).transpose().cross(g.segment<3>(3 * n));
  }
  EXPECT_LT(sum.norm(), 1e-12 * g.norm());
  EXPECT_LT(torque.norm(), 1e-12 * g.norm());
}

}  // namespace
}  // namespace physeme::material
