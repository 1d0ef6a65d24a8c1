#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <random>

#include "physeme/markers/embedding.h"
#include "physeme/markers/head_pose.h"
#include "physeme/mesh/generators.h"

namespace physeme::markers {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

mesh::TetMesh Shell() {
  mesh::FaceShellOptions o;
  o.target_tets = 600;
  return mesh::TetMesh::Create(mesh::MakeFaceShell(o));
}

// Points a few millimetres off the shell's outer skin.
MarkerMatrix PointsNearSkin(const mesh::TetMesh& m, int count, double offset) {
  const auto& tri = m.surface_triangles();
  const auto& x = m.rest_positions();
  MarkerMatrix p(count, 3);
  std::mt19937 rng(3);
  for (int i = 0; i < count; ++i) {
    // Pick outer-skin triangles (far from the ellipsoid centre).
    int t = 0;
    for (;;) {
      t = std::uniform_int_distribution<int>(0, tri.rows() - 1)(rng);
      const Eigen::Vector3d c =
          (x.row(tri(t, 0)) + x.row(tri(t, 1)) + x.row(tri(t, 2))).transpose() / 3.0;
      if (c.cwiseQuotient(Eigen::Vector3d(0.076, 0.096, 0.086)).norm() > 1.0) break;
    }
    const Eigen::Vector3d a = x.row(tri(t, 0)).transpose(), b = x.row(tri(t, 1)).transpose(),
                          c = x.row(tri(t, 2)).transpose();
    const Eigen::Vector3d n = (b - a).cross(c - a).normalized();
    p.row(i) = (0.2 * a + 0.5 * b + 0.3 * c + offset * n).transpose();
  }
  return p;
}

TEST(MarkerEmbedding, EmbedsPointsExactlyAndReproducesThem) {
  const mesh::TetMesh m = Shell();
  const MarkerMatrix points = PointsNearSkin(m, 20, 0.002);
  EmbeddingSummary summary;
  const MarkerSet set = MarkerSet::Create(
      EmbedPoints(m.rest_positions(), m.surface_triangles(), points, {}, &summary), m.num_nodes());
  EXPECT_LT(summary.max_tangential_distance, 1e-12);
  EXPECT_NEAR(summary.max_offset, 0.002, 1e-12);
  EXPECT_LT((set.Positions(m.rest_positions()) - points).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(MarkerEmbedding, JacobianMatchesCentralDifferences) {
  const mesh::TetMesh m = Shell();
  const MarkerSet set = MarkerSet::Create(
      EmbedPoints(m.rest_positions(), m.surface_triangles(), PointsNearSkin(m, 10, 0.003)),
      m.num_nodes());
  // A deformed configuration so the normals are not the rest ones.
  mesh::NodeMatrix x = m.rest_positions();
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 0.002);
  for (Eigen::Index i = 0; i < x.size(); ++i) x.data()[i] += noise(rng);
  const double h = 1e-6;
  for (int i = 0; i < set.size(); ++i) {
    const MarkerJacobianBlock j = set.Jacobian(x, i);
    MarkerJacobianBlock fd;
    for (int k = 0; k < 3; ++k)
      for (int c = 0; c < 3; ++c) {
        mesh::NodeMatrix xp = x, xm = x;
        xp(set.marker(i).nodes(k), c) += h;
        xm(set.marker(i).nodes(k), c) -= h;
        fd.col(3 * k + c) = (set.Positions(xp).row(i) - set.Positions(xm).row(i)).transpose() / (2 * h);
      }
    // The normal term alone (the barycentric part is exact in any case).
    MarkerJacobianBlock lin = MarkerJacobianBlock::Zero();
    for (int k = 0; k < 3; ++k)
      lin.block<3, 3>(0, 3 * k).diagonal().setConstant(set.marker(i).barycentric(k));
    EXPECT_LE((j - fd).norm(), 1e-7 * fd.norm()) << "marker " << i;
    EXPECT_LE((j - fd).norm(), 1e-7 * (j - lin).norm()) << "normal part of marker " << i;
  }
  // ChainRule agrees with the blocks.
  Eigen::MatrixXd dx = Eigen::MatrixXd::Random(3 * m.num_nodes(), 4);
  const Eigen::MatrixXd chained = set.ChainRule(x, dx);
  for (int i = 0; i < set.size(); ++i) {
    Eigen::MatrixXd rows(9, 4);
    for (int k = 0; k < 3; ++k) rows.middleRows<3>(3 * k) = dx.middleRows<3>(3 * set.marker(i).nodes(k));
    EXPECT_LT((chained.middleRows<3>(3 * i) - set.Jacobian(x, i) * rows).norm(), 1e-12);
  }
}

TEST(MarkerEmbedding, RejectsBadEmbeddings) {
  EmbeddedMarker bad;
  bad.nodes = Eigen::Vector3i(0, 1, 99);
  EXPECT_THROW(MarkerSet::Create({bad}, 10), std::invalid_argument);
  bad.nodes = Eigen::Vector3i(0, 1, 2);
  bad.barycentric = Eigen::Vector3d(0.5, 0.6, 0.0);
  EXPECT_THROW(MarkerSet::Create({bad}, 10), std::invalid_argument);
  bad.barycentric = Eigen::Vector3d(0.5, 0.5, 0.0);
  bad.offset = kNaN;
  EXPECT_THROW(MarkerSet::Create({bad}, 10), std::invalid_argument);
  EmbeddedMarker good;
  good.nodes = Eigen::Vector3i(0, 1, 2);
  const MarkerSet ok = MarkerSet::Create({good}, 10);
  EXPECT_THROW(ok.Positions(mesh::NodeMatrix::Zero(9, 3)), std::invalid_argument);
}

class HeadPoseTest : public ::testing::Test {
 protected:
  HeadPoseTest() {
    // Eight rigid markers on forehead, nose bridge and temples (model frame, m).
    reference_.resize(8, 3);
    reference_ << 0.0, 0.06, 0.09, 0.03, 0.055, 0.085, -0.03, 0.055, 0.085, 0.0, 0.03, 0.1,
        0.06, 0.03, 0.05, -0.06, 0.03, 0.05, 0.015, 0.07, 0.08, -0.015, 0.07, 0.08;
    face_.resize(30, 3);
    std::mt19937 rng(1);
    std::uniform_real_distribution<double> u(-0.06, 0.06);
    for (int i = 0; i < 30; ++i) face_.row(i) = Eigen::RowVector3d(u(rng), u(rng) - 0.03, 0.08);
    pose_.rotation = Eigen::AngleAxisd(0.3, Eigen::Vector3d(0.2, 1.0, -0.1).normalized()).toRotationMatrix();
    pose_.translation = Eigen::Vector3d(0.1, -0.2, 1.3);
  }
  MarkerMatrix Capture(const MarkerMatrix& model) const {
    MarkerMatrix out(model.rows(), 3);
    for (Eigen::Index i = 0; i < model.rows(); ++i) out.row(i) = pose_.Apply(model.row(i).transpose()).transpose();
    return out;
  }
  MarkerMatrix reference_, face_;
  RigidTransform pose_;
};

TEST_F(HeadPoseTest, RecoversTheRigidTransformOnExactData) {
  const HeadPose pose = EstimateHeadPose(reference_, Capture(reference_));
  ASSERT_EQ(pose.status, HeadPoseStatus::kOk);
  EXPECT_EQ(pose.markers_used, 8);
  EXPECT_LT((pose.capture_from_model.rotation - pose_.rotation).norm(), 1e-9);
  EXPECT_LT((pose.capture_from_model.translation - pose_.translation).norm(), 1e-9);
  EXPECT_NEAR(pose.capture_from_model.rotation.determinant(), 1.0, 1e-12);
  EXPECT_LT((ToModelFrame(pose.capture_from_model, Capture(face_)) - face_).cwiseAbs().maxCoeff(), 1e-9);
}

TEST_F(HeadPoseTest, RemovesHeadMotionWithMissingAndNoisyRigidMarkers) {
  MarkerMatrix observed = Capture(reference_);
  observed.row(1).setConstant(kNaN);
  observed.row(4).setConstant(kNaN);
  observed.row(6).setConstant(kNaN);
  // Exact data with three missing: still exact.
  HeadPose pose = EstimateHeadPose(reference_, observed);
  ASSERT_EQ(pose.status, HeadPoseStatus::kOk);
  EXPECT_EQ(pose.markers_used, 5);
  EXPECT_LT((pose.capture_from_model.rotation - pose_.rotation).norm(), 1e-9);
  // 0.01 mm per-axis noise on the five visible rigid markers: face markers
  // (up to ~10 cm from the rigid cluster) back in the model frame within
  // 0.05 mm. (The lever arm amplifies: 0.05 mm noise gives ~0.16 mm here.)
  std::mt19937 rng(11);
  std::normal_distribution<double> noise(0.0, 0.01e-3);
  for (Eigen::Index i = 0; i < observed.size(); ++i)
    if (std::isfinite(observed.data()[i])) observed.data()[i] += noise(rng);
  pose = EstimateHeadPose(reference_, observed);
  ASSERT_EQ(pose.status, HeadPoseStatus::kOk);
  MarkerMatrix face = Capture(face_);
  face.row(3).setConstant(kNaN);
  const MarkerMatrix back = ToModelFrame(pose.capture_from_model, face);
  EXPECT_TRUE(back.row(3).array().isNaN().all());
  double worst = 0.0;
  for (Eigen::Index i = 0; i < back.rows(); ++i)
    if (i != 3) worst = std::max(worst, (back.row(i) - face_.row(i)).norm());
  EXPECT_LT(worst, 0.05e-3);
}

TEST_F(HeadPoseTest, TooFewOrCollinearMarkersGiveAStatus) {
  MarkerMatrix observed = Capture(reference_);
  for (int i = 2; i < 8; ++i) observed.row(i).setConstant(kNaN);
  EXPECT_EQ(EstimateHeadPose(reference_, observed).status, HeadPoseStatus::kInsufficientMarkers);
  MarkerMatrix line(4, 3);
  line << 0, 0, 0, 0.01, 0, 0, 0.02, 0, 0, 0.03, 0, 0;
  EXPECT_EQ(EstimateHeadPose(line, Capture(line)).status, HeadPoseStatus::kDegenerate);
  EXPECT_THROW(EstimateHeadPose(reference_, observed.topRows(3)), std::invalid_argument);
  observed(0, 0) = std::numeric_limits<double>::infinity();
  EXPECT_THROW(EstimateHeadPose(reference_, observed), std::invalid_argument);
}

}  // namespace
}  // namespace physeme::markers
