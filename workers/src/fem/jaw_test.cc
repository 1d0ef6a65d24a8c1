#include "physeme/fem/jaw.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>

namespace physeme::fem {
namespace {

JawFrame Frame() {
  JawFrame f;
  f.tmj_point = Eigen::Vector3d(0.0, 0.02, -0.05);
  f.tmj_axis = Eigen::Vector3d(1.0, 0.0, 0.0);
  f.slide_direction = Eigen::Vector3d(0.0, -0.3, 1.0).normalized();
  f.condyle_distance = 0.1;
  return f;
}

TEST(JawTest, ValidatesFrame) {
  std::string why;
  EXPECT_TRUE(Frame().IsValid(&why)) << why;
  JawFrame bad = Frame();
  bad.slide_direction = Eigen::Vector3d(1.0, 0.0, 0.0);
  EXPECT_FALSE(bad.IsValid(&why));
  bad = Frame();
  bad.condyle_distance = 0.0;
  EXPECT_FALSE(bad.IsValid(&why));
}

TEST(JawTest, RestPoseIsIdentityAndMotionIsRigid) {
  const JawFrame f = Frame();
  const Eigen::Vector3d a(0.01, -0.03, 0.06), b(-0.02, -0.05, 0.04);
  EXPECT_LT((JawPosition(f, Eigen::Vector3d::Zero(), a) - a).norm(), 1e-15);
  const Eigen::Vector3d theta(0.2, 0.004, -0.002);
  EXPECT_NEAR((JawPosition(f, theta, a) - JawPosition(f, theta, b)).norm(), (a - b).norm(), 1e-14);
}

TEST(JawTest, TransformIsTheRigidMotionOfEveryPoint) {
  const JawFrame f = Frame();
  const Eigen::Vector3d theta(0.2, 0.004, -0.002);
  const Eigen::Isometry3d t = JawTransform(f, theta);
  EXPECT_LT((t.linear().transpose() * t.linear() - Eigen::Matrix3d::Identity()).norm(), 1e-14);
  EXPECT_NEAR(t.linear().determinant(), 1.0, 1e-14);
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(0.01, -0.03, 0.06), Eigen::Vector3d(-0.02, -0.05, 0.04)})
    EXPECT_LT((t * p - JawPosition(f, theta, p)).norm(), 1e-15);
}

TEST(JawTest, CondylesSlideByTheirOwnParameterToFirstOrder) {
  const JawFrame f = Frame();
  const Eigen::Vector3d left = f.tmj_point + 0.5 * f.condyle_distance * f.tmj_axis;
  const Eigen::Vector3d right = f.tmj_point - 0.5 * f.condyle_distance * f.tmj_axis;
  const Eigen::Vector3d theta(0.0, 1e-6, 0.0);
  EXPECT_LT((JawPosition(f, theta, left) - left - 1e-6 * f.slide_direction).norm(), 1e-11);
  EXPECT_LT((JawPosition(f, theta, right) - right).norm(), 1e-11);
  // Opening alone leaves the condyles (on the axis) in place.
  EXPECT_LT((JawPosition(f, Eigen::Vector3d(0.3, 0, 0), left) - left).norm(), 1e-15);
}

TEST(JawTest, JacobianMatchesFiniteDifferences) {
  const JawFrame f = Frame();
  const Eigen::Vector3d rest(0.01, -0.04, 0.07);
  for (const Eigen::Vector3d& theta :
       {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(0.25, 0.003, -0.004),
        Eigen::Vector3d(-0.1, -0.002, 0.005)}) {
    const Eigen::Matrix3d j = JawJacobian(f, theta, rest);
    const double h = 1e-6;
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d tp = theta, tm = theta;
      tp(k) += h;
      tm(k) -= h;
      const Eigen::Vector3d fd = (JawPosition(f, tp, rest) - JawPosition(f, tm, rest)) / (2 * h);
      EXPECT_LT((fd - j.col(k)).norm(), 1e-6 * fd.norm()) << "k = " << k;
    }
  }
}

}  // namespace
}  // namespace physeme::fem
