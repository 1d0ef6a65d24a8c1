#include "dynamics/dynamics.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "physeme/mesh/generators.h"

namespace physeme::dynamics {
namespace {

constexpr double kDensity = 1040.0;

// 3 × 1 × 1 cm cantilever fixed at x = 0; one muscle along x in the upper half.
mesh::TetMesh Cantilever() {
  mesh::BlockOptions o;
  o.nx = 6;
  o.ny = 2;
  o.nz = 2;
  o.size = Eigen::Vector3d(0.03, 0.01, 0.01);
  mesh::TetMeshInput in = mesh::MakeBlock(o);
  for (Eigen::Index t = 0; t < in.tets.rows(); ++t) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int a = 0; a < 4; ++a) c += in.rest_positions.row(in.tets(t, a)).transpose() / 4.0;
    if (c.z() > 0.005) {
      in.muscle_ids[t] = 0;
      in.fibers.row(t) = Eigen::RowVector3d(1.0, 0.0, 0.0);
    }
  }
  in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.x() < 1e-9; });
  return mesh::TetMesh::Create(in);
}

fem::Materials Tissue() {
  fem::Materials m;
  m.regions.push_back(material::MooneyRivlinParams{});
  m.muscles.push_back(material::FiberParams{});
  m.muscles[0].sigma_max = 2e4;
  return m;
}

// The cantilever bent down by 2 mm at its tip (z ∝ x²), at rest velocity.
mesh::NodeMatrix Bent(const mesh::TetMesh& mesh) {
  mesh::NodeMatrix x = mesh.rest_positions();
  for (int i = 0; i < x.rows(); ++i) x(i, 2) -= 0.002 * std::pow(x(i, 0) / 0.03, 2);
  return x;
}

TEST(LumpedMass, AddsUpToDensityTimesVolume) {
  const mesh::TetMesh mesh = Cantilever();
  const Eigen::VectorXd m = LumpedMass(mesh, {kDensity});
  EXPECT_NEAR(m.sum(), kDensity * 3e-6, 1e-12);
  EXPECT_GT(m.minCoeff(), 0.0);
  EXPECT_THROW(LumpedMass(mesh, {}), std::invalid_argument);
  EXPECT_THROW(LumpedMass(mesh, {0.0}), std::invalid_argument);
}

// Total energy ½vᵀMv + E(x) of a free (undamped) vibration.
std::vector<double> FreeVibration(Integrator integrator, int steps, double h,
                                  double* tip_highest = nullptr) {
  const mesh::TetMesh mesh = Cantilever();
  const fem::Assembler assembler(mesh, Tissue());
  DynamicsOptions options;
  options.integrator = integrator;
  options.rayleigh_mass = 0.0;
  options.rayleigh_stiffness = 0.0;
  options.newton.absolute_tolerance = 1e-11;
  DynamicSolver solver(assembler, LumpedMass(mesh, {kDensity}), options);
  const Eigen::VectorXd a = Eigen::VectorXd::Zero(1);
  solver.Reset(Bent(mesh), mesh::NodeMatrix::Zero(mesh.num_nodes(), 3), a);
  std::vector<double> energy{assembler.Energy(solver.positions(), a)};
  for (int k = 0; k < steps; ++k) {
    const StepSummary s = solver.Step(a, Eigen::Vector3d::Zero(), h);
    EXPECT_EQ(s.newton.status, solve::NewtonStatus::kConverged) << s.newton.message;
    energy.push_back(s.kinetic_energy + s.elastic_energy);
    if (tip_highest) *tip_highest = std::max(*tip_highest, solver.positions()(mesh.num_nodes() - 1, 2));
  }
  return energy;
}

double WorstDrift(const std::vector<double>& e) {
  double worst = 0.0;
  for (double v : e) worst = std::max(worst, std::abs(v - e.front()));
  return worst / e.front();
}

TEST(Newmark, UndampedFreeVibrationConservesEnergy) {
  // 60 ms of free vibration of the bent cantilever (its tip swings back up
  // through its rest height within that time).
  // Average acceleration conserves energy exactly only for a linear system;
  // here the drift must stay below 0.2 % of E₀ at every step with h = 0.25 ms
  // and shrink at least 3× when h is halved from 0.5 ms (second order).
  double tip_highest = 0.0;
  const std::vector<double> fine = FreeVibration(Integrator::kNewmark, 240, 2.5e-4, &tip_highest);
  EXPECT_GT(tip_highest, 0.01);  // The tip (bent 2 mm down) swings above its rest height 1 cm.
  const std::vector<double> coarse = FreeVibration(Integrator::kNewmark, 120, 5e-4);
  EXPECT_GT(fine.front(), 0.0);
  EXPECT_LT(WorstDrift(fine), 2e-3);
  EXPECT_LT(WorstDrift(fine), WorstDrift(coarse) / 3.0);
}

TEST(BackwardEuler, UndampedFreeVibrationDissipatesMonotonically) {
  const std::vector<double> e = FreeVibration(Integrator::kBackwardEuler, 120, 5e-4);
  for (size_t k = 1; k < e.size(); ++k) EXPECT_LE(e[k], e[k - 1] * (1 + 1e-9)) << "step " << k;
  EXPECT_LT(e.back(), 0.9 * e.front());  // Numerical damping is visible.
}

TEST(BackwardEuler, DampedFaceSettlesToTheQuasistaticEquilibrium) {
  const mesh::TetMesh mesh = Cantilever();
  const fem::Assembler assembler(mesh, Tissue());
  Eigen::VectorXd a(1);
  a << 0.6;
  mesh::NodeMatrix equilibrium = mesh.rest_positions();
  solve::QuasistaticSolver statics(assembler);
  ASSERT_EQ(statics.Solve(a, Eigen::Vector3d::Zero(), &equilibrium).status,
            solve::NewtonStatus::kConverged);
  const double deflection = (equilibrium - mesh.rest_positions()).rowwise().norm().maxCoeff();
  ASSERT_GT(deflection, 5e-4);

  DynamicsOptions options;
  options.integrator = Integrator::kBackwardEuler;
  options.rayleigh_mass = 40.0;
  options.rayleigh_stiffness = 0.002;
  DynamicSolver solver(assembler, LumpedMass(mesh, {kDensity}), options);
  solver.Reset(mesh.rest_positions(), mesh::NodeMatrix::Zero(mesh.num_nodes(), 3), a);
  double previous_gap = 1.0;
  for (int k = 0; k < 60; ++k) {
    const StepSummary s = solver.Step(a, Eigen::Vector3d::Zero(), 0.01);
    ASSERT_EQ(s.newton.status, solve::NewtonStatus::kConverged) << s.newton.message;
    if (k % 20 == 19) {
      const double gap = (solver.positions() - equilibrium).rowwise().norm().maxCoeff();
      EXPECT_LT(gap, previous_gap);
      previous_gap = gap;
    }
  }
  EXPECT_LT((solver.positions() - equilibrium).rowwise().norm().maxCoeff(), 1e-3 * deflection);
  EXPECT_LT(solver.KineticEnergy(), 1e-12);
}

TEST(Newmark, StartsFromTheAccelerationOfItsState) {
  // From the bent state, the first steps speed the tip up towards rest.
  const mesh::TetMesh mesh = Cantilever();
  const fem::Assembler assembler(mesh, Tissue());
  DynamicsOptions options;
  options.integrator = Integrator::kNewmark;
  DynamicSolver solver(assembler, LumpedMass(mesh, {kDensity}), options);
  const Eigen::VectorXd a = Eigen::VectorXd::Zero(1);
  const mesh::NodeMatrix bent = Bent(mesh);
  solver.Reset(bent, mesh::NodeMatrix::Zero(mesh.num_nodes(), 3), a);
  const StepSummary s = solver.Step(a, Eigen::Vector3d::Zero(), 1e-3);
  ASSERT_EQ(s.newton.status, solve::NewtonStatus::kConverged);
  const int tip = mesh.num_nodes() - 1;  // (nx, ny, nz): x = 3 cm.
  EXPECT_GT(solver.velocity()(tip, 2), 0.0);
  EXPECT_GT(solver.positions()(tip, 2), bent(tip, 2));
}

// Two slabs 1 mm apart: a 1 × 1 cm lower one with its bottom fixed and a
// 6 × 6 mm upper one over its middle, whose top is driven down 2 mm (a "jaw"
// rotating about an axis 1 m away).
struct Lips {
  mesh::TetMesh mesh;
  fem::JawFrame jaw;
  int lower_nodes = 0;
};

// With jaw_at_contact, the jaw drives the upper slab's bottom instead of its
// top (so contact terms couple free nodes to jaw nodes).
Lips TwoSlabs(bool upper_muscle = false, bool jaw_at_contact = false) {
  mesh::BlockOptions o;
  o.nx = 4;
  o.ny = 4;
  o.nz = 2;
  o.size = Eigen::Vector3d(0.01, 0.01, 0.004);
  mesh::TetMeshInput lower = mesh::MakeBlock(o);
  o.origin = Eigen::Vector3d(0.002, 0.002, 0.005);
  o.size = Eigen::Vector3d(0.006, 0.006, 0.004);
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
  if (upper_muscle)  // One muscle along x through the upper slab.
    for (int k = t; k < 2 * t; ++k) {
      in.muscle_ids[k] = 0;
      in.fibers.row(k) = Eigen::RowVector3d(1.0, 0.0, 0.0);
    }
  in.fixed_nodes = mesh::NodesWhere(in.rest_positions, [](const Eigen::Vector3d& p) { return p.z() < 1e-9; });
  const double jaw_z = jaw_at_contact ? 0.005 : 0.009;
  in.jaw_nodes = mesh::NodesWhere(in.rest_positions, [jaw_z](const Eigen::Vector3d& p) {
    return std::abs(p.z() - jaw_z) < 1e-9;
  });
  Lips lips{mesh::TetMesh::Create(in), {}, n};
  lips.jaw.tmj_point = Eigen::Vector3d(-1.0, 0.005, 0.009);
  lips.jaw.tmj_axis = Eigen::Vector3d(0.0, 1.0, 0.0);
  lips.jaw.slide_direction = Eigen::Vector3d(1.0, 0.0, 0.0);
  return lips;
}

// Deepest penetration of the upper slab's bottom nodes below the lower
// slab's top surface (as it is deformed at x), measured with an independent
// signed distance to that surface.
double Interpenetration(const mesh::NodeMatrix& x, const Lips& lips) {
  const mesh::TetMesh& mesh = lips.mesh;
  const mesh::NodeMatrix& rest = mesh.rest_positions();
  std::vector<Eigen::Vector3i> top;
  for (int t = 0; t < mesh.surface_triangles().rows(); ++t) {
    bool on_top = true;
    for (int k = 0; k < 3; ++k) {
      const int node = mesh.surface_triangles()(t, k);
      on_top = on_top && node < lips.lower_nodes && std::abs(rest(node, 2) - 0.004) < 1e-9;
    }
    if (on_top) top.push_back(mesh.surface_triangles().row(t).transpose());
  }
  Eigen::Matrix<double, Eigen::Dynamic, 3> vertices = x;
  Eigen::Matrix<int, Eigen::Dynamic, 3> triangles(top.size(), 3);
  for (size_t i = 0; i < top.size(); ++i) triangles.row(i) = top[i].transpose();
  const contact::RigidMesh surface("lower top", vertices, triangles);
  double worst = 0.0;
  for (int i = lips.lower_nodes; i < mesh.num_nodes(); ++i)
    if (std::abs(rest(i, 2) - 0.005) < 1e-9) {
      const contact::RigidMesh::Distance d = surface.SignedDistance(x.row(i).transpose());
      EXPECT_TRUE(d.valid);
      worst = std::max(worst, -d.phi);
    }
  return worst;
}

double CloseLips(Integrator integrator, bool with_contact, contact::ContactEvaluation* end) {
  const Lips lips = TwoSlabs();
  const fem::Assembler assembler(lips.mesh, Tissue(), lips.jaw);
  contact::SurfaceContact contact(lips.mesh, lips.mesh.surface_triangles(), contact::ContactOptions{});
  DynamicsOptions options;
  options.integrator = integrator;
  DynamicSolver solver(assembler, LumpedMass(lips.mesh, {kDensity}), options,
                       with_contact ? &contact : nullptr);
  const Eigen::VectorXd a = Eigen::VectorXd::Zero(0);
  solver.Reset(lips.mesh.rest_positions(), mesh::NodeMatrix::Zero(lips.mesh.num_nodes(), 3), a);
  // 2 mm down over 40 ms, then hold 20 ms (steps of 2 ms).
  for (int k = 1; k <= 30; ++k) {
    const double opening = 0.002 * std::min(1.0, k / 20.0);  // rad at 1 m = 2 mm
    const StepSummary s = solver.Step(a, Eigen::Vector3d(opening, 0.0, 0.0), 0.002);
    EXPECT_EQ(s.newton.status, solve::NewtonStatus::kConverged) << s.newton.message;
    if (end) *end = s.contact;
  }
  return Interpenetration(solver.positions(), lips);
}

TEST(Contact, LipsClosedWithContactDoNotInterpenetrate) {
  contact::ContactEvaluation end;
  // Tolerance: 0.1 mm (the penalty's pressure k p² balances the slabs' ~1 kPa
  // compression at a few hundredths of a millimetre).
  EXPECT_LT(CloseLips(Integrator::kBackwardEuler, true, &end), 1e-4);
  EXPECT_GT(end.active, 0);
  EXPECT_LT(CloseLips(Integrator::kStatic, true, nullptr), 1e-4);
}

TEST(Contact, LipsClosedWithoutContactInterpenetrate) {
  EXPECT_GT(CloseLips(Integrator::kBackwardEuler, false, nullptr), 8e-4);
}

// Node-major flattening of a #nodes × 3 matrix (the rows of Sensitivities).
Eigen::VectorXd Flat(const mesh::NodeMatrix& x) {
  Eigen::VectorXd out(x.size());
  for (int i = 0; i < x.rows(); ++i) out.segment<3>(3 * i) = x.row(i).transpose();
  return out;
}

// dx/da and dx/dθ of the equilibrium with contact against central
// differences, the upper slab (one muscle along x) pressed 0.6 mm into the
// lower one.
void CheckStaticSensitivities(bool jaw_at_contact) {
  const Lips lips = TwoSlabs(/*upper_muscle=*/true, jaw_at_contact);
  const fem::Assembler assembler(lips.mesh, Tissue(), lips.jaw);
  contact::SurfaceContact contact(lips.mesh, lips.mesh.surface_triangles(), contact::ContactOptions{});
  DynamicsOptions options;
  options.integrator = Integrator::kStatic;
  options.newton.absolute_tolerance = 1e-10;
  options.newton.relative_tolerance = 0.0;
  const Eigen::VectorXd mass = LumpedMass(lips.mesh, {kDensity});
  const Eigen::VectorXd a = Eigen::VectorXd::Constant(1, 0.5);
  const Eigen::Vector3d theta(0.0016, 0.0, 0.0);
  DynamicSolver solver(assembler, mass, options, &contact);
  solver.Reset(lips.mesh.rest_positions(), mesh::NodeMatrix::Zero(lips.mesh.num_nodes(), 3), a);
  StepSummary last;
  for (int k = 1; k <= 16; ++k) {
    last = solver.Step(a * (k / 16.0), theta * (k / 16.0), 0.0);
    ASSERT_EQ(last.newton.status, solve::NewtonStatus::kConverged) << last.newton.message;
  }
  ASSERT_GT(last.contact.active, 8);
  ASSERT_GT(last.contact.max_penetration, 0.0);
  const mesh::NodeMatrix x = solver.positions();
  const solve::Sensitivities sens = solver.ComputeStaticSensitivities(x, a, theta);
  ASSERT_TRUE(sens.ok);
  EXPECT_FALSE(sens.approximate);
  ASSERT_EQ(sens.dx_da.rows(), 3 * lips.mesh.num_nodes());
  ASSERT_EQ(sens.dx_da.cols(), 1);
  ASSERT_EQ(sens.dx_dtheta.cols(), 3);
  // Central differences of the equilibrium, warm-started at x.
  auto equilibrium = [&](const Eigen::VectorXd& a1, const Eigen::Vector3d& theta1) {
    DynamicSolver s(assembler, mass, options, &contact);
    s.Reset(x, mesh::NodeMatrix::Zero(x.rows(), 3), a1);
    const StepSummary r = s.Step(a1, theta1, 0.0);
    EXPECT_EQ(r.newton.status, solve::NewtonStatus::kConverged) << r.newton.message;
    return Flat(s.positions());
  };
  const double da = 1e-4;
  const Eigen::VectorXd fd_a = (equilibrium(a.array() + da, theta) - equilibrium(a.array() - da, theta)) / (2 * da);
  ASSERT_GT(fd_a.norm(), 0.0);
  EXPECT_LT((sens.dx_da.col(0) - fd_a).norm(), 5e-4 * fd_a.norm());
  // Without the contact terms the same formula is far off: the test sees them.
  solve::QuasistaticSolver bare(assembler, options.newton);
  const solve::Sensitivities without = bare.ComputeSensitivities(x, a, theta);
  for (int k = 0; k < 2; ++k) {  // Opening and the left condyle's slide.
    const double dt = 1e-6;
    Eigen::Vector3d step = Eigen::Vector3d::Zero();
    step(k) = dt;
    const Eigen::VectorXd fd = (equilibrium(a, theta + step) - equilibrium(a, theta - step)) / (2 * dt);
    ASSERT_GT(fd.norm(), 0.0);
    EXPECT_LT((sens.dx_dtheta.col(k) - fd).norm(), 5e-4 * fd.norm()) << "θ" << k;
    EXPECT_GT((without.dx_dtheta.col(k) - fd).norm(), 0.1 * fd.norm()) << "θ" << k;
  }
  EXPECT_GT((without.dx_da.col(0) - fd_a).norm(), 0.1 * fd_a.norm());
  EXPECT_THROW(solver.ComputeStaticSensitivities(x, Eigen::VectorXd::Zero(2), theta), std::invalid_argument);
}

TEST(StaticSensitivities, MatchCentralFiniteDifferencesWithActiveContact) {
  CheckStaticSensitivities(/*jaw_at_contact=*/false);
}

TEST(StaticSensitivities, IncludeContactBetweenJawAndFreeNodes) {
  // The jaw-driven nodes are the contacting ones: the lower slab moves with θ
  // only through the contact coupling H_c,FJ ∂x_J/∂θ.
  CheckStaticSensitivities(/*jaw_at_contact=*/true);
}

TEST(DynamicSolver, InvalidInputThrows) {
  const mesh::TetMesh mesh = Cantilever();
  const fem::Assembler assembler(mesh, Tissue());
  DynamicsOptions bad;
  bad.rayleigh_mass = -1.0;
  EXPECT_THROW(DynamicSolver(assembler, LumpedMass(mesh, {kDensity}), bad), std::invalid_argument);
  EXPECT_THROW(DynamicSolver(assembler, Eigen::VectorXd::Ones(3), DynamicsOptions{}),
               std::invalid_argument);
  DynamicSolver solver(assembler, LumpedMass(mesh, {kDensity}), DynamicsOptions{});
  EXPECT_THROW(solver.Step(Eigen::VectorXd::Zero(1), Eigen::Vector3d::Zero(), 0.0),
               std::invalid_argument);
}

}  // namespace
}  // namespace physeme::dynamics
