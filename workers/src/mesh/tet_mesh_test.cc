#include "physeme/mesh/tet_mesh.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>

#include "physeme/mesh/generators.h"

namespace physeme::mesh {
namespace {

TetMeshInput OneTet() {
  TetMeshInput in;
  in.rest_positions.resize(4, 3);
  in.rest_positions << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1;
  in.tets.resize(1, 4);
  in.tets << 0, 1, 2, 3;
  return in;
}

TEST(TetMeshTest, SingleTetVolumeAndDmInverse) {
  const TetMesh mesh = TetMesh::Create(OneTet());
  EXPECT_NEAR(mesh.rest_volume(0), 1.0 / 6.0, 1e-15);
  EXPECT_TRUE(mesh.dm_inverse(0).isApprox(Eigen::Matrix3d::Identity()));
  EXPECT_EQ(mesh.surface_triangles().rows(), 4);
  EXPECT_EQ(mesh.free_nodes().size(), 4u);
  EXPECT_EQ(mesh.num_muscles(), 0);
}

TEST(TetMeshTest, InvertedRestTetIsReorientedOrRejected) {
  TetMeshInput in = OneTet();
  in.tets << 0, 2, 1, 3;
  const TetMesh mesh = TetMesh::Create(in);
  EXPECT_GT(mesh.rest_volume(0), 0.0);
  TetMeshOptions strict;
  strict.reorient_inverted = false;
  EXPECT_THROW(TetMesh::Create(in, strict), std::invalid_argument);
}

TEST(TetMeshTest, DegenerateTetThrowsNamingTheTet) {
  TetMeshInput in = OneTet();
  in.rest_positions.row(3) << 0.5, 0.5, 0.0;  // coplanar
  try {
    TetMesh::Create(in);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("tet 0"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("degenerate"), std::string::npos) << e.what();
  }
}

TEST(TetMeshTest, NonFinitePositionThrowsNamingTheNode) {
  TetMeshInput in = OneTet();
  in.rest_positions(2, 1) = std::numeric_limits<double>::quiet_NaN();
  try {
    TetMesh::Create(in);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("node 2"), std::string::npos) << e.what();
  }
}

TEST(TetMeshTest, BadIndicesAndOverlappingSetsThrow) {
  TetMeshInput in = OneTet();
  in.tets << 0, 1, 2, 7;
  EXPECT_THROW(TetMesh::Create(in), std::invalid_argument);
  in = OneTet();
  in.tets << 0, 1, 1, 3;
  EXPECT_THROW(TetMesh::Create(in), std::invalid_argument);
  in = OneTet();
  in.fixed_nodes = {0, 1};
  in.jaw_nodes = {1};
  EXPECT_THROW(TetMesh::Create(in), std::invalid_argument);
  in = OneTet();
  in.fixed_nodes = {0, 0};
  EXPECT_THROW(TetMesh::Create(in), std::invalid_argument);
  in = OneTet();
  in.muscle_ids = {0};
  EXPECT_THROW(TetMesh::Create(in), std::invalid_argument);  // no fibers
  NodeMatrix x = NodeMatrix::Zero(3, 3);
  EXPECT_THROW(CheckPositions(TetMesh::Create(OneTet()), x, "x"), std::invalid_argument);
}

TEST(TetMeshTest, BlockCountsVolumeAndClosedSurface) {
  BlockOptions o;
  o.nx = 3;
  o.ny = 2;
  o.nz = 2;
  o.size = Eigen::Vector3d(0.03, 0.02, 0.01);
  TetMeshInput in = MakeBlock(o);
  in.fixed_nodes = NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.x() < 1e-9; });
  const TetMesh mesh = TetMesh::Create(in);
  EXPECT_EQ(mesh.num_tets(), 6 * 12);
  EXPECT_EQ(mesh.num_nodes(), 4 * 3 * 3);
  EXPECT_NEAR(mesh.total_volume(), 0.03 * 0.02 * 0.01, 1e-15);
  EXPECT_EQ(mesh.fixed_nodes().size(), 9u);
  EXPECT_EQ(mesh.free_nodes().size(), 27u);
  // Each boundary square is split into 2 triangles.
  EXPECT_EQ(mesh.surface_triangles().rows(), 2 * 2 * (3 * 2 + 3 * 2 + 2 * 2));
  // Closed surface: Σ area-weighted normals = 0, and divergence theorem gives volume.
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double volume = 0.0;
  for (Eigen::Index f = 0; f < mesh.surface_triangles().rows(); ++f) {
    const Eigen::Vector3d a = mesh.rest_positions().row(mesh.surface_triangles()(f, 0));
    const Eigen::Vector3d b = mesh.rest_positions().row(mesh.surface_triangles()(f, 1));
    const Eigen::Vector3d c = mesh.rest_positions().row(mesh.surface_triangles()(f, 2));
    sum += (b - a).cross(c - a);
    volume += a.dot(b.cross(c)) / 6.0;
  }
  EXPECT_LT(sum.norm(), 1e-15);
  EXPECT_NEAR(volume, mesh.total_volume(), 1e-15);
}

TEST(TetMeshTest, FaceShellHitsTargetAndHasRoles) {
  FaceShellOptions o;
  o.target_tets = 10000;
  const TetMesh mesh = TetMesh::Create(MakeFaceShell(o));
  EXPECT_GT(mesh.num_tets(), 8000);
  EXPECT_LT(mesh.num_tets(), 12000);
  EXPECT_EQ(mesh.num_muscles(), 4);
  EXPECT_FALSE(mesh.jaw_nodes().empty());
  EXPECT_FALSE(mesh.fixed_nodes().empty());
  EXPECT_EQ(mesh.fixed_nodes().size() + mesh.jaw_nodes().size() + mesh.free_nodes().size(),
            static_cast<size_t>(mesh.num_nodes()));
  for (int t = 0; t < mesh.num_tets(); ++t) {
    ASSERT_GT(mesh.rest_volume(t), 0.0);
    if (mesh.muscle_id(t) >= 0) {
      ASSERT_NEAR(mesh.fiber(t).norm(), 1.0, 1e-12);
    }
  }
}

}  // namespace
}  // namespace physeme::mesh
