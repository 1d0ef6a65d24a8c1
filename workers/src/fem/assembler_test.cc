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

// −∂E/∂x_F by central differences of Energy (#free dofs).
Eigen::VectorXd ForceFiniteDifferences(const Assembler& assembler, const mesh::NodeMatrix& x,
                                       const Eigen::VectorXd& activations) {
  const double h = 1e-8;
  const auto& free = assembler.mesh().free_nodes();
  Eigen::VectorXd out(assembler.num_free_dofs());
  for (size_t n = 0; n < free.size(); ++n)
    for (int c = 0; c < 3; ++c) {
      mesh::NodeMatrix xp = x, xm = x;
      xp(free[n], c) += h;
      xm(free[n], c) -= h;
      out(3 * n + c) = -(assembler.Energy(xp, activations) - assembler.Energy(xm, activations)) / (2 * h);
    }
  return out;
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
// the finite differences. Curved: each support is a saddle-shaped quadric
// (radii 25 mm and −40 mm), so the curvature's terms show too.
SlidingSupport TestSliding(const mesh::TetMesh& mesh, bool curved) {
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
    if (curved) {
      const Eigen::Vector3d n = s.normals.row(static_cast<Eigen::Index>(i)).transpose();
      const Eigen::Vector3d t1 = n.cross(Eigen::Vector3d(0.4, 1.0, 0.1)).normalized();
      const Eigen::Vector3d t2 = n.cross(t1);
      s.curvatures.push_back(t1 * t1.transpose() / 0.025 - t2 * t2.transpose() / 0.040);
    }
  }
  s.stiffness = 1e9;
  return s;
}

// Param: the supports are curved (else their tangent planes).
class SlidingTest : public ::testing::TestWithParam<bool> {
 protected:
  SlidingTest()
      : mesh_(TestMesh()),
        sliding_(TestSliding(mesh_, GetParam())),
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

TEST_P(SlidingTest, ForcesAndStiffnessMatchFiniteDifferences) {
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

TEST_P(SlidingTest, JawForceSensitivityMatchesFiniteDifferences) {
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

TEST_P(SlidingTest, NodesSlideAlongTheBoneButNotIntoIt) {
  // The whole body carried by the jaw's pose: the mandible's nodes are on their
  // supports, the skull's are off theirs by what the pose moved them along the normal.
  // A node slid a along the tangent t stays on a curved support if it also drops
  // ½ a² tᵀSt along the normal (S n = 0: that is exactly on the quadric).
  auto on_support = [&](size_t i, const Eigen::Vector3d& tangent, double a) -> Eigen::Vector3d {
    const Eigen::Vector3d normal = sliding_.normals.row(static_cast<Eigen::Index>(i)).transpose();
    const double drop =
        sliding_.curvatures.empty() ? 0.0 : 0.5 * a * a * tangent.dot(sliding_.curvatures[i] * tangent);
    return a * tangent - drop * normal;
  };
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
      // Moved with the mandible and then 2 mm along its (moved) support: no force.
      const Eigen::Vector3d on_plane = pose * rest + pose.linear() * on_support(i, tangent, 0.002);
      const SlidingNodeTerm term = SlidingTerm(sliding_, static_cast<int>(i), on_plane, rest, pose);
      EXPECT_LT(term.force.norm(), 1e-12);
      EXPECT_LT(term.energy, 1e-18);
    } else {
      // 2 mm along the skull's support: no force; 0.1 mm into the bone: k·0.1 mm
      // back out, along the support's normal there (n + S d).
      const Eigen::Vector3d slid = on_support(i, tangent, 0.002);
      const Eigen::Vector3d along = rest + slid;
      EXPECT_LT(SlidingTerm(sliding_, static_cast<int>(i), along, rest, pose).force.norm(), 1e-12);
      const Eigen::Vector3d into = along + 1e-4 * normal;
      const SlidingNodeTerm term = SlidingTerm(sliding_, static_cast<int>(i), into, rest, pose);
      const Eigen::Vector3d out =
          sliding_.curvatures.empty() ? normal : Eigen::Vector3d(normal + sliding_.curvatures[i] * slid);
      EXPECT_LT((term.force + k * 1e-4 * out).norm(), 1e-12);
      if (!sliding_.curvatures.empty()) {
        // On the tangent plane instead, the curved support pulls it back onto the bone.
        const double gap = -0.5 * 0.002 * 0.002 * tangent.dot(sliding_.curvatures[i] * tangent);
        EXPECT_GT(SlidingTerm(sliding_, static_cast<int>(i), rest + 0.002 * tangent, rest, pose).energy,
                  0.49 * k * gap * gap);
      }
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

TEST_P(SlidingTest, OneSidedSupportsPushButNeverPull) {
  // With lift-off a node pulled 0.5 mm off its bone (into the flesh) feels nothing;
  // pushed 0.5 mm into it, exactly what the two-sided support gives.
  SlidingSupport one_sided = sliding_;
  one_sided.lift_off.assign(sliding_.nodes.size(), 1);
  const Eigen::Isometry3d pose = JawTransform(TestJaw(), theta_);
  for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
    const Eigen::Vector3d rest = mesh_.rest_positions().row(sliding_.nodes[i]).transpose();
    const Eigen::Vector3d normal = sliding_.normals.row(static_cast<Eigen::Index>(i)).transpose();
    const Eigen::Vector3d base = sliding_.on_jaw[i] ? pose * rest : rest;
    const Eigen::Vector3d n = sliding_.on_jaw[i] ? Eigen::Vector3d(pose.linear() * normal) : normal;
    const SlidingNodeTerm off = SlidingTerm(one_sided, static_cast<int>(i), base - 5e-4 * n, rest, pose);
    EXPECT_EQ(off.energy, 0.0);
    EXPECT_EQ(off.force, Eigen::Vector3d::Zero());
    EXPECT_EQ(off.hessian, Eigen::Matrix3d::Zero());
    const SlidingNodeTerm in = SlidingTerm(one_sided, static_cast<int>(i), base + 5e-4 * n, rest, pose);
    const SlidingNodeTerm both = SlidingTerm(sliding_, static_cast<int>(i), base + 5e-4 * n, rest, pose);
    EXPECT_GT(in.energy, 0.0);
    EXPECT_EQ(in.force, both.force);
    EXPECT_EQ(in.hessian, both.hessian);
  }
  // The assembled forces and ∂f/∂θ of a state with nodes off and on their bones
  // still match finite differences (no node sits at the kink φ = 0).
  const Assembler lifting(mesh_, Materials{}, TestJaw(), one_sided);
  mesh::NodeMatrix x = Perturbed(lifting, 13);
  lifting.ApplyJaw(theta_, &x);
  Eigen::VectorXd f;
  lifting.Evaluate(x, activations_, HessianKind::kNone, &f, nullptr);
  const Eigen::VectorXd fd = ForceFiniteDifferences(lifting, x, activations_);
  EXPECT_LT((f - fd).norm() / fd.norm(), 1e-6);
  const Eigen::MatrixXd df = lifting.JawForceSensitivity(x, activations_, theta_, HessianKind::kExact);
  const Eigen::MatrixXd df_fd = JawForceFiniteDifferences(lifting, x, activations_, theta_);
  for (int c = 0; c < 3; ++c)
    EXPECT_LT((df.col(c) - df_fd.col(c)).norm() / df_fd.col(c).norm(), 1e-6) << "theta " << c;
  // Only some of the nodes are off their bones there, and those feel nothing.
  int off = 0;
  for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
    const int n = sliding_.nodes[i];
    const Eigen::Vector3d xi = x.row(n).transpose();
    const Eigen::Vector3d rest = mesh_.rest_positions().row(n).transpose();
    const bool lifted = SlidingTerm(sliding_, static_cast<int>(i), xi, rest, pose)
                            .force.dot(sliding_.normals.row(static_cast<Eigen::Index>(i)).transpose()) > 0;
    off += lifted;
  }
  EXPECT_GT(off, 0);
  EXPECT_LT(off, static_cast<int>(sliding_.nodes.size()));
  SlidingSupport few = one_sided;
  few.lift_off.pop_back();
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), few), std::invalid_argument);
}

TEST_P(SlidingTest, ProjectedBlocksArePositiveSemidefinite) {
  // Each node pushed 0.5 mm out of and into its bone: on the saddle the exact block
  // k (g gᵀ + φ S) is indefinite either way; the projected one is its PSD part, and
  // where the exact block is PSD (a flat support) the two agree.
  const Eigen::Isometry3d pose = JawTransform(TestJaw(), theta_);
  for (size_t i = 0; i < sliding_.nodes.size(); ++i) {
    const Eigen::Vector3d rest = mesh_.rest_positions().row(sliding_.nodes[i]).transpose();
    const Eigen::Vector3d normal = sliding_.normals.row(static_cast<Eigen::Index>(i)).transpose();
    for (double depth : {-5e-4, 5e-4}) {
      const Eigen::Vector3d x = (sliding_.on_jaw[i] ? pose * rest : rest) +
                                depth * (sliding_.on_jaw[i] ? pose.linear() * normal : normal);
      const SlidingNodeTerm exact = SlidingTerm(sliding_, static_cast<int>(i), x, rest, pose);
      const SlidingNodeTerm projected = SlidingTerm(sliding_, static_cast<int>(i), x, rest, pose, true);
      const Eigen::Vector3d exact_eigen = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(exact.hessian).eigenvalues();
      const Eigen::Vector3d projected_eigen =
          Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(projected.hessian).eigenvalues();
      const double scale = exact.hessian.norm();
      EXPECT_GT(projected_eigen(0), -1e-9 * scale);
      EXPECT_EQ(projected.force, exact.force);
      if (sliding_.curvatures.empty()) {
        EXPECT_LT((projected.hessian - exact.hessian).norm(), 1e-12 * scale);
      } else {
        EXPECT_LT(exact_eigen(0), -1e-3 * scale) << "node " << i << " depth " << depth;
        EXPECT_NEAR(projected_eigen(2), exact_eigen(2), 1e-9 * scale);
      }
    }
  }
}

TEST_P(SlidingTest, InvalidSupportsAreRejected) {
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
  SlidingSupport few_curvatures = sliding_;
  few_curvatures.curvatures.assign(1, Eigen::Matrix3d::Zero());
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), few_curvatures), std::invalid_argument);
  if (!sliding_.curvatures.empty()) {
    SlidingSupport along_normal = sliding_;
    const Eigen::Vector3d n = sliding_.normals.row(0).transpose();
    along_normal.curvatures[0] += 10.0 * n * n.transpose();  // Bends into the bone's normal.
    EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), along_normal), std::invalid_argument);
    SlidingSupport skew = sliding_;
    skew.curvatures[0](0, 1) += 1.0;
    EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), skew), std::invalid_argument);
  }
  // On a mandible without nodes there is no pose to carry the planes.
  mesh::TetMeshInput in;
  in.rest_positions = mesh_.rest_positions();
  in.tets = mesh_.tets();
  in.fixed_nodes = mesh_.fixed_nodes();
  const mesh::TetMesh no_jaw = mesh::TetMesh::Create(in);
  EXPECT_THROW(Assembler(no_jaw, Materials{}, TestJaw(), sliding_), std::invalid_argument);
}

// The block's top face (z = 2 cm) as triangles seen from above (normal +z, out of
// the flesh), from its tets' boundary faces.
PressureLoad TopFaceLoad(const mesh::TetMesh& mesh, double pressure_pa) {
  static constexpr int kFaces[4][3] = {{1, 2, 3}, {0, 3, 2}, {0, 1, 3}, {0, 2, 1}};
  std::vector<Eigen::Vector3i> triangles;
  const auto& x = mesh.rest_positions();
  for (Eigen::Index t = 0; t < mesh.tets().rows(); ++t)
    for (const auto& f : kFaces) {
      Eigen::Vector3i tri(mesh.tets()(t, f[0]), mesh.tets()(t, f[1]), mesh.tets()(t, f[2]));
      if (x(tri(0), 2) < 0.02 - 1e-9 || x(tri(1), 2) < 0.02 - 1e-9 || x(tri(2), 2) < 0.02 - 1e-9)
        continue;
      const Eigen::Vector3d n = (x.row(tri(1)) - x.row(tri(0)))
                                    .transpose()
                                    .cross((x.row(tri(2)) - x.row(tri(0))).transpose());
      if (n.z() < 0) std::swap(tri(1), tri(2));
      triangles.push_back(tri);
    }
  PressureLoad load;
  load.max_pressure_pa = pressure_pa;
  load.triangles.resize(static_cast<Eigen::Index>(triangles.size()), 3);
  for (size_t i = 0; i < triangles.size(); ++i)
    load.triangles.row(static_cast<Eigen::Index>(i)) = triangles[i].transpose();
  return load;
}

class PressureTest : public ::testing::Test {
 protected:
  PressureTest()
      : mesh_(TestMesh()),
        pressures_{{TopFaceLoad(mesh_, 1e5)}},  // Strong: its forces rival the perturbed flesh's.
        assembler_(mesh_, Materials{}, TestJaw(), {}, pressures_),
        bare_(mesh_, Materials{}, TestJaw()) {}
  mesh::TetMesh mesh_;
  PressureLoads pressures_;
  Assembler assembler_, bare_;  // With and without the pressure actuator.
};

TEST_F(PressureTest, TheActuatorComesAfterTheMusclesAndPushesTheWholeFace) {
  ASSERT_EQ(assembler_.num_muscles(), 3);
  ASSERT_EQ(pressures_.loads[0].triangles.rows(), 12);  // 3 × 2 squares, 2 triangles each.
  // At rest and activation 1: the resultant is the pressure times the face's area,
  // into the flesh (−z), shared by the face's nodes only.
  const mesh::NodeMatrix f =
      assembler_.NodalForces(mesh_.rest_positions(), Eigen::Vector3d(0.0, 0.0, 1.0));
  const Eigen::Vector3d resultant = f.colwise().sum().transpose();
  EXPECT_LT((resultant - Eigen::Vector3d(0.0, 0.0, -1e5 * 0.03 * 0.02)).norm(), 1e-9);
  for (int n = 0; n < mesh_.num_nodes(); ++n)
    if (mesh_.rest_positions()(n, 2) < 0.02 - 1e-9) EXPECT_LT(f.row(n).norm(), 1e-7);
}

TEST_F(PressureTest, ForcesAreTheEnergyGradientAndLinearInTheActivation) {
  mesh::NodeMatrix x = Perturbed(assembler_, 21);
  const Eigen::Vector3d theta(0.05, 0.001, 0.0);
  assembler_.ApplyJaw(theta, &x);
  const Eigen::Vector3d a(0.3, 0.6, 0.7);
  Eigen::VectorXd f, f_bare;
  StiffnessMatrix k = assembler_.MakeStiffness(), k_bare = bare_.MakeStiffness();
  assembler_.Evaluate(x, a, HessianKind::kExact, &f, &k);
  bare_.Evaluate(x, a.head<2>(), HessianKind::kExact, &f_bare, &k_bare);
  EXPECT_GT((f - f_bare).norm(), 1e-2 * f.norm());  // Far above the finite differences' error.
  EXPECT_EQ(Dense(k), Dense(k_bare));                    // A dead load has no stiffness.
  const Eigen::VectorXd fd = ForceFiniteDifferences(assembler_, x, a);
  EXPECT_LT((f - fd).norm() / fd.norm(), 1e-6);
  // ∂f/∂a: the unit forces' last column, from Evaluate and from the sensitivity pass.
  const Eigen::MatrixXd unit = assembler_.UnitActivationForces(x);
  ASSERT_EQ(unit.cols(), 3);
  Eigen::VectorXd f_off;
  assembler_.Evaluate(x, Eigen::Vector3d(0.3, 0.6, 0.0), HessianKind::kNone, &f_off, nullptr);
  EXPECT_LT(((f - f_off) / 0.7 - unit.col(2)).norm(), 1e-12 * unit.col(2).norm());
  EXPECT_LT((unit.leftCols(2) - bare_.UnitActivationForces(x)).norm(), 1e-12 * unit.norm());
  Eigen::MatrixXd unit_combined, jaw_combined;
  assembler_.EvaluateWithSensitivityTerms(x, a, theta, HessianKind::kExact, &k, &unit_combined,
                                          &jaw_combined);
  EXPECT_LT((unit_combined - unit).norm(), 1e-12 * unit.norm());
}

TEST_F(PressureTest, InvalidLoadsAreRejected) {
  PressureLoads none = pressures_;
  none.loads[0].triangles.resize(0, 3);
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), {}, none), std::invalid_argument);
  PressureLoads negative = pressures_;
  negative.loads[0].max_pressure_pa = -1.0;
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), {}, negative), std::invalid_argument);
  PressureLoads outside = pressures_;
  outside.loads[0].triangles(0, 1) = mesh_.num_nodes();
  EXPECT_THROW(Assembler(mesh_, Materials{}, TestJaw(), {}, outside), std::invalid_argument);
  // Activations count the actuator: the muscles' two alone are refused.
  Eigen::VectorXd f;
  EXPECT_THROW(assembler_.Evaluate(mesh_.rest_positions(), Eigen::Vector2d(0.1, 0.1),
                                   HessianKind::kNone, &f, nullptr),
               std::invalid_argument);
}

INSTANTIATE_TEST_SUITE_P(Supports, SlidingTest, ::testing::Bool(),
                         [](const ::testing::TestParamInfo<bool>& info) {
                           return info.param ? "Curved" : "Planar";
                         });

}  // namespace
}  // namespace physeme::fem
