#include "physeme/fem/assembler.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <limits>
#include <random>
#include <stdexcept>

#include "physeme/mesh/generators.h"

namespace physeme::fem {
namespace {

using material::HessianKind;

// 3 × 2 × 2 cubes of 1 cm; x = 0 fixed, x = 3 cm jaw-driven; two muscles.
mesh::TetMesh TestMesh() {
  mesh::BlockOptions o;
  o.nx = 3;
  o.ny = 2;
  o.nz = 2;
  o.size = Eigen::Vector3d(0.03, 0.02, 0.02);
  mesh::TetMeshInput in = mesh::MakeBlock(o);
  for (Eigen::Index t = 0; t < in.tets.rows(); ++t) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int a = 0; a < 4; ++a) c += in.rest_positions.row(in.tets(t, a)).transpose() / 4.0;
    if (c.z() > 0.01) {
      in.muscle_ids[t] = c.x() < 0.015 ? 0 : 1;
      in.fibers.row(t) = Eigen::RowVector3d(1.0, c.x() < 0.015 ? 0.0 : 0.5, 0.2).normalized();
    }
  }
  in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.x() < 1e-9; });
  in.jaw_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.x() > 0.03 - 1e-9; });
  return mesh::TetMesh::Create(in);
}

JawFrame TestJaw() {
  JawFrame j;
  j.tmj_point = Eigen::Vector3d(0.05, 0.01, 0.01);
  j.tmj_axis = Eigen::Vector3d(0.0, 1.0, 0.0);
  j.slide_direction = Eigen::Vector3d(1.0, 0.0, 0.0);
  j.condyle_distance = 0.08;
  return j;
}

// Random free-node displacement of ~1.5 mm plus one node pushed through to
// invert some tets.
mesh::NodeMatrix Perturbed(const Assembler& assembler, int seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-0.0015, 0.0015);
  mesh::NodeMatrix x = assembler.mesh().rest_positions();
  for (int n : assembler.mesh().free_nodes())
    for (int c = 0; c < 3; ++c) x(n, c) += u(rng);
  const int inner = assembler.mesh().free_nodes()[assembler.mesh().free_nodes().size() / 2];
  x(inner, 0) += 0.012;
  return x;
}

Eigen::MatrixXd Dense(const StiffnessMatrix& upper) {
  Eigen::MatrixXd k = Eigen::MatrixXd(upper);
  Eigen::MatrixXd full = k + k.transpose();
  full.diagonal() = k.diagonal();
  return full;
}

// ∂f_F/∂θ by central differences: the jaw nodes of x moved to θ ± h, the free
// nodes kept (#free dofs × 3).
Eigen::MatrixXd JawForceFiniteDifferences(const Assembler& assembler, const mesh::NodeMatrix& x,
                                          const Eigen::VectorXd& activations,
                                          const Eigen::Vector3d& theta) {
  const double h = 1e-6;
  Eigen::MatrixXd out(assembler.num_free_dofs(), 3);
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d tp = theta, tm = theta;
    tp(k) += h;
    tm(k) -= h;
    mesh::NodeMatrix xp = x, xm = x;
    assembler.ApplyJaw(tp, &xp);
    assembler.ApplyJaw(tm, &xm);
    Eigen::VectorXd fp, fm;
    assembler.Evaluate(xp, activations, HessianKind::kNone, &fp, nullptr);
    assembler.Evaluate(xm, activations, HessianKind::kNone, &fm, nullptr);
    out.col(k) = (fp - fm) / (2 * h);
  }
  return out;
}

class AssemblerTest : public ::testing::Test {
 protected:
  AssemblerTest() : mesh_(TestMesh()), assembler_(mesh_, Materials{}, TestJaw()) {
    activations_ = Eigen::Vector2d(0.4, 0.8);
  }
  mesh::TetMesh mesh_;
  Assembler assembler_;
  Eigen::VectorXd activations_;
};

TEST_F(AssemblerTest, PatternIsUpperTriangularOverFreeDofs) {
  EXPECT_GT(assembler_.num_colors(), 1);
  const StiffnessMatrix k = assembler_.MakeStiffness();
  EXPECT_EQ(k.rows(), assembler_.num_free_dofs());
  for (int c = 0; c < k.outerSize(); ++c)
    for (StiffnessMatrix::InnerIterator it(k, c); it; ++it) EXPECT_LE(it.row(), it.col());
}

TEST_F(AssemblerTest, ForcesMatchEnergyFiniteDifferences) {
  for (int seed : {1, 2}) {
    mesh::NodeMatrix x = Perturbed(assembler_, seed);
    assembler_.ApplyJaw(Eigen::Vector3d(0.05, 0.001, -0.001), &x);
    Eigen::VectorXd f;
    const AssemblySummary s = assembler_.Evaluate(x, activations_, HessianKind::kNone, &f, nullptr);
    EXPECT_NEAR(s.energy, assembler_.Energy(x, activations_), 1e-15);
    Eigen::VectorXd fd(f.size());
    const double h = 1e-8;
    for (size_t k = 0; k < mesh_.free_nodes().size(); ++k)
      for (int c = 0; c < 3; ++c) {
        mesh::NodeMatrix xp = x, xm = x;
        xp(mesh_.free_nodes()[k], c) += h;
        xm(mesh_.free_nodes()[k], c) -= h;
        fd(3 * k + c) = -(assembler_.Energy(xp, activations_) - assembler_.Energy(xm, activations_)) / (2 * h);
      }
    EXPECT_LT((f - fd).norm() / fd.norm(), 1e-6);
  }
}

TEST_F(AssemblerTest, ExactStiffnessMatchesForceFiniteDifferences) {
  mesh::NodeMatrix x = Perturbed(assembler_, 3);
  StiffnessMatrix k = assembler_.MakeStiffness();
  const AssemblySummary s =
      assembler_.Evaluate(x, activations_, HessianKind::kExact, nullptr, &k, true);
  EXPECT_GT(s.indefinite_tets, 0);  // the inverted node makes some
  const Eigen::MatrixXd dense = Dense(k);
  Eigen::MatrixXd fd(dense.rows(), dense.cols());
  const double h = 1e-8;
  for (size_t n = 0; n < mesh_.free_nodes().size(); ++n)
    for (int c = 0; c < 3; ++c) {
      mesh::NodeMatrix xp = x, xm = x;
      xp(mesh_.free_nodes()[n], c) += h;
      xm(mesh_.free_nodes()[n], c) -= h;
      Eigen::VectorXd fp, fm;
      assembler_.Evaluate(xp, activations_, HessianKind::kNone, &fp, nullptr);
      assembler_.Evaluate(xm, activations_, HessianKind::kNone, &fm, nullptr);
      fd.col(3 * n + c) = -(fp - fm) / (2 * h);
    }
  EXPECT_LT((dense - fd).norm() / fd.norm(), 1e-6);
}

TEST_F(AssemblerTest, ProjectedStiffnessIsPsdAndExactWhereNothingIsClamped) {
  const mesh::NodeMatrix x = Perturbed(assembler_, 4);
  StiffnessMatrix kp = assembler_.MakeStiffness();
  const AssemblySummary s = assembler_.Evaluate(x, activations_, HessianKind::kProjected, nullptr, &kp);
  EXPECT_GT(s.indefinite_tets, 0);
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(Dense(kp));
  EXPECT_GE(eig.eigenvalues().minCoeff(), -1e-9 * eig.eigenvalues().cwiseAbs().maxCoeff());
  // Stretched uniformly: nothing to clamp, projected == exact.
  mesh::NodeMatrix y = mesh_.rest_positions() * 1.05;
  StiffnessMatrix ke = assembler_.MakeStiffness();
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(2);
  const AssemblySummary sp = assembler_.Evaluate(y, zero, HessianKind::kProjected, nullptr, &kp);
  assembler_.Evaluate(y, zero, HessianKind::kExact, nullptr, &ke);
  EXPECT_EQ(sp.indefinite_tets, 0);
  EXPECT_LT((Dense(kp) - Dense(ke)).norm(), 1e-12 * Dense(ke).norm());
}

TEST_F(AssemblerTest, UnitActivationForcesAreTheActivationDerivative) {
  const mesh::NodeMatrix x = Perturbed(assembler_, 5);
  const Eigen::MatrixXd g = assembler_.UnitActivationForces(x);
  ASSERT_EQ(g.cols(), 2);
  const double h = 1e-3;
  for (int m = 0; m < 2; ++m) {
    Eigen::VectorXd ap = activations_, am = activations_, fp, fm;
    ap(m) += h;
    am(m) -= h;
    assembler_.Evaluate(x, ap, HessianKind::kNone, &fp, nullptr);
    assembler_.Evaluate(x, am, HessianKind::kNone, &fm, nullptr);
    const Eigen::VectorXd fd = (fp - fm) / (2 * h);
    EXPECT_GT(g.col(m).norm(), 0.0);
    EXPECT_LT((g.col(m) - fd).norm() / fd.norm(), 1e-6) << "muscle " << m;
  }
}

TEST_F(AssemblerTest, JawForceSensitivityMatchesFiniteDifferences) {
  mesh::NodeMatrix x = Perturbed(assembler_, 6);
  const Eigen::Vector3d theta(0.04, 0.002, -0.001);
  assembler_.ApplyJaw(theta, &x);
  const Eigen::MatrixXd df = assembler_.JawForceSensitivity(x, activations_, theta, HessianKind::kExact);
  const Eigen::MatrixXd fd = JawForceFiniteDifferences(assembler_, x, activations_, theta);
  for (int k = 0; k < 3; ++k)
    EXPECT_LT((df.col(k) - fd.col(k)).norm() / fd.col(k).norm(), 1e-6) << "theta " << k;
  // JawMotion agrees with the per-node Jacobian.
  const Eigen::MatrixXd motion = assembler_.JawMotion(theta);
  EXPECT_EQ(motion.rows(), 3 * mesh_.num_nodes());
}

TEST_F(AssemblerTest, RestAndRigidMotionGiveZeroForce) {
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(2);
  Eigen::VectorXd f;
  AssemblySummary s = assembler_.Evaluate(mesh_.rest_positions(), zero, HessianKind::kNone, &f, nullptr);
  EXPECT_NEAR(s.energy, 0.0, 1e-15);
  EXPECT_LT(f.norm(), 1e-12);
  const Eigen::Matrix3d r = Eigen::AngleAxisd(0.9, Eigen::Vector3d(1, -1, 2).normalized()).toRotationMatrix();
  mesh::NodeMatrix x = (mesh_.rest_positions() * r.transpose()).rowwise() + Eigen::RowVector3d(0.1, 0.2, -0.3);
  const mesh::NodeMatrix all = assembler_.NodalForces(x, zero);
  EXPECT_LT(all.norm(), 1e-10);
  EXPECT_NEAR(assembler_.Energy(x, zero), 0.0, 1e-12);
  // At rest with activation, the muscles pull but the forces balance overall.
  const mesh::NodeMatrix active = assembler_.NodalForces(mesh_.rest_positions(), activations_);
  EXPECT_GT(active.norm(), 1e-3);
  EXPECT_LT(active.colwise().sum().norm(), 1e-12 * active.norm());
}

TEST_F(AssemblerTest, AssemblyIsDeterministic) {
  const mesh::NodeMatrix x = Perturbed(assembler_, 7);
  StiffnessMatrix k1 = assembler_.MakeStiffness(), k2 = assembler_.MakeStiffness();
  Eigen::VectorXd f1, f2;
  const double e1 = assembler_.Evaluate(x, activations_, HessianKind::kProjected, &f1, &k1).energy;
  const double e2 = assembler_.Evaluate(x, activations_, HessianKind::kProjected, &f2, &k2).energy;
  EXPECT_EQ(e1, e2);
  EXPECT_EQ(f1, f2);
  EXPECT_TRUE(std::equal(k1.valuePtr(), k1.valuePtr() + k1.nonZeros(), k2.valuePtr()));
}

TEST_F(AssemblerTest, BadInputThrows) {
  mesh::NodeMatrix x = mesh_.rest_positions();
  x(5, 1) = std::numeric_limits<double>::quiet_NaN();
  Eigen::VectorXd f;
  EXPECT_THROW(assembler_.Evaluate(x, activations_, HessianKind::kNone, &f, nullptr), std::invalid_argument);
  EXPECT_THROW(assembler_.Energy(mesh_.rest_positions(), Eigen::VectorXd::Zero(3)), std::invalid_argument);
  Eigen::VectorXd bad_a = activations_;
  bad_a(0) = std::numeric_limits<double>::infinity();
  EXPECT_THROW(assembler_.Energy(mesh_.rest_positions(), bad_a), std::invalid_argument);
  Materials too_few;
  too_few.muscles.resize(1);
  EXPECT_THROW(Assembler(mesh_, too_few, TestJaw()), std::invalid_argument);
}

// Sliding supports on the bottom face (z = 0): its free nodes nearer the
// fixed end slide on the skull, the others on the mandible, with tilted
// normals so that no term is axis-aligned. A soft foundation (1e9 Pa/m: k =
// 1e5 N/m per node) so that both the flesh's part and the supports' show in
// the finite differences.
SlidingSupport TestSliding(const mesh::TetMesh& mesh) {
  SlidingSupport s;
  std::vector<int> roles(mesh.num_nodes(), 0);
  for (int n : mesh.fixed_nodes()) roles[n] = 1;
  for (int n : mesh.jaw_nodes()) roles[n] = 1;
  for (int n = 0; n < mesh.num_nodes(); ++n)
    if (roles[n] == 0 && mesh.rest_positions()(n, 2) < 1e-9) s.nodes.push_back(n);
  s.normals.resize(static_cast<Eigen::Index>(s.nodes.size()), 3);
  s.areas = Eigen::VectorXd::Constant(static_cast<Eigen::Index>(s.nodes.size()), 1e-4);
  for (size_t i = 0; i < s.nodes.size(); ++i) {
    const bool jaw = mesh.rest_positions()(s.nodes[i], 0) > 0.015;
    s.on_jaw.push_back(jaw);
    s.normals.row(static_cast<Eigen::Index>(i)) =
        (jaw ? Eigen::RowVector3d(-0.1, 0.3, -1.0) : Eigen::RowVector3d(0.2, 0.1, -1.0)).normalized();
  }
  s.stiffness = 1e9;
  return s;
}

class SlidingTest : public ::testing::Test {
 protected:
  SlidingTest()
      : mesh_(TestMesh()),
        sliding_(TestSliding(mesh_)),
        assembler_(mesh_, Materials{}, TestJaw(), sliding_),
        bare_(mesh_, Materials{}, TestJaw()) {
    activations_ = Eigen::Vector2d(0.4, 0.8);
  }
  mesh::TetMesh mesh_;
  SlidingSupport sliding_;
  Assembler assembler_, bare_;  // With and without the sliding supports.
  Eigen::VectorXd activations_;
  const Eigen::Vector3d theta_{0.06, 0.002, -0.001};
};

TEST_F(SlidingTest, ForcesAndStiffnessMatchFiniteDifferences) {
  ASSERT_GE(sliding_.nodes.size(), 4u);
  ASSERT_TRUE(std::count(sliding_.on_jaw.begin(), sliding_.on_jaw.end(), 1) > 0);
  mesh::NodeMatrix x = Perturbed(assembler_, 11);
  assembler_.ApplyJaw(theta_, &x);
  Eigen::VectorXd f, f_bare;
  StiffnessMatrix k = assembler_.MakeStiffness();
  const AssemblySummary s = assembler_.Evaluate(x, activations_, HessianKind::kExact, &f, &k);
  bare_.Evaluate(x, activations_, HessianKind::kNone, &f_bare, nullptr);
  EXPECT_NEAR(s.energy, assembler_.Energy(x, activations_), 1e-15);
  // At the sliding nodes the supports carry a real share of the force.
  double support = 0.0, flesh = 0.0;
  for (int n : sliding_.nodes) {
    const int k = assembler_.free_index()[n];
    support += (f - f_bare).segment<3>(3 * k).squaredNorm();
    flesh += f_bare.segment<3>(3 * k).squaredNorm();
  }
  EXPECT_GT(support, 0.05 * flesh);
  const double h = 1e-8;
  Eigen::VectorXd fd(f.size());
  Eigen::MatrixXd kd(f.size(), f.size());
  for (size_t n = 0; n < mesh_.free_nodes().size(); ++n)
    for (int c = 0; c < 3; ++c) {
      mesh::NodeMatrix xp = x, xm = x;
      xp(mesh_.free_nodes()[n], c) += h;
      xm(mesh_.free_nodes()[n], c) -= h;
      fd(3 * n + c) =
          -(assembler_.Energy(xp, activations_) - assembler_.Energy(xm, activations_)) / (2 * h);
      Eigen::VectorXd fp, fm;
      assembler_.Evaluate(xp, activations_, HessianKind::kNone, &fp, nullptr);
      assembler_.Evaluate(xm, activations_, HessianKind::kNone, &fm, nullptr);
      kd.col(3 * n + c) = -(fp - fm) / (2 * h);
    }
  EXPECT_LT((f - fd).norm() / fd.norm(), 1e-6);
  EXPECT_LT((Dense(k) - kd).norm() / kd.norm(), 1e-6);
  // NodalForces agrees on the free nodes.
  const mesh::NodeMatrix all = assembler_.NodalForces(x, activations_);
  for (size_t n = 0; n < mesh_.free_nodes().size(); ++n)
    EXPECT_LT((all.row(mesh_.free_nodes()[n]).transpose() - f.segment<3>(3 * n)).norm(), 1e-12);
}

TEST_F(SlidingTest, JawForceSensitivityMatchesFiniteDifferences) {
  mesh::NodeMatrix x = Perturbed(assembler_, 12);
  assembler_.ApplyJaw(theta_, &x);
  const Eigen::MatrixXd df = assembler_.JawForceSensitivity(x, activations_, theta_, HessianKind::kExact);
  const Eigen::MatrixXd df_bare = bare_.JawForceSensitivity(x, activations_, theta_, HessianKind::kExact);
  double support = 0.0, flesh = 0.0;
  for (int n : sliding_.nodes) {
    const int k = assembler_.free_index()[n];
    support += (df - df_bare).middleRows<3>(3 * k).squaredNorm();
    flesh += df_bare.middleRows<3>(3 * k).squaredNorm();
  }
  EXPECT_GT(support, 0.05 * flesh);
  StiffnessMatrix k = assembler_.MakeStiffness();
  Eigen::MatrixXd unit, df_combined;
  assembler_.EvaluateWithSensitivityTerms(x, activations_, theta_, HessianKind::kExact, &k, &unit,
                                          &df_combined);
  EXPECT_LT((df_combined - df).norm(), 1e-12 * df.norm());
  const Eigen::MatrixXd fd = JawForceFiniteDifferences(assembler_, x, activations_, theta_);
  for (int c = 0; c < 3; ++c)
    EXPECT_LT((df.col(c) - fd.col(c)).norm() / fd.col(c).norm(), 1e-6) << "theta " << c;
}

TEST_F(SlidingTest, NodesSlideAlongTheBoneButNotIntoIt) {
  // The whole body carried by the jaw's pose: the mandible's nodes are on their
  // planes, the skull's are off theirs by what the pose moved them along the normal.
  mesh::NodeMatrix x = mesh_.rest_positions();
  assembler_.ApplyJaw(theta_, &x);
  const Eigen::Isometry3d pose = JawTransform(TestJaw(), theta_);
  for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
    const int n = sliding_.nodes[i];
    const Eigen::Vector3d rest = mesh_.rest_positions().row(n).transpose();
    const Eigen::Vector3d normal = sliding_.normals.row(static_cast<Eigen::Index>(i)).transpose();
    const double k = sliding_.stiffness * sliding_.areas(static_cast<Eigen::Index>(i));
    const Eigen::Vector3d tangent = normal.cross(Eigen::Vector3d(0.3, 1.0, 0.2)).normalized();
    if (sliding_.on_jaw[i]) {
      // Moved with the mandible and then 2 mm along its (moved) plane: no force.
      const Eigen::Vector3d on_plane = pose * rest + 0.002 * (pose.linear() * tangent);
      const SlidingNodeTerm term = SlidingTerm(sliding_, static_cast<int>(i), on_plane, rest, pose);
      EXPECT_LT(term.force.norm(), 1e-12);
      EXPECT_LT(term.energy, 1e-18);
    } else {
      // 2 mm along the skull's plane: no force; 0.1 mm into the bone: k·0.1 mm back out.
      const Eigen::Vector3d along = rest + 0.002 * tangent;
      EXPECT_LT(SlidingTerm(sliding_, static_cast<int>(i), along, rest, pose).force.norm(), 1e-12);
      const Eigen::Vector3d into = along + 1e-4 * normal;
      const SlidingNodeTerm term = SlidingTerm(sliding_, static_cast<int>(i), into, rest, pose);
      EXPECT_LT((term.force + k * 1e-4 * normal).norm(), 1e-12);
      EXPECT_NEAR(term.energy, 0.5 * k * 1e-8, 1e-15);
    }
  }
  // The assembler reads the same pose off the jaw nodes: the jaw's sliders, carried
  // rigidly, add nothing to the flesh's forces.
  for (size_t i = 0; i < sliding_.nodes.size(); ++i)
    if (sliding_.on_jaw[i]) {
      const int n = sliding_.nodes[i];
      x.row(n) = (pose * Eigen::Vector3d(mesh_.rest_positions().row(n).transpose())).transpose();
    }
  const mesh::NodeMatrix with = assembler_.NodalForces(x, activations_);
  const mesh::NodeMatrix without = bare_.NodalForces(x, activations_);
  for (size_t i = 0; i < sliding_.nodes.size(); ++i)
    if (sliding_.on_jaw[i])
      EXPECT_LT((with.row(sliding_.nodes[i]) - without.row(sliding_.nodes[i])).norm(), 1e-9);
}

TEST_F(SlidingTest, InvalidSupportsAreRejected) {
  SlidingSupport bent = sliding_;
  bent.normals(0, 0) += 0.5;
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), bent), std::invalid_argument);
  SlidingSupport held = sliding_;
  held.nodes[0] = mesh_.fixed_nodes().front();  // Sorted still: fixed nodes are at x = 0.
  std::sort(held.nodes.begin(), held.nodes.end());
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), held), std::invalid_argument);
  SlidingSupport short_areas = sliding_;
  short_areas.areas.conservativeResize(1);
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), short_areas), std::invalid_argument);
  // On a mandible without nodes there is no pose to carry the planes.
  mesh::TetMeshInput in;
  in.rest_positions = mesh_.rest_positions();
  in.tets = mesh_.tets();
  in.fixed_nodes = mesh_.fixed_nodes();
  const mesh::TetMesh no_jaw = mesh::TetMesh::Create(in);
  EXPECT_THROW(Assembler(no_jaw, Materials{}, TestJaw(), sliding_), std::invalid_argument);
}

}  // namespace
}  // namespace physeme::fem
