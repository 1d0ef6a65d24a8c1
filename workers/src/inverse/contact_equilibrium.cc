#include "inverse/contact_equilibrium.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "physeme/fem/jaw.h"

namespace physeme::inverse {
namespace {

contact::ContactOptions WithoutSelfContact(contact::ContactOptions o) {
  o.self_contact = false;
  return o;
}

dynamics::DynamicsOptions StaticOptions(const solve::NewtonOptions& newton) {
  dynamics::DynamicsOptions o;
  o.integrator = dynamics::Integrator::kStatic;
  o.newton = newton;
  return o;
}

// Static equilibria do not read masses; the solver only needs them positive.
constexpr double kTissueDensity = 1040.0;  // kg/m³

}  // namespace

ContactEquilibrium::ContactEquilibrium(const FaceModel& model, const mesh::TriangleMatrix& surface,
                                       contact::ContactOptions options, Teeth teeth,
                                       const solve::NewtonOptions& newton)
    : model_(model),
      teeth_(std::move(teeth)),
      contact_(model.mesh(), surface, options),
      lower_teeth_only_(model.mesh(), surface, WithoutSelfContact(options)),
      solver_(model.assembler(),
              dynamics::LumpedMass(model.mesh(),
                                   std::vector<double>(model.mesh().num_materials(), kTissueDensity)),
              StaticOptions(newton), &contact_) {}

void ContactEquilibrium::Place(const Eigen::Vector3d& theta) {
  std::vector<contact::Obstacle> obstacles;
  // The teeth's own vertices never test the flesh (they copy its surface).
  if (teeth_.upper)
    obstacles.push_back({teeth_.upper.get(), Eigen::Isometry3d::Identity(), false, &teeth_.upper_ignored});
  if (teeth_.lower)
    obstacles.push_back({teeth_.lower.get(), fem::JawTransform(model_.assembler().jaw(), theta), false,
                         &teeth_.lower_ignored});
  contact_.SetObstacles(std::move(obstacles));
}

void ContactEquilibrium::WarmStart(const Eigen::VectorXd& activations,
                                   const Eigen::Vector3d& theta, const mesh::NodeMatrix& x) {
  model_.assembler().CheckInputs(x, activations);
  known_a_ = activations;
  known_theta_ = theta;
  known_x_ = x;
}

solve::NewtonSummary ContactEquilibrium::Solve(const Eigen::VectorXd& activations,
                                               const Eigen::Vector3d& theta, mesh::NodeMatrix* x) {
  model_.assembler().CheckInputs(*x, activations);
  const bool known = known_a_.size() == activations.size();
  int steps = 1;
  if (known) {
    const double da = (activations - known_a_).cwiseAbs().maxCoeff();
    const Eigen::Vector3d dt = (theta - known_theta_).cwiseAbs();
    steps = std::max({1, static_cast<int>(std::ceil(da / 0.1)), static_cast<int>(std::ceil(dt(0) / 5e-3)),
                      static_cast<int>(std::ceil(std::max(dt(1), dt(2)) / 5e-4))});
  }
  solve::NewtonSummary total;
  for (int attempt = 0; attempt < 2; ++attempt, steps *= 2) {
    mesh::NodeMatrix y = known ? known_x_ : *x;
    dynamics::StepSummary s;
    bool ok = true;
    for (int k = 1; k <= steps && ok; ++k) {
      const double u = static_cast<double>(k) / steps;
      const Eigen::VectorXd a = known ? Eigen::VectorXd((1 - u) * known_a_ + u * activations) : activations;
      const Eigen::Vector3d t = known ? Eigen::Vector3d((1 - u) * known_theta_ + u * theta) : theta;
      Place(t);
      solver_.Reset(y, mesh::NodeMatrix::Zero(y.rows(), 3), a);
      s = solver_.Step(a, t, 0.0);
      total.iterations += s.newton.iterations;
      total.factorizations += s.newton.factorizations;
      total.backtracks += s.newton.backtracks;
      total.seconds += s.newton.seconds;
      total.assembly_seconds += s.newton.assembly_seconds;
      total.factor_seconds += s.newton.factor_seconds;
      total.linear_solve_seconds += s.newton.linear_solve_seconds;
      ok = s.newton.status == solve::NewtonStatus::kConverged;
      if (ok) y = solver_.positions();
    }
    total.status = s.newton.status;
    total.message = s.newton.message;
    total.final_residual = s.newton.final_residual;
    total.energy = s.newton.energy;
    if (!ok) continue;
    *x = y;
    last_contact_ = s.contact;
    known_a_ = activations;
    known_theta_ = theta;
    known_x_ = y;
    return total;
  }
  return total;
}

Eigen::MatrixXd ContactEquilibrium::MovingTeethForces(const mesh::NodeMatrix& x,
                                                      const Eigen::Vector3d& theta) {
  const fem::Assembler& assembler = model_.assembler();
  Eigen::MatrixXd forces = Eigen::MatrixXd::Zero(assembler.num_free_dofs(), 3);
  if (!teeth_.lower) return forces;
  const fem::JawFrame& frame = assembler.jaw();
  const Eigen::Isometry3d pose = fem::JawTransform(frame, theta);
  // E_c(x, θ) = f(T(θ)⁻¹ x): evaluate f's terms with the teeth at T(θ).
  lower_teeth_only_.SetObstacles({{teeth_.lower.get(), pose, false, &teeth_.lower_ignored}});
  mesh::NodeMatrix gradient = mesh::NodeMatrix::Zero(x.rows(), 3);
  std::vector<contact::HessianBlock> blocks;
  lower_teeth_only_.Evaluate(x, &gradient, &blocks, /*project=*/false);
  // Ṙ_k Rᵀ for each θ_k.
  const Eigen::Matrix3d origin = fem::JawJacobian(frame, theta, Eigen::Vector3d::Zero());
  Eigen::Matrix3d spin[3];
  for (int k = 0; k < 3; ++k) {
    Eigen::Matrix3d rdot;
    for (int i = 0; i < 3; ++i)
      rdot.col(i) = fem::JawJacobian(frame, theta, Eigen::Vector3d::Unit(i)).col(k) - origin.col(k);
    spin[k] = rdot * pose.linear().transpose();
  }
  const std::vector<int>& free_index = assembler.free_index();
  for (const contact::HessianBlock& b : blocks) {
    // Skin vertices against a rigid mesh: one node per block.
    if (b.count != 1) continue;
    const int fi = free_index[b.nodes[0]];
    if (fi < 0) continue;
    const Eigen::Vector3d rest_point = pose.inverse() * x.row(b.nodes[0]).transpose();
    const Eigen::Matrix3d w = fem::JawJacobian(frame, theta, rest_point);
    forces.middleRows<3>(3 * fi) += b.h.topLeftCorner<3, 3>() * w;
  }
  const mesh::TetMesh& mesh = model_.mesh();
  for (int node : mesh.free_nodes()) {
    const Eigen::Vector3d g = gradient.row(node).transpose();
    if (g.isZero(0.0)) continue;
    const int fi = free_index[node];
    for (int k = 0; k < 3; ++k) forces.block<3, 1>(3 * fi, k) -= spin[k] * g;
  }
  return forces;
}

solve::Sensitivities ContactEquilibrium::ComputeSensitivities(const mesh::NodeMatrix& x,
                                                              const Eigen::VectorXd& activations,
                                                              const Eigen::Vector3d& theta) {
  Place(theta);
  const Eigen::MatrixXd moving = MovingTeethForces(x, theta);
  return solver_.ComputeStaticSensitivities(x, activations, theta, &moving);
}

}  // namespace physeme::inverse
