#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "physeme/material/element.h"
#include "physeme/mesh/generators.h"
#include "physeme/solve/newton.h"

namespace physeme::solve {
namespace {

using mesh::NodeMatrix;

// 4 × 2 × 2 cm block: x = 0 fixed to the skull, x = 4 cm driven by the jaw,
// two muscles (upper and lower half) with fibers along x.
class SensitivityTest : public ::testing::Test {
 protected:
  SensitivityTest() : mesh_(Make()), assembler_(mesh_, MakeMaterials(), MakeJaw()) {}

  static mesh::TetMesh Make() {
    mesh::BlockOptions b;
    b.nx = 4;
    b.ny = 2;
    b.nz = 2;
    b.size = Eigen::Vector3d(0.04, 0.02, 0.02);
    mesh::TetMeshInput in = mesh::MakeBlock(b);
    for (Eigen::Index t = 0; t < in.tets.rows(); ++t) {
      double z = 0.0;
      for (int a = 0; a < 4; ++a) z += in.rest_positions(in.tets(t, a), 2) / 4.0;
      in.muscle_ids[t] = z > 0.01 ? 0 : 1;
      in.fibers.row(t) = Eigen::RowVector3d(1.0, 0.0, z > 0.01 ? 0.1 : -0.1).normalized();
    }
    in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.x() < 1e-9; });
    in.jaw_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.x() > 0.04 - 1e-9; });
    return mesh::TetMesh::Create(in);
  }
  static fem::Materials MakeMaterials() {
    fem::Materials m;
    m.muscles.resize(2);
    for (auto& f : m.muscles) f.sigma_max = 2e4;  // moderate strains
    return m;
  }
  static fem::JawFrame MakeJaw() {
    fem::JawFrame j;
    j.tmj_point = Eigen::Vector3d(0.06, 0.01, 0.03);
    j.tmj_axis = Eigen::Vector3d(0.0, 1.0, 0.0);
    j.slide_direction = Eigen::Vector3d(1.0, 0.0, 0.0);
    j.condyle_distance = 0.08;
    return j;
  }
  static NewtonOptions Tight() {
    NewtonOptions o;
    o.absolute_tolerance = 1e-12;
    o.relative_tolerance = 1e-14;
    return o;
  }

  NodeMatrix Equilibrium(QuasistaticSolver* solver, const Eigen::VectorXd& a, const Eigen::Vector3d& theta,
                         const NodeMatrix& start) {
    NodeMatrix x = start;
    const NewtonSummary s = solver->Solve(a, theta, &x);
    EXPECT_EQ(s.status, NewtonStatus::kConverged) << s.message;
    return x;
  }

  static Eigen::VectorXd Flat(const NodeMatrix& x) {
    return Eigen::Map<const Eigen::VectorXd>(x.data(), x.size());
  }

  mesh::TetMesh mesh_;
  fem::Assembler assembler_;
};

TEST_F(SensitivityTest, MatchFiniteDifferencesOfTheEquilibrium) {
  QuasistaticSolver solver(assembler_, Tight());
  const Eigen::VectorXd a = Eigen::Vector2d(0.5, 0.4);
  const Eigen::Vector3d theta(0.05, 0.001, -0.0005);
  const NodeMatrix x = Equilibrium(&solver, a, theta, mesh_.rest_positions());
  const Sensitivities s = solver.ComputeSensitivities(x, a, theta);
  ASSERT_TRUE(s.ok);
  EXPECT_FALSE(s.approximate);
  ASSERT_EQ(s.dx_da.rows(), 3 * mesh_.num_nodes());
  ASSERT_EQ(s.dx_da.cols(), 2);
  ASSERT_EQ(s.dx_dtheta.cols(), 3);

  // The passive fiber curve is only C¹ at ε = 0 (slope jump); keep every
  // fiber away from it so the finite differences stay on one side.
  double min_abs_strain = 1e9;
  for (int t = 0; t < mesh_.num_tets(); ++t) {
    material::TetNodes nodes;
    for (int c = 0; c < 4; ++c) nodes.row(c) = x.row(mesh_.tets()(t, c));
    const double strain =
        (material::DeformationGradient(nodes, mesh_.dm_inverse(t)) * mesh_.fiber(t)).norm() - 1.0;
    min_abs_strain = std::min(min_abs_strain, std::abs(strain));
  }
  ASSERT_GT(min_abs_strain, 1e-3);
  // Element Hessians are indefinite in places, yet the exact K_FF is SPD.
  EXPECT_GT(s.indefinite_tets, 0);

  for (int m = 0; m < 2; ++m) {
    const double h = 3e-4;
    Eigen::VectorXd ap = a, am = a;
    ap(m) += h;
    am(m) -= h;
    const Eigen::VectorXd fd =
        (Flat(Equilibrium(&solver, ap, theta, x)) - Flat(Equilibrium(&solver, am, theta, x))) / (2 * h);
    EXPECT_LT((s.dx_da.col(m) - fd).norm() / fd.norm(), 1e-6) << "muscle " << m;
  }
  const double steps[3] = {1e-4, 1e-5, 1e-5};
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d tp = theta, tm = theta;
    tp(k) += steps[k];
    tm(k) -= steps[k];
    const Eigen::VectorXd fd =
        (Flat(Equilibrium(&solver, a, tp, x)) - Flat(Equilibrium(&solver, a, tm, x))) / (2 * steps[k]);
    EXPECT_LT((s.dx_dtheta.col(k) - fd).norm() / fd.norm(), 1e-6) << "theta " << k;
  }
}

TEST_F(SensitivityTest, FixedNodesDoNotMoveAndJawRowsAreTheJawMotion) {
  QuasistaticSolver solver(assembler_, Tight());
  const Eigen::VectorXd a = Eigen::Vector2d(0.1, 0.4);
  const Eigen::Vector3d theta(0.02, 0.0, 0.0);
  const NodeMatrix x = Equilibrium(&solver, a, theta, mesh_.rest_positions());
  const Sensitivities s = solver.ComputeSensitivities(x, a, theta);
  ASSERT_TRUE(s.ok);
  for (int n : mesh_.fixed_nodes()) {
    EXPECT_TRUE(s.dx_da.middleRows<3>(3 * n).isZero());
    EXPECT_TRUE(s.dx_dtheta.middleRows<3>(3 * n).isZero());
  }
  const Eigen::MatrixXd motion = assembler_.JawMotion(theta);
  for (int n : mesh_.jaw_nodes()) {
    EXPECT_TRUE(s.dx_da.middleRows<3>(3 * n).isZero());
    EXPECT_TRUE(s.dx_dtheta.middleRows<3>(3 * n).isApprox(motion.middleRows<3>(3 * n)));
  }
  // The factorization is kept as the PCG preconditioner of the next frame.
  EXPECT_TRUE(solver.cholesky().factorized());
}

TEST_F(SensitivityTest, FallsBackToTheProjectedStiffnessWhenTheExactOneIsNotSpd) {
  QuasistaticSolver solver(assembler_, Tight());
  // Far from equilibrium with an interior node pushed through its neighbours,
  // the exact K_FF is indefinite.
  NodeMatrix x = mesh_.rest_positions();
  const int inner = 2 + 5 * (1 + 3 * 1);  // node (2, 1, 1)
  ASSERT_EQ(mesh_.role(inner), mesh::NodeRole::kFree);
  x(inner, 2) -= 0.025;
  const Eigen::VectorXd a = Eigen::Vector2d(0.2, 0.2);
  const Sensitivities s = solver.ComputeSensitivities(x, a, Eigen::Vector3d::Zero());
  ASSERT_TRUE(s.ok);
  EXPECT_TRUE(s.approximate);
  EXPECT_GT(s.indefinite_tets, 0);
  EXPECT_TRUE(s.dx_da.allFinite());
  EXPECT_TRUE(s.dx_dtheta.allFinite());
}


TEST_F(SensitivityTest, SkippingTheIndefiniteCountGivesIdenticalSensitivities) {
  const Eigen::VectorXd a = Eigen::Vector2d(0.5, 0.4);
  const Eigen::Vector3d theta(0.05, 0.001, -0.0005);
  QuasistaticSolver counting(assembler_, Tight());
  const NodeMatrix x = Equilibrium(&counting, a, theta, mesh_.rest_positions());
  NewtonOptions o = Tight();
  o.count_indefinite_tets = false;
  QuasistaticSolver skipping(assembler_, o);
  const Sensitivities with = counting.ComputeSensitivities(x, a, theta);
  const Sensitivities without = skipping.ComputeSensitivities(x, a, theta);
  ASSERT_TRUE(with.ok);
  ASSERT_TRUE(without.ok);
  EXPECT_GT(with.indefinite_tets, 0);
  EXPECT_EQ(without.indefinite_tets, -1);
  EXPECT_EQ(with.approximate, without.approximate);
  EXPECT_TRUE(with.dx_da == without.dx_da);
  EXPECT_TRUE(with.dx_dtheta == without.dx_dtheta);
}

TEST_F(SensitivityTest, FusedSensitivityTermsMatchTheSeparatePasses) {
  const Eigen::VectorXd a = Eigen::Vector2d(0.5, 0.4);
  const Eigen::Vector3d theta(0.05, 0.001, -0.0005);
  QuasistaticSolver solver(assembler_, Tight());
  const NodeMatrix x = Equilibrium(&solver, a, theta, mesh_.rest_positions());
  for (material::HessianKind kind : {material::HessianKind::kExact, material::HessianKind::kProjected}) {
    fem::StiffnessMatrix separate = assembler_.MakeStiffness(), fused = assembler_.MakeStiffness();
    const fem::AssemblySummary s1 = assembler_.Evaluate(x, a, kind, nullptr, &separate, true);
    Eigen::MatrixXd g, jaw;
    const fem::AssemblySummary s2 =
        assembler_.EvaluateWithSensitivityTerms(x, a, theta, kind, &fused, &g, &jaw, true);
    EXPECT_EQ(s1.energy, s2.energy);
    EXPECT_EQ(s1.indefinite_tets, s2.indefinite_tets);
    EXPECT_TRUE(Eigen::Map<const Eigen::VectorXd>(separate.valuePtr(), separate.nonZeros()) ==
                Eigen::Map<const Eigen::VectorXd>(fused.valuePtr(), fused.nonZeros()));
    EXPECT_TRUE(g == assembler_.UnitActivationForces(x));
    EXPECT_TRUE(jaw == assembler_.JawForceSensitivity(x, a, theta, kind));
  }
}

TEST_F(SensitivityTest, ChordStepsReachTheSameEquilibrium) {
  const Eigen::VectorXd a = Eigen::Vector2d(0.5, 0.4);
  const Eigen::Vector3d theta(0.05, 0.001, -0.0005);
  NewtonOptions o = Tight();
  o.absolute_tolerance = 1e-9;
  o.relative_tolerance = 1e-8;
  QuasistaticSolver plain(assembler_, o);
  const NodeMatrix x0 = Equilibrium(&plain, a, theta, mesh_.rest_positions());
  o.chord_contraction = 0.5;
  QuasistaticSolver chord(assembler_, o);
  ASSERT_TRUE(chord.ComputeSensitivities(x0, a, theta).ok);  // Caches a factorization at x0.
  const Eigen::VectorXd a1 = Eigen::Vector2d(0.52, 0.41);
  NodeMatrix xp = x0, xc = x0;
  const NewtonSummary sp = plain.Solve(a1, theta, &xp);
  const NewtonSummary sc = chord.Solve(a1, theta, &xc);
  ASSERT_EQ(sp.status, NewtonStatus::kConverged) << sp.message;
  ASSERT_EQ(sc.status, NewtonStatus::kConverged) << sc.message;
  EXPECT_GT(sc.chord_iterations, 0);
  EXPECT_EQ(sp.chord_iterations, 0);
  EXPECT_EQ(sc.factorizations, 0);
  EXPECT_LT((Flat(xc) - Flat(xp)).cwiseAbs().maxCoeff(), 1e-9);
  NewtonOptions bad = o;
  bad.chord_contraction = 1.0;
  EXPECT_FALSE(bad.IsValid(nullptr));
}

}  // namespace
}  // namespace physeme::solve
