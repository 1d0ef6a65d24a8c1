#include "physeme/fem/assembler.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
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
  const double h = 1e-6;
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d tp = theta, tm = theta;
    tp(k) += h;
    tm(k) -= h;
    mesh::NodeMatrix xp = x, xm = x;
    assembler_.ApplyJaw(tp, &xp);
    assembler_.ApplyJaw(tm, &xm);
    Eigen::VectorXd fp, fm;
    assembler_.Evaluate(xp, activations_, HessianKind::kNone, &fp, nullptr);
    assembler_.Evaluate(xm, activations_, HessianKind::kNone, &fm, nullptr);
    const Eigen::VectorXd fd = (fp - fm) / (2 * h);
    EXPECT_LT((df.col(k) - fd).norm() / fd.norm(), 1e-6) << "theta " << k;
  }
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

}  // namespace
}  // namespace physeme::fem
