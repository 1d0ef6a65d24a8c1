#include "physeme/solve/newton.h"

#include <gtest/gtest.h>

#include <Eigen/LU>
#include <cmath>
#include <cstdio>
#include <limits>
#include <stdexcept>

#include "physeme/material/element.h"
#include "physeme/mesh/generators.h"

namespace physeme::solve {
namespace {

using mesh::NodeMatrix;

bool OnBoundary(const Eigen::Vector3d& p, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  for (int c = 0; c < 3; ++c)
    if (std::abs(p(c) - lo(c)) < 1e-9 || std::abs(p(c) - hi(c)) < 1e-9) return true;
  return false;
}

double MinJ(const mesh::TetMesh& mesh, const NodeMatrix& x) {
  double j = std::numeric_limits<double>::infinity();
  for (int t = 0; t < mesh.num_tets(); ++t) {
    material::TetNodes nodes;
    for (int c = 0; c < 4; ++c) nodes.row(c) = x.row(mesh.tets()(t, c));
    j = std::min(j, material::DeformationGradient(nodes, mesh.dm_inverse(t)).determinant());
  }
  return j;
}

NewtonOptions Tight() {
  NewtonOptions o;
  o.absolute_tolerance = 1e-11;
  o.relative_tolerance = 1e-12;
  return o;
}

TEST(NewtonTest, PatchTestReproducesAnAffineField) {
  mesh::BlockOptions b;
  b.nx = 4;
  b.ny = 3;
  b.nz = 3;
  b.size = Eigen::Vector3d(0.04, 0.03, 0.03);
  mesh::TetMeshInput in = mesh::MakeBlock(b);
  in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [&](const Eigen::Vector3d& p) {
    return OnBoundary(p, Eigen::Vector3d::Zero(), b.size);
  });
  const mesh::TetMesh mesh = mesh::TetMesh::Create(in);
  ASSERT_GT(mesh.free_nodes().size(), 0u);
  const fem::Assembler assembler(mesh, fem::Materials{});
  Eigen::Matrix3d a;
  a << 1.1, 0.05, 0.0, 0.02, 0.95, 0.03, 0.0, -0.04, 1.02;
  const Eigen::RowVector3d c(0.001, -0.002, 0.003);
  const NodeMatrix affine = (mesh.rest_positions() * a.transpose()).rowwise() + c;
  NodeMatrix x = mesh.rest_positions();
  for (int n : mesh.fixed_nodes()) x.row(n) = affine.row(n);
  QuasistaticSolver solver(assembler, Tight());
  const NewtonSummary s = solver.Solve(Eigen::VectorXd(), Eigen::Vector3d::Zero(), &x);
  EXPECT_EQ(s.status, NewtonStatus::kConverged) << s.message;
  EXPECT_LT((x - affine).cwiseAbs().maxCoeff(), 1e-12);  // metres, on a 1 cm grid
}

// Uniaxial stretch λ along x with the lateral faces free. The lateral stretch μ
// comes from a 1D root-find of P22(diag(λ, μ, μ)) = 0 on the same energy; the
// end faces are placed at (λX, μY, μZ) and the FEM must (a) keep the whole
// block uniform with traction-free sides, (b) carry the end force P11·A0.
// With a large bulk modulus P11 approaches the closed-form incompressible
// Mooney–Rivlin nominal stress 2(λ − λ⁻²)(μ10 + μ01/λ).
TEST(NewtonTest, UniaxialStretchMatchesTheScalarRootFindAndClosedForm) {
  for (double kappa_ratio : {10.0, 1e4}) {
    material::MooneyRivlinParams mr;
    mr.kappa = kappa_ratio * mr.mu10;
    const double lambda = 1.25;
    auto p22 = [&](double mu) {
      return material::EvaluateMooneyRivlin(mr, Eigen::Vector3d(lambda, mu, mu).asDiagonal(),
                                            material::HessianKind::kNone)
          .stress(1, 1);
    };
    double lo = 0.5, hi = 1.0;  // p22(lo) < 0 < p22(hi)
    ASSERT_LT(p22(lo), 0.0);
    ASSERT_GT(p22(hi), 0.0);
    for (int i = 0; i < 200; ++i) {
      const double mid = 0.5 * (lo + hi);
      (p22(mid) < 0.0 ? lo : hi) = mid;
    }
    const double mu = 0.5 * (lo + hi);
    const double p11 = material::EvaluateMooneyRivlin(mr, Eigen::Vector3d(lambda, mu, mu).asDiagonal(),
                                                      material::HessianKind::kNone)
                           .stress(0, 0);
    if (kappa_ratio > 1e3) {
      const double closed = 2.0 * (lambda - 1.0 / (lambda * lambda)) * (mr.mu10 + mr.mu01 / lambda);
      EXPECT_NEAR(p11, closed, 1e-3 * closed);
      EXPECT_NEAR(mu, 1.0 / std::sqrt(lambda), 1e-3);
    }

    mesh::BlockOptions b;
    b.nx = 4;
    b.ny = 2;
    b.nz = 2;
    b.size = Eigen::Vector3d(0.04, 0.02, 0.02);
    b.origin = Eigen::Vector3d(0.0, -0.01, -0.01);
    mesh::TetMeshInput in = mesh::MakeBlock(b);
    in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) {
      return p.x() < 1e-9 || p.x() > 0.04 - 1e-9;
    });
    const mesh::TetMesh mesh = mesh::TetMesh::Create(in);
    fem::Materials materials;
    materials.regions = {mr};
    const fem::Assembler assembler(mesh, materials);
    const NodeMatrix uniform = mesh.rest_positions() * Eigen::Vector3d(lambda, mu, mu).asDiagonal();
    NodeMatrix x = mesh.rest_positions();
    for (int n : mesh.fixed_nodes()) x.row(n) = uniform.row(n);
    QuasistaticSolver solver(assembler, Tight());
    const NewtonSummary s = solver.Solve(Eigen::VectorXd(), Eigen::Vector3d::Zero(), &x);
    ASSERT_EQ(s.status, NewtonStatus::kConverged) << s.message;
    EXPECT_LT((x - uniform).cwiseAbs().maxCoeff(), 1e-10);
    const NodeMatrix forces = assembler.NodalForces(x, Eigen::VectorXd());
    Eigen::RowVector3d end_force = Eigen::RowVector3d::Zero();
    for (int n : mesh.fixed_nodes())
      if (mesh.rest_positions()(n, 0) > 0.02) end_force += forces.row(n);
    const double area = 0.02 * 0.02;
    EXPECT_NEAR(-end_force.x(), p11 * area, 1e-8 * p11 * area);
    EXPECT_LT(end_force.tail<2>().norm(), 1e-8 * p11 * area);
  }
}

// A 5 × 3 × 3 block clamped at both ends, and a state with two interior
// nodes pushed through their neighbours (inverted elements).
mesh::TetMesh ClampedBlock() {
  mesh::BlockOptions b;
  b.nx = 5;
  b.ny = 3;
  b.nz = 3;
  b.size = Eigen::Vector3d(0.05, 0.03, 0.03);
  mesh::TetMeshInput in = mesh::MakeBlock(b);
  in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) {
    return p.x() < 1e-9 || p.x() > 0.05 - 1e-9;
  });
  return mesh::TetMesh::Create(in);
}

NodeMatrix InvertedState(const mesh::TetMesh& mesh) {
  NodeMatrix x = mesh.rest_positions();
  const int i1 = 2 + 6 * (1 + 4 * 1), i2 = 3 + 6 * (2 + 4 * 2);
  x(i1, 0) += 0.018;
  x(i1, 1) += 0.012;
  x(i2, 2) -= 0.016;
  return x;
}

TEST(NewtonTest, RecoversFromInvertedElements) {
  const mesh::TetMesh mesh = ClampedBlock();
  const fem::Assembler assembler(mesh, fem::Materials{});
  NodeMatrix x = InvertedState(mesh);
  ASSERT_LT(MinJ(mesh, x), 0.0);
  QuasistaticSolver solver(assembler, Tight());
  const NewtonSummary s = solver.Solve(Eigen::VectorXd(), Eigen::Vector3d::Zero(), &x);
  EXPECT_EQ(s.status, NewtonStatus::kConverged) << s.message;
  EXPECT_GT(MinJ(mesh, x), 0.0);
  EXPECT_LT((x - mesh.rest_positions()).cwiseAbs().maxCoeff(), 1e-9);
}

// The exact Hessian first (projected_hessian = false) with PCG on a cached
// factorization, from inverted elements: the exact K is indefinite there.
// CG meets the negative curvature and the projected K is factored at once;
// no factorization is spent on the indefinite exact K (each such iteration
// used to cost a failed and a projected factorization: 8 failed here).
TEST(NewtonTest, PcgMeetingNegativeCurvatureFactorsTheProjectedHessianAtOnce) {
  const mesh::TetMesh mesh = ClampedBlock();
  const fem::Assembler assembler(mesh, fem::Materials{});
  NewtonOptions o = Tight();
  o.projected_hessian = false;
  o.linear_solver = LinearSolverType::kPcgWithPreviousFactor;
  QuasistaticSolver solver(assembler, o);
  const NodeMatrix inverted = InvertedState(mesh);
  ASSERT_LT(MinJ(mesh, inverted), 0.0);
  NodeMatrix x = inverted;  // The first solve leaves its last factorization cached ...
  ASSERT_EQ(solver.Solve(Eigen::VectorXd(), Eigen::Vector3d::Zero(), &x).status,
            NewtonStatus::kConverged);
  x = inverted;  // ... which the second one's PCG uses.
  const NewtonSummary s = solver.Solve(Eigen::VectorXd(), Eigen::Vector3d::Zero(), &x);
  EXPECT_EQ(s.status, NewtonStatus::kConverged) << s.message;
  EXPECT_GT(s.projected_fallbacks, 0);
  EXPECT_GT(s.factorizations, 0);
  EXPECT_EQ(s.failed_factorizations, 0);
  EXPECT_LT((x - mesh.rest_positions()).cwiseAbs().maxCoeff(), 1e-9);
}

class MuscleBundleTest : public ::testing::Test {
 protected:
  MuscleBundleTest() : mesh_(Make()), assembler_(mesh_, fem::Materials{}) {}
  static mesh::TetMesh Make() {
    mesh::BlockOptions b;
    b.nx = 6;
    b.ny = 2;
    b.nz = 2;
    b.size = Eigen::Vector3d(0.06, 0.02, 0.02);
    b.muscle_id = 0;
    b.fiber = Eigen::Vector3d::UnitX();
    mesh::TetMeshInput in = mesh::MakeBlock(b);
    in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.x() < 1e-9; });
    return mesh::TetMesh::Create(in);
  }
  // Mean x displacement of the free end.
  double EndDisplacement(const NodeMatrix& x) const {
    double sum = 0.0;
    int count = 0;
    for (int n = 0; n < mesh_.num_nodes(); ++n)
      if (mesh_.rest_positions()(n, 0) > 0.06 - 1e-9) {
        sum += x(n, 0) - mesh_.rest_positions()(n, 0);
        ++count;
      }
    return sum / count;
  }
  mesh::TetMesh mesh_;
  fem::Assembler assembler_;
};

TEST_F(MuscleBundleTest, ShortensMonotonicallyWithActivation) {
  QuasistaticSolver solver(assembler_);
  double previous = 0.0;
  for (double a : {0.25, 0.5, 1.0}) {
    NodeMatrix x = mesh_.rest_positions();
    const NewtonSummary s = solver.Solve(Eigen::VectorXd::Constant(1, a), Eigen::Vector3d::Zero(), &x);
    ASSERT_EQ(s.status, NewtonStatus::kConverged) << "a = " << a << ": " << s.message;
    const double d = EndDisplacement(x);
    EXPECT_LT(d, previous) << "a = " << a;
    EXPECT_GT(MinJ(mesh_, x), 0.0);
    previous = d;
  }
  // At zero activation the rest state is the equilibrium.
  NodeMatrix x = mesh_.rest_positions();
  const NewtonSummary s = solver.Solve(Eigen::VectorXd::Zero(1), Eigen::Vector3d::Zero(), &x);
  EXPECT_EQ(s.iterations, 0);
  EXPECT_EQ(s.status, NewtonStatus::kConverged);
}

TEST_F(MuscleBundleTest, PcgWithPreviousFactorAndExactHessianAgreeWithCholesky) {
  NewtonOptions chol = Tight();
  QuasistaticSolver reference(assembler_, chol);
  NodeMatrix x0 = mesh_.rest_positions();
  ASSERT_EQ(reference.Solve(Eigen::VectorXd::Constant(1, 0.2), Eigen::Vector3d::Zero(), &x0).status,
            NewtonStatus::kConverged);
  NodeMatrix x_ref = x0;
  const NewtonSummary sr = reference.Solve(Eigen::VectorXd::Constant(1, 0.22), Eigen::Vector3d::Zero(), &x_ref);
  ASSERT_EQ(sr.status, NewtonStatus::kConverged);

  NewtonOptions pcg = Tight();
  pcg.linear_solver = LinearSolverType::kPcgWithPreviousFactor;
  QuasistaticSolver warm(assembler_, pcg);
  NodeMatrix x_prev = mesh_.rest_positions();
  ASSERT_EQ(warm.Solve(Eigen::VectorXd::Constant(1, 0.2), Eigen::Vector3d::Zero(), &x_prev).status,
            NewtonStatus::kConverged);
  NodeMatrix x_pcg = x_prev;
  const NewtonSummary sp = warm.Solve(Eigen::VectorXd::Constant(1, 0.22), Eigen::Vector3d::Zero(), &x_pcg);
  ASSERT_EQ(sp.status, NewtonStatus::kConverged) << sp.message;
  EXPECT_GT(sp.pcg_iterations, 0);
  EXPECT_LT(sp.factorizations, sr.factorizations);
  EXPECT_LT((x_pcg - x_ref).cwiseAbs().maxCoeff(), 1e-10);

  NewtonOptions exact = Tight();
  exact.projected_hessian = false;
  QuasistaticSolver ex(assembler_, exact);
  NodeMatrix x_ex = x0;
  const NewtonSummary se = ex.Solve(Eigen::VectorXd::Constant(1, 0.22), Eigen::Vector3d::Zero(), &x_ex);
  ASSERT_EQ(se.status, NewtonStatus::kConverged) << se.message;
  EXPECT_LT((x_ex - x_ref).cwiseAbs().maxCoeff(), 1e-10);
}

// step_tolerance ends a warm-started chord/PCG solve once a full step moves
// no node by more than the tolerance: fewer iterations, and the result within
// about that distance of the tight solution.
TEST_F(MuscleBundleTest, StepToleranceStopsWithinThatDistanceOfTheSolution) {
  QuasistaticSolver reference(assembler_, Tight());
  NodeMatrix x0 = mesh_.rest_positions();
  ASSERT_EQ(reference.Solve(Eigen::VectorXd::Constant(1, 0.3), Eigen::Vector3d::Zero(), &x0).status,
            NewtonStatus::kConverged);
  NodeMatrix x_ref = x0;
  ASSERT_EQ(reference.Solve(Eigen::VectorXd::Constant(1, 0.33), Eigen::Vector3d::Zero(), &x_ref).status,
            NewtonStatus::kConverged);

  auto solve = [&](double step_tolerance, NodeMatrix* x) {
    NewtonOptions o = Tight();
    o.linear_solver = LinearSolverType::kPcgWithPreviousFactor;
    o.chord_contraction = 0.5;
    o.step_tolerance = step_tolerance;
    QuasistaticSolver solver(assembler_, o);
    *x = x0;  // Factor at a = 0.3 cached, as in a warm-started sequence.
    EXPECT_EQ(solver.Solve(Eigen::VectorXd::Constant(1, 0.3), Eigen::Vector3d::Zero(), x).status,
              NewtonStatus::kConverged);
    return solver.Solve(Eigen::VectorXd::Constant(1, 0.33), Eigen::Vector3d::Zero(), x);
  };
  NodeMatrix x_tight, x_loose;
  const NewtonSummary tight = solve(0.0, &x_tight);
  const double tolerance = 1e-5;  // The block's end moves by millimetres.
  const NewtonSummary loose = solve(tolerance, &x_loose);
  ASSERT_EQ(tight.status, NewtonStatus::kConverged) << tight.message;
  ASSERT_EQ(loose.status, NewtonStatus::kConverged) << loose.message;
  EXPECT_LT(loose.iterations, tight.iterations);
  EXPECT_LT((x_tight - x_ref).cwiseAbs().maxCoeff(), 1e-10);
  const double error = (x_loose - x_ref).rowwise().norm().maxCoeff();
  EXPECT_GT(error, 0.0);
  EXPECT_LT(error, tolerance);
  std::printf("  iterations: tight %d, step tolerance %g m %d (node error %.2e m)\n",
              tight.iterations, tolerance, loose.iterations, error);

  NewtonOptions bad;
  bad.step_tolerance = -1.0;
  EXPECT_FALSE(bad.IsValid(nullptr));
}

// A chord step that the cached factorization cannot make contract is not
// tried again with that factorization: the next solve goes straight to
// Newton (PCG on the fresh K, preconditioned by the old factor), and chord
// steps come back once a new factorization is cached.
TEST_F(MuscleBundleTest, ARejectedChordStepIsNotRetriedUntilTheNextFactorization) {
  NewtonOptions o = Tight();
  o.linear_solver = LinearSolverType::kPcgWithPreviousFactor;
  // CG on the (SPD) projected K always succeeds: no factorization in between.
  o.exact_hessian_near_solution = false;
  o.pcg_max_iterations = 500;
  o.chord_contraction = 0.5;
  QuasistaticSolver solver(assembler_, o);
  const Eigen::Vector3d closed = Eigen::Vector3d::Zero();
  NodeMatrix x = mesh_.rest_positions();
  // The factorization at rest (a = 0) is cached; a = 0.6 is far from it.
  ASSERT_TRUE(solver.ComputeSensitivities(x, Eigen::VectorXd::Zero(1), closed).ok);
  const NewtonSummary far = solver.Solve(Eigen::VectorXd::Constant(1, 0.6), closed, &x);
  ASSERT_EQ(far.status, NewtonStatus::kConverged) << far.message;
  ASSERT_EQ(far.factorizations, 0) << far.message;
  EXPECT_EQ(far.rejected_chords, 1);
  EXPECT_EQ(far.chord_iterations, 0);

  const NewtonSummary next = solver.Solve(Eigen::VectorXd::Constant(1, 0.9), closed, &x);
  ASSERT_EQ(next.status, NewtonStatus::kConverged) << next.message;
  EXPECT_EQ(next.rejected_chords, 0);
  EXPECT_EQ(next.chord_iterations, 0);
  EXPECT_GT(next.pcg_iterations, 0);

  // A fresh factorization at a = 0.9: a small change is reached by chord steps.
  ASSERT_TRUE(solver.ComputeSensitivities(x, Eigen::VectorXd::Constant(1, 0.9), closed).ok);
  const NewtonSummary near = solver.Solve(Eigen::VectorXd::Constant(1, 0.91), closed, &x);
  ASSERT_EQ(near.status, NewtonStatus::kConverged) << near.message;
  EXPECT_GT(near.chord_iterations, 0);
  EXPECT_EQ(near.iterations, near.chord_iterations);
}

TEST_F(MuscleBundleTest, BadInputThrowsAndNeverReturnsNan) {
  QuasistaticSolver solver(assembler_);
  NodeMatrix x = mesh_.rest_positions();
  x(7, 2) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(solver.Solve(Eigen::VectorXd::Zero(1), Eigen::Vector3d::Zero(), &x), std::invalid_argument);
  x = mesh_.rest_positions();
  EXPECT_THROW(solver.Solve(Eigen::VectorXd::Zero(2), Eigen::Vector3d::Zero(), &x), std::invalid_argument);
  EXPECT_THROW(solver.Solve(Eigen::VectorXd::Constant(1, std::nan("")), Eigen::Vector3d::Zero(), &x),
               std::invalid_argument);
  EXPECT_TRUE(x.allFinite());
  NewtonOptions bad;
  bad.backtrack_factor = 1.5;
  std::string why;
  EXPECT_FALSE(bad.IsValid(&why));
  EXPECT_THROW(QuasistaticSolver(assembler_, bad), std::invalid_argument);
}

}  // namespace
}  // namespace physeme::solve
