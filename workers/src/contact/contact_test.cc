#include "contact/contact.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <cstdio>
#include <fstream>
#include <random>
#include <stdexcept>

#include "physeme/mesh/generators.h"

namespace physeme::contact {
namespace {

using Vec12 = Eigen::Matrix<double, 12, 1>;

TEST(CubicPenalty, DerivativesMatchFiniteDifferences) {
  const double scale = 3e6, p = 2e-4, h = 1e-9;
  const Penalty at = CubicPenalty(p, scale);
  EXPECT_NEAR(at.first, (CubicPenalty(p + h, scale).energy - CubicPenalty(p - h, scale).energy) / (2 * h),
              1e-6 * at.first);
  EXPECT_NEAR(at.second, (CubicPenalty(p + h, scale).first - CubicPenalty(p - h, scale).first) / (2 * h),
              1e-6 * at.second);
  // C²: everything vanishes at first touch and outside.
  EXPECT_EQ(CubicPenalty(0.0, scale).second, 0.0);
  EXPECT_EQ(CubicPenalty(-1e-3, scale).energy, 0.0);
}

// A vertex 0.3 mm below a tilted triangle of ~5 mm, over its interior.
struct Config {
  Eigen::Vector3d v{0.0012, 0.0011, -0.0003}, a{0.0, 0.0, 0.0}, b{0.005, 0.0, 0.0004},
      c{0.0, 0.005, -0.0002};
};

Vec12 Pack(const Config& k) {
  Vec12 q;
  q << k.v, k.a, k.b, k.c;
  return q;
}
Config Unpack(const Vec12& q) {
  Config k;
  k.v = q.segment<3>(0);
  k.a = q.segment<3>(3);
  k.b = q.segment<3>(6);
  k.c = q.segment<3>(9);
  return k;
}
PointTriangleTerm Term(const Vec12& q, bool project = false) {
  const Config k = Unpack(q);
  return PointTrianglePenalty(k.v, k.a, k.b, k.c, 2e6, 2e-3, project);
}

TEST(PointTrianglePenalty, GradientAndHessianMatchFiniteDifferences) {
  const Vec12 q = Pack(Config{});
  const PointTriangleTerm t = Term(q);
  ASSERT_TRUE(t.active);
  EXPECT_GT(t.penetration, 2e-4);
  const double h = 1e-8;
  for (int i = 0; i < 12; ++i) {
    Vec12 qp = q, qm = q;
    qp(i) += h;
    qm(i) -= h;
    const double fd = (Term(qp).energy - Term(qm).energy) / (2 * h);
    EXPECT_NEAR(t.gradient(i), fd, 1e-5 * t.gradient.norm()) << "dof " << i;
    const Vec12 fd_row = (Term(qp).gradient - Term(qm).gradient) / (2 * h);
    EXPECT_LT((t.hessian.row(i).transpose() - fd_row).norm(), 1e-5 * t.hessian.norm()) << "dof " << i;
  }
  // Translation invariance: the forces add up to zero.
  Eigen::Vector3d total = Eigen::Vector3d::Zero();
  for (int i = 0; i < 4; ++i) total += t.gradient.segment<3>(3 * i);
  EXPECT_LT(total.norm(), 1e-12 * t.gradient.norm());
}

TEST(PointTrianglePenalty, ProjectedHessianIsPsdAndInactiveOutside) {
  const PointTriangleTerm t = Term(Pack(Config{}), true);
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 12, 12>> eig(t.hessian);
  EXPECT_GE(eig.eigenvalues().minCoeff(), -1e-9 * eig.eigenvalues().maxCoeff());
  Config above;
  above.v.z() = 0.0008;  // Outside (in front of the triangle).
  EXPECT_FALSE(Term(Pack(above)).active);
  Config aside;
  aside.v = Eigen::Vector3d(0.006, 0.004, -0.0003);  // Projection outside the triangle.
  EXPECT_FALSE(Term(Pack(aside)).active);
  Config deep;
  deep.v.z() = -0.003;  // Deeper than max_depth: the far side.
  EXPECT_FALSE(Term(Pack(deep)).active);
}

TEST(TaperedPenalty, DerivativesMatchFiniteDifferencesAndVanishAtBothEnds) {
  const double scale = 3e6, depth = 2e-3, h = 1e-10;
  for (const double p : {1e-4, 8e-4, 1.5e-3, 1.99e-3}) {
    const Penalty at = TaperedPenalty(p, scale, depth);
    const double fd1 = (TaperedPenalty(p + h, scale, depth).energy - TaperedPenalty(p - h, scale, depth).energy) / (2 * h);
    const double fd2 = (TaperedPenalty(p + h, scale, depth).first - TaperedPenalty(p - h, scale, depth).first) / (2 * h);
    EXPECT_NEAR(at.first, fd1, 1e-6 * std::abs(at.first) + 1e-12) << p;
    EXPECT_NEAR(at.second, fd2, 1e-5 * std::abs(at.second) + 1e-6) << p;
  }
  // Near first touch it is the cubic penalty.
  EXPECT_NEAR(TaperedPenalty(1e-5, scale, depth).energy, CubicPenalty(1e-5, scale).energy,
              1e-4 * CubicPenalty(1e-5, scale).energy);
  // C² at both ends of its support.
  for (const double p : {1e-9, depth - 1e-9}) {
    const Penalty at = TaperedPenalty(p, scale, depth);
    EXPECT_LT(std::abs(at.first), 1e-9);
    EXPECT_LT(std::abs(at.second), 1e-5 * scale * depth);
  }
  EXPECT_EQ(TaperedPenalty(depth, scale, depth).energy, 0.0);
  EXPECT_EQ(TaperedPenalty(-1e-4, scale, depth).energy, 0.0);
}

TEST(BlendWeight, IsASymmetricC2Step) {
  EXPECT_EQ(BlendWeight(-1.0), 0.0);
  EXPECT_EQ(BlendWeight(1.0), 1.0);
  EXPECT_DOUBLE_EQ(BlendWeight(0.0), 0.5);
  const double h = 1e-6;
  for (const double t : {-0.9, -0.3, 0.2, 0.7}) EXPECT_NEAR(BlendWeight(t) + BlendWeight(-t), 1.0, 1e-14);
  // Slope and curvature vanish at the ends (C²).
  for (const double t : {-1.0 + 1e-4, 1.0 - 1e-4}) {
    EXPECT_LT(std::abs(BlendWeight(t + h) - BlendWeight(t - h)) / (2 * h), 1e-6);
  }
}

// The blended self-contact term of a vertex at `v` under the Config triangle.
const Eigen::Vector3d kBlend(0.8e-3, 0.9e-3, 0.85e-3);
PointTriangleTerm Blended(const Vec12& q, bool project = false) {
  const Config k = Unpack(q);
  return BlendedPointTrianglePenalty(k.v, k.a, k.b, k.c, 2e6, 2e-3, kBlend, project);
}

TEST(BlendedPointTrianglePenalty, GradientAndHessianMatchFiniteDifferencesEverywhere) {
  // Over the interior, in the margin of edge ca (x ≈ 0), beyond edge ab
  // (y < 0), near corner a (both margins) and deep in the taper (p ≈ 1.8 mm).
  std::vector<Eigen::Vector3d> points = {{0.0012, 0.0011, -0.0003}, {0.0004, 0.002, -0.0003},
                                         {0.002, -0.0006, -0.0002}, {-0.0003, -0.0002, -0.0004},
                                         {0.0015, 0.0013, -0.0018}};
  for (const Eigen::Vector3d& v : points) {
    Config k;
    k.v = v;
    const Vec12 q = Pack(k);
    const PointTriangleTerm t = Blended(q);
    ASSERT_TRUE(t.active) << v.transpose();
    const double h = 1e-9;
    for (int i = 0; i < 12; ++i) {
      Vec12 qp = q, qm = q;
      qp(i) += h;
      qm(i) -= h;
      const double fd = (Blended(qp).energy - Blended(qm).energy) / (2 * h);
      EXPECT_NEAR(t.gradient(i), fd, 1e-5 * t.gradient.norm()) << "dof " << i << " at " << v.transpose();
      const Vec12 fd_row = (Blended(qp).gradient - Blended(qm).gradient) / (2 * h);
      EXPECT_LT((t.hessian.row(i).transpose() - fd_row).norm(), 1e-5 * t.hessian.norm())
          << "dof " << i << " at " << v.transpose();
    }
    Eigen::Vector3d total = Eigen::Vector3d::Zero();
    for (int i = 0; i < 4; ++i) total += t.gradient.segment<3>(3 * i);
    EXPECT_LT(total.norm(), 1e-9 * t.gradient.norm());
    // Projected: PSD.
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 12, 12>> eig(Blended(q, true).hessian);
    EXPECT_GE(eig.eigenvalues().minCoeff(), -1e-9 * eig.eigenvalues().maxCoeff());
  }
  // Interior, away from the edges: exactly the tapered penalty of the plane distance.
  Config k;
  k.v = Eigen::Vector3d(0.00146, 0.00146, -0.0003);
  const PointTriangleTerm t = Blended(Pack(k));
  EXPECT_TRUE(t.over_triangle);
  EXPECT_NEAR(t.energy, TaperedPenalty(t.penetration, 2e6, 2e-3).energy, 1e-12 * t.energy);
  EXPECT_NEAR(t.penetration, -PlaneDistance(k.v, k.a, k.b, k.c, nullptr), 1e-15);
  // Outside its support: inactive.
  for (const Eigen::Vector3d v : {Eigen::Vector3d(0.0012, 0.0011, 0.0003),    // in front
                                  Eigen::Vector3d(0.0012, 0.0011, -0.0021),   // deeper than max_depth
                                  Eigen::Vector3d(0.0012, -0.0015, -0.0003)}) {  // beyond edge ab's margin
    k.v = v;
    EXPECT_FALSE(Blended(Pack(k)).active) << v.transpose();
  }
  k.v = Eigen::Vector3d(0.002, -0.0006, -0.0002);
  EXPECT_FALSE(Blended(Pack(k)).over_triangle);
  EXPECT_THROW(BlendedPointTrianglePenalty(k.v, k.a, k.b, k.c, 2e6, 2e-3, Eigen::Vector3d(0, 1e-3, 1e-3)),
               std::invalid_argument);
}

TEST(BlendedPointTrianglePenalty, TwoCoplanarTrianglesAddUpAcrossTheirSharedEdge) {
  // Triangles (a, b, c) and (b, a, d) in z = 0 share edge ab (y = 0); a vertex
  // 0.2 mm below slides across it: the two terms sum to the one-triangle
  // value (the blends of the shared edge add up to one) and the sum is smooth.
  const Eigen::Vector3d a(0, 0, 0), b(0.006, 0, 0), c(0.003, 0.005, 0), d(0.003, -0.005, 0);
  const double delta = 1e-3;
  const Eigen::Vector3d first(delta, 1.3e-3, 1.3e-3);   // ab, bc, ca
  const Eigen::Vector3d second(delta, 1.3e-3, 1.3e-3);  // ba, ad, db
  const double interior = TaperedPenalty(2e-4, 2e6, 2e-3).energy;
  for (double y = -1.5e-3; y <= 1.5e-3; y += 1e-4) {
    const Eigen::Vector3d v(0.003, y, -2e-4);
    const double sum = BlendedPointTrianglePenalty(v, a, b, c, 2e6, 2e-3, first).energy +
                       BlendedPointTrianglePenalty(v, b, a, d, 2e6, 2e-3, second).energy;
    EXPECT_NEAR(sum, interior, 1e-9 * interior) << "y " << y;
  }
}

// Unit cube [0, 1]³ scaled to 1 cm, outward triangles.
RigidMesh Cube() {
  Eigen::Matrix<double, Eigen::Dynamic, 3> v(8, 3);
  for (int i = 0; i < 8; ++i) v.row(i) << (i & 1), (i >> 1) & 1, (i >> 2) & 1;
  v *= 0.01;
  Eigen::Matrix<int, Eigen::Dynamic, 3> t(12, 3);
  t << 0, 2, 1, 1, 2, 3,  // z = 0 (normal −z)
      4, 5, 6, 5, 7, 6,   // z = 1
      0, 1, 4, 1, 5, 4,   // y = 0
      2, 6, 3, 3, 6, 7,   // y = 1
      0, 4, 2, 2, 4, 6,   // x = 0
      1, 3, 5, 3, 7, 5;   // x = 1
  return RigidMesh("cube", v, t);
}

TEST(RigidMesh, SignedDistanceOfACube) {
  const RigidMesh cube = Cube();
  EXPECT_TRUE(cube.closed());
  auto phi = [&](double x, double y, double z) { return cube.SignedDistance({x, y, z}).phi; };
  EXPECT_NEAR(phi(0.005, 0.005, 0.012), 0.002, 1e-12);    // above the top face
  EXPECT_NEAR(phi(0.005, 0.005, 0.009), -0.001, 1e-12);   // inside, nearest the top
  EXPECT_NEAR(phi(0.012, 0.005, 0.012), std::sqrt(8e-6), 1e-12);  // beside an edge
  EXPECT_NEAR(phi(0.012, 0.013, 0.014), std::sqrt(4e-6 + 9e-6 + 16e-6), 1e-12);  // corner
  EXPECT_NEAR(phi(0.002, 0.005, 0.005), -0.002, 1e-12);
}

TEST(RigidMesh, DistanceDerivativesMatchFiniteDifferences) {
  const RigidMesh cube = Cube();
  const double h = 1e-8;
  for (const Eigen::Vector3d y : {Eigen::Vector3d(0.0043, 0.0061, 0.0113),
                                  Eigen::Vector3d(0.0121, 0.005, 0.0132),
                                  Eigen::Vector3d(0.0121, 0.0117, 0.0132)}) {
    const RigidMesh::Distance d = cube.SignedDistance(y);
    ASSERT_TRUE(d.valid);
    for (int i = 0; i < 3; ++i) {
      Eigen::Vector3d yp = y, ym = y;
      yp(i) += h;
      ym(i) -= h;
      const RigidMesh::Distance p = cube.SignedDistance(yp), m = cube.SignedDistance(ym);
      EXPECT_NEAR(d.gradient(i), (p.phi - m.phi) / (2 * h), 1e-6);
      EXPECT_LT((d.hessian.col(i) - (p.gradient - m.gradient) / (2 * h)).norm(), 1e-4 * (1 + d.hessian.norm()));
    }
  }
}

TEST(RigidMesh, OpenMeshIgnoresItsBoundaryAndBadInputThrows) {
  Eigen::Matrix<double, Eigen::Dynamic, 3> v(3, 3);
  v << 0, 0, 0, 0.01, 0, 0, 0, 0.01, 0;
  Eigen::Matrix<int, Eigen::Dynamic, 3> t(1, 3);
  t << 0, 1, 2;
  const RigidMesh plate("plate", v, t);
  EXPECT_FALSE(plate.closed());
  EXPECT_TRUE(plate.SignedDistance({0.002, 0.002, -0.001}).valid);
  EXPECT_NEAR(plate.SignedDistance({0.002, 0.002, -0.001}).phi, -0.001, 1e-12);
  EXPECT_FALSE(plate.SignedDistance({0.02, 0.002, -0.001}).valid);
  t << 0, 1, 5;
  EXPECT_THROW(RigidMesh("bad", v, t), std::invalid_argument);
}

TEST(ReadObj, ReadsPolygonsAndScales) {
  const std::string path = ::testing::TempDir() + "/quad.obj";
  {
    std::ofstream out(path);
    out << "# a quad\nv 0 0 0\nv 10 0 0\nv 10 10 0\nv 0 10 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\n";
  }
  const RigidMesh quad = ReadObj(path, 1e-3);
  EXPECT_EQ(quad.triangles().rows(), 2);
  EXPECT_NEAR(quad.vertices()(2, 0), 0.01, 1e-15);
  EXPECT_THROW(ReadObj(path + ".missing"), std::invalid_argument);
}

// Two 1 cm blocks stacked along z with a 1 mm gap, in one mesh.
mesh::TetMesh TwoBlocks(double gap) {
  mesh::BlockOptions o;
  o.nx = 3;
  o.ny = 3;
  o.nz = 1;
  o.size = Eigen::Vector3d(0.01, 0.01, 0.004);
  mesh::TetMeshInput lower = mesh::MakeBlock(o);
  o.origin = Eigen::Vector3d(0.0, 0.0, 0.004 + gap);
  mesh::TetMeshInput upper = mesh::MakeBlock(o);
  mesh::TetMeshInput in = lower;
  const int n = static_cast<int>(lower.rest_positions.rows());
  in.rest_positions.conservativeResize(2 * n, 3);
  in.rest_positions.bottomRows(n) = upper.rest_positions;
  const int t = static_cast<int>(lower.tets.rows());
  in.tets.conservativeResize(2 * t, 4);
  in.tets.bottomRows(t) = upper.tets.array() + n;
  in.material_ids.assign(2 * t, 0);
  in.muscle_ids.assign(2 * t, -1);
  in.fibers = mesh::NodeMatrix::Zero(2 * t, 3);
  return mesh::TetMesh::Create(in);
}

TEST(SurfaceContact, NoContactAtRestAndGradientMatchesFiniteDifferences) {
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  SurfaceContact contact(mesh, mesh.surface_triangles(), ContactOptions{});
  mesh::NodeMatrix x = mesh.rest_positions();
  contact.UpdateCandidates(x);
  EXPECT_EQ(contact.Evaluate(x, nullptr, nullptr).active, 0);
  EXPECT_EQ(contact.Evaluate(x, nullptr, nullptr).energy, 0.0);
  // Push the upper block 1.4 mm down (0.4 mm into the lower one), with a wobble.
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> noise(-5e-5, 5e-5);
  for (int i = 0; i < x.rows(); ++i) {
    if (x(i, 2) > 0.0045) x(i, 2) -= 0.0014;
    for (int c = 0; c < 3; ++c) x(i, c) += noise(rng);
  }
  contact.UpdateCandidates(x);
  mesh::NodeMatrix g = mesh::NodeMatrix::Zero(x.rows(), 3);
  std::vector<HessianBlock> blocks;
  const ContactEvaluation e = contact.Evaluate(x, &g, &blocks);
  ASSERT_GT(e.active, 8);
  EXPECT_GT(e.max_penetration, 3e-4);
  EXPECT_LT(e.max_penetration, 6e-4);
  const double h = 1e-9;
  double worst = 0.0;
  for (int i = 0; i < x.rows(); ++i)
    for (int c = 0; c < 3; ++c) {
      mesh::NodeMatrix xp = x, xm = x;
      xp(i, c) += h;
      xm(i, c) -= h;
      const double fd = (contact.Evaluate(xp, nullptr, nullptr).energy -
                         contact.Evaluate(xm, nullptr, nullptr).energy) / (2 * h);
      worst = std::max(worst, std::abs(fd - g(i, c)));
    }
  EXPECT_LT(worst, 1e-5 * g.norm());
}

TEST(SurfaceContact, AStretchedTriangleKeepsThePairSearchBoundedAndComplete) {
  // The pressed blocks of the test above, then one bottom vertex of the lower
  // block (far from the contact) thrown 7 m away, as a diverging Newton
  // iterate can: its triangles' boxes span metres. The search must still find
  // every pair it found before that does not involve those triangles, and
  // the stretched triangles' own pairs (their boxes hold most vertices),
  // without putting metre-sized boxes into a millimetre grid (which ran a
  // worker out of memory).
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  SurfaceContact contact(mesh, mesh.surface_triangles(), ContactOptions{});
  mesh::NodeMatrix x = mesh.rest_positions();
  for (int i = 0; i < x.rows(); ++i)
    if (x(i, 2) > 0.0045) x(i, 2) -= 0.0014;
  contact.UpdateCandidates(x);
  const std::vector<std::pair<int, int>> before = contact.candidates();
  ASSERT_GT(before.size(), 8u);
  int thrown = -1;
  for (int v : contact.vertices())
    if (x(v, 2) < 1e-9 && std::abs(x(v, 0) - 0.005) < 2e-3 && std::abs(x(v, 1) - 0.005) < 2e-3)
      thrown = v;
  ASSERT_GE(thrown, 0);
  x.row(thrown) += Eigen::RowVector3d(3.0, -4.0, -5.0);
  contact.UpdateCandidates(x);
  const std::vector<std::pair<int, int>>& after = contact.candidates();
  const mesh::TriangleMatrix& tri = mesh.surface_triangles();
  auto touches = [&](int t) { return (tri.row(t).array() == thrown).any(); };
  for (const auto& pair : before) {
    if (pair.first == thrown || touches(pair.second)) continue;
    EXPECT_TRUE(std::find(after.begin(), after.end(), pair) != after.end())
        << "lost pair (" << pair.first << ", " << pair.second << ")";
  }
  int stretched_pairs = 0;
  for (const auto& pair : after) stretched_pairs += touches(pair.second) ? 1 : 0;
  EXPECT_GT(stretched_pairs, 0);
  EXPECT_TRUE(std::isfinite(contact.Evaluate(x, nullptr, nullptr).energy));
}

TEST(SurfaceContact, SelfContactEnergyIsSmoothAlongAPathThroughNewPairs) {
  // The upper block descends 3.6 mm through a 1 mm gap, tilted, with a
  // wobble, its bottom vertices passing max_depth (2 mm) deep: pairs enter
  // and leave along the way, without UpdateCandidates. The energy must be a
  // C¹ function of x: each increment equals the trapezoid of its directional
  // derivatives (a jump or a kink would break it; the closest-feature rule
  // cut off at max_depth jumps there).
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  SurfaceContact contact(mesh, mesh.surface_triangles(), ContactOptions{});
  const mesh::NodeMatrix rest = mesh.rest_positions();
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> noise(-1e-4, 1e-4);
  mesh::NodeMatrix direction = mesh::NodeMatrix::Zero(rest.rows(), 3);
  for (int i = 0; i < rest.rows(); ++i) {
    if (rest(i, 2) > 0.0045) direction(i, 2) = -0.0036 * (1.0 + 0.2 * (rest(i, 0) - 0.005) / 0.01);
    for (int c = 0; c < 3; ++c) direction(i, c) += 0.2 * noise(rng);
  }
  const int steps = 800;
  double previous_e = 0.0, previous_slope = 0.0, worst = 0.0, scale = 0.0;
  int max_active = 0;
  for (int s = 0; s <= steps; ++s) {
    const mesh::NodeMatrix x = rest + (static_cast<double>(s) / steps) * direction;
    mesh::NodeMatrix g = mesh::NodeMatrix::Zero(x.rows(), 3);
    const ContactEvaluation e = contact.Evaluate(x, &g, nullptr);
    const double slope = (g.array() * direction.array()).sum() / steps;
    if (s > 0) {
      worst = std::max(worst, std::abs(e.energy - previous_e - 0.5 * (slope + previous_slope)));
      scale = std::max(scale, std::abs(e.energy - previous_e));
    }
    max_active = std::max(max_active, e.active);
    previous_e = e.energy;
    previous_slope = slope;
  }
  ASSERT_GT(max_active, 8);
  ASSERT_GT(scale, 0.0);
  EXPECT_LT(worst, 0.02 * scale);
}

TEST(SurfaceContact, SelfContactHessianBlocksMatchFiniteDifferences) {
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  SurfaceContact contact(mesh, mesh.surface_triangles(), ContactOptions{});
  mesh::NodeMatrix x = mesh.rest_positions();
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> noise(-5e-5, 5e-5);
  for (int i = 0; i < x.rows(); ++i) {
    if (x(i, 2) > 0.0045) x(i, 2) -= 0.0012;
    for (int c = 0; c < 3; ++c) x(i, c) += noise(rng);
  }
  std::vector<HessianBlock> blocks;
  mesh::NodeMatrix g = mesh::NodeMatrix::Zero(x.rows(), 3);
  contact.Evaluate(x, &g, &blocks, /*project=*/false);
  ASSERT_FALSE(blocks.empty());
  // Assemble the dense exact Hessian, compare it with finite differences of the gradient.
  const int n = static_cast<int>(x.rows());
  Eigen::MatrixXd hessian = Eigen::MatrixXd::Zero(3 * n, 3 * n);
  for (const HessianBlock& b : blocks)
    for (int i = 0; i < b.count; ++i)
      for (int j = 0; j < b.count; ++j)
        hessian.block<3, 3>(3 * b.nodes[i], 3 * b.nodes[j]) += b.h.block<3, 3>(3 * i, 3 * j);
  const double h = 1e-9;
  double worst = 0.0;
  for (int i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c) {
      mesh::NodeMatrix xp = x, xm = x, gp = mesh::NodeMatrix::Zero(n, 3), gm = gp;
      xp(i, c) += h;
      xm(i, c) -= h;
      contact.Evaluate(xp, &gp, nullptr);
      contact.Evaluate(xm, &gm, nullptr);
      for (int j = 0; j < n; ++j)
        for (int d = 0; d < 3; ++d)
          worst = std::max(worst, std::abs((gp(j, d) - gm(j, d)) / (2 * h) - hessian(3 * j + d, 3 * i + c)));
    }
  EXPECT_LT(worst, 1e-4 * hessian.norm());
}

TEST(SurfaceContact, RigidObjectPushesSurfaceVertices) {
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  ContactOptions options;
  options.self_contact = false;
  SurfaceContact contact(mesh, mesh.surface_triangles(), options);
  const RigidMesh cube = Cube();
  Obstacle o;
  o.mesh = &cube;
  // The cube's bottom face 0.5 mm into the upper block's top (z = 9 mm).
  o.pose.translation() = Eigen::Vector3d(0.002, 0.002, 0.0085);
  contact.SetObstacles({o});
  mesh::NodeMatrix x = mesh.rest_positions();
  contact.UpdateCandidates(x);
  mesh::NodeMatrix g = mesh::NodeMatrix::Zero(x.rows(), 3);
  const ContactEvaluation e = contact.Evaluate(x, &g, nullptr);
  ASSERT_GT(e.active, 0);
  EXPECT_NEAR(e.max_penetration, 5e-4, 1e-9);
  // The energy falls when the vertices move down (∂E/∂z > 0 on them).
  EXPECT_GT(g.col(2).sum(), 0.0);
  EXPECT_NEAR(g.col(0).sum(), 0.0, 1e-9 * g.norm());
}

// A 1 mm octahedron (radius), closed, outward.
RigidMesh Octahedron(double r) {
  Eigen::Matrix<double, Eigen::Dynamic, 3> v(6, 3);
  v << r, 0, 0, -r, 0, 0, 0, r, 0, 0, -r, 0, 0, 0, r, 0, 0, -r;
  Eigen::Matrix<int, Eigen::Dynamic, 3> t(8, 3);
  t << 0, 2, 4, 2, 1, 4, 1, 3, 4, 3, 0, 4, 2, 0, 5, 1, 2, 5, 3, 1, 5, 0, 3, 5;
  return RigidMesh("octahedron", v, t);
}

TEST(SurfaceContact, ObjectSmallerThanTheTrianglesCannotSlipBetweenVertices) {
  // The upper block's top (z = 9 mm) has vertices every 3.3 mm; a 1 mm
  // octahedron over the middle of a cell, its tip 0.4 mm deep, holds no
  // surface vertex: only its own vertex against the surface sees it.
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  ContactOptions options;
  options.self_contact = false;
  SurfaceContact contact(mesh, mesh.surface_triangles(), options);
  const RigidMesh tip = Octahedron(0.001);
  Obstacle o;
  o.mesh = &tip;
  o.pose.translation() = Eigen::Vector3d(0.0051, 0.0048, 0.009 + 0.001 - 0.0004);
  o.vertices_against_surface = false;
  contact.SetObstacles({o});
  mesh::NodeMatrix x = mesh.rest_positions();
  contact.UpdateCandidates(x);
  EXPECT_EQ(contact.Evaluate(x, nullptr, nullptr).active, 0);  // Vertices only: it slips in.
  o.vertices_against_surface = true;
  contact.SetObstacles({o});
  // A wobble, so the nodes are off their grid.
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> noise(-4e-5, 4e-5);
  for (int i = 0; i < x.rows(); ++i)
    for (int c = 0; c < 3; ++c) x(i, c) += noise(rng);
  mesh::NodeMatrix g = mesh::NodeMatrix::Zero(x.rows(), 3);
  std::vector<HessianBlock> blocks;
  const ContactEvaluation e = contact.Evaluate(x, &g, &blocks, /*project=*/false);
  // The tip over the cell's diagonal: the terms of the two triangles beside it.
  ASSERT_GE(e.active, 1);
  EXPECT_EQ(e.object_vertex_active, e.active);
  EXPECT_NEAR(e.max_penetration, 4e-4, 1e-4);
  // The touched triangles are pushed down: the energy falls as their nodes descend.
  EXPECT_GT(g.col(2).sum(), 0.0);
  ASSERT_EQ(static_cast<int>(blocks.size()), e.active);
  const int n = static_cast<int>(x.rows());
  Eigen::MatrixXd hessian = Eigen::MatrixXd::Zero(3 * n, 3 * n);
  for (const HessianBlock& b : blocks) {
    ASSERT_EQ(b.count, 3);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        hessian.block<3, 3>(3 * b.nodes[i], 3 * b.nodes[j]) += b.h.block<3, 3>(3 * i, 3 * j);
  }
  // Gradient and (exact) Hessian against finite differences.
  const double h = 1e-9;
  double worst_g = 0.0, worst_h = 0.0;
  for (int i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c) {
      mesh::NodeMatrix xp = x, xm = x, gp = mesh::NodeMatrix::Zero(n, 3), gm = gp;
      xp(i, c) += h;
      xm(i, c) -= h;
      const double fd = (contact.Evaluate(xp, &gp, nullptr).energy -
                         contact.Evaluate(xm, &gm, nullptr).energy) / (2 * h);
      worst_g = std::max(worst_g, std::abs(fd - g(i, c)));
      for (int j = 0; j < n; ++j)
        for (int d = 0; d < 3; ++d)
          worst_h = std::max(worst_h, std::abs((gp(j, d) - gm(j, d)) / (2 * h) - hessian(3 * j + d, 3 * i + c)));
    }
  EXPECT_LT(worst_g, 1e-5 * g.norm());
  EXPECT_LT(worst_h, 1e-4 * hessian.norm());
  // Projected: every block PSD.
  blocks.clear();
  contact.Evaluate(x, nullptr, &blocks, /*project=*/true);
  ASSERT_FALSE(blocks.empty());
  for (const HessianBlock& b : blocks) {
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 9, 9>> eig(b.h.topLeftCorner<9, 9>());
    EXPECT_GE(eig.eigenvalues().minCoeff(), -1e-9 * std::max(eig.eigenvalues().maxCoeff(), 1e-300));
  }
}

TEST(SurfaceContact, ObjectVertexEnergyIsSmoothAlongAPathAcrossEdgesAndPastMaxDepth) {
  // The 1 mm octahedron's tip slides 1.2 mm across the upper block's top,
  // over the diagonal edge of its cell, while it descends from 0.5 mm above
  // to 2.3 mm deep (past max_depth = 2 mm; its side vertices follow it in).
  // No surface vertex comes within 1 mm of it, so only the object-vertex
  // terms count. The energy must be C¹ along the path: each increment equals
  // the trapezoid of its directional derivatives. The closest-feature rule
  // with its max_depth cut-off jumps (by k A p³/3 ≈ 3 mJ) where the tip
  // passes 2 mm.
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  ContactOptions options;
  options.self_contact = false;
  SurfaceContact contact(mesh, mesh.surface_triangles(), options);
  const RigidMesh tip = Octahedron(0.001);
  mesh::NodeMatrix x = mesh.rest_positions();
  std::mt19937 rng(9);
  std::uniform_real_distribution<double> noise(-4e-5, 4e-5);
  for (int i = 0; i < x.rows(); ++i)
    for (int c = 0; c < 3; ++c) x(i, c) += noise(rng);
  // The energy as a function of the object's offset, and its derivative
  // along the path (minus the sum of the forces on the skin along a rigid
  // translation of the object is the same as moving the skin the other way).
  const Eigen::Vector3d from(0.0044, 0.0047, 0.009 + 0.001 + 0.0005),
      to(0.0056, 0.0053, 0.009 + 0.001 - 0.0023);
  const int steps = 1200;
  double previous_e = 0.0, previous_slope = 0.0, worst = 0.0, scale = 0.0, deepest = 0.0;
  int max_active = 0;
  for (int s = 0; s <= steps; ++s) {
    Obstacle o;
    o.mesh = &tip;
    o.pose.translation() = from + (static_cast<double>(s) / steps) * (to - from);
    contact.SetObstacles({o});
    mesh::NodeMatrix g = mesh::NodeMatrix::Zero(x.rows(), 3);
    const ContactEvaluation e = contact.Evaluate(x, &g, nullptr);
    ASSERT_EQ(e.active, e.object_vertex_active);
    // Moving the object by u is moving every skin node by −u.
    double slope = 0.0;
    for (int i = 0; i < x.rows(); ++i) slope -= g.row(i).dot(to - from) / steps;
    if (s > 0) {
      worst = std::max(worst, std::abs(e.energy - previous_e - 0.5 * (slope + previous_slope)));
      scale = std::max(scale, std::abs(e.energy - previous_e));
    }
    max_active = std::max(max_active, e.active);
    deepest = std::max(deepest, e.max_penetration);
    previous_e = e.energy;
    previous_slope = slope;
  }
  ASSERT_GE(max_active, 5);  // The tip and the side vertices, over both triangles.
  EXPECT_GT(deepest, 1.9e-3);
  ASSERT_GT(scale, 0.0);
  EXPECT_LT(worst, 0.02 * scale);
}

TEST(ContactOptions, InvalidOptionsThrow) {
  const mesh::TetMesh mesh = TwoBlocks(0.001);
  ContactOptions bad;
  bad.stiffness = -1.0;
  EXPECT_THROW(SurfaceContact(mesh, mesh.surface_triangles(), bad), std::invalid_argument);
}

}  // namespace
}  // namespace physeme::contact
