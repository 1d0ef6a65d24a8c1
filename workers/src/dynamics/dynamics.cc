#include "dynamics/dynamics.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace physeme::dynamics {
namespace {

using Clock = std::chrono::steady_clock;
using material::HessianKind;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

}  // namespace

const char* IntegratorName(Integrator integrator) {
  switch (integrator) {
    case Integrator::kStatic: return "quasistatic";
    case Integrator::kBackwardEuler: return "backward_euler";
    case Integrator::kNewmark: return "newmark";
  }
  return "unknown";
}

bool DynamicsOptions::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (!(rayleigh_mass >= 0.0 && std::isfinite(rayleigh_mass)))
    return fail("rayleigh_mass (α) must be ≥ 0");
  if (!(rayleigh_stiffness >= 0.0 && std::isfinite(rayleigh_stiffness)))
    return fail("rayleigh_stiffness (β) must be ≥ 0");
  return newton.IsValid(why);
}

Eigen::VectorXd LumpedMass(const mesh::TetMesh& mesh, const std::vector<double>& density) {
  if (static_cast<int>(density.size()) < mesh.num_materials())
    throw std::invalid_argument("LumpedMass: " + std::to_string(density.size()) +
                                " densities for " + std::to_string(mesh.num_materials()) +
                                " material regions");
  for (size_t i = 0; i < density.size(); ++i)
    if (!(density[i] > 0.0 && std::isfinite(density[i])))
      throw std::invalid_argument("LumpedMass: density of region " + std::to_string(i) +
                                  " must be > 0 kg/m³");
  Eigen::VectorXd mass = Eigen::VectorXd::Zero(mesh.num_nodes());
  for (int t = 0; t < mesh.num_tets(); ++t) {
    const double share = density[mesh.material_id(t)] * mesh.rest_volume(t) / 4.0;
    for (int k = 0; k < 4; ++k) mass(mesh.tets()(t, k)) += share;
  }
  return mass;
}

DynamicSolver::DynamicSolver(const fem::Assembler& assembler, Eigen::VectorXd mass,
                             DynamicsOptions options, contact::SurfaceContact* contact)
    : assembler_(assembler), mass_(std::move(mass)), options_(options), contact_(contact) {
  std::string why;
  if (!options_.IsValid(&why)) throw std::invalid_argument("DynamicsOptions: " + why);
  const mesh::TetMesh& mesh = assembler_.mesh();
  if (mass_.size() != mesh.num_nodes())
    throw std::invalid_argument("DynamicSolver: mass has " + std::to_string(mass_.size()) +
                                " entries for " + std::to_string(mesh.num_nodes()) + " nodes");
  const auto& free = mesh.free_nodes();
  free_mass_.resize(3 * static_cast<int>(free.size()));
  for (size_t k = 0; k < free.size(); ++k) {
    if (!(mass_(free[k]) > 0.0))
      throw std::invalid_argument("DynamicSolver: free node " + std::to_string(free[k]) +
                                  " has no mass");
    free_mass_.segment<3>(3 * k).setConstant(mass_(free[k]));
  }
  tet_hessian_ = assembler_.MakeStiffness();
  damping_stiffness_ = assembler_.MakeStiffness();
  x_ = mesh.rest_positions();
  v_ = mesh::NodeMatrix::Zero(mesh.num_nodes(), 3);
  acceleration_ = v_;
}

Eigen::VectorXd DynamicSolver::FreeVector(const mesh::NodeMatrix& m) const {
  const auto& free = assembler_.mesh().free_nodes();
  Eigen::VectorXd out(3 * free.size());
  for (size_t k = 0; k < free.size(); ++k) out.segment<3>(3 * k) = m.row(free[k]).transpose();
  return out;
}

void DynamicSolver::AddFree(const Eigen::VectorXd& step, double alpha, mesh::NodeMatrix* x) const {
  const auto& free = assembler_.mesh().free_nodes();
  for (size_t k = 0; k < free.size(); ++k)
    x->row(free[k]) += alpha * step.segment<3>(3 * k).transpose();
}

double DynamicSolver::KineticEnergy() const {
  double e = 0.0;
  for (int node : assembler_.mesh().free_nodes()) e += 0.5 * mass_(node) * v_.row(node).squaredNorm();
  return e;
}

void DynamicSolver::Reset(const mesh::NodeMatrix& x, const mesh::NodeMatrix& velocity,
                          const Eigen::VectorXd& activations) {
  const mesh::TetMesh& mesh = assembler_.mesh();
  assembler_.CheckInputs(x, activations);
  if (velocity.rows() != mesh.num_nodes() || !velocity.allFinite())
    throw std::invalid_argument("DynamicSolver::Reset: velocity must be #nodes × 3 and finite");
  x_ = x;
  v_ = mesh::NodeMatrix::Zero(mesh.num_nodes(), 3);
  for (int node : mesh.free_nodes()) v_.row(node) = velocity.row(node);
  acceleration_ = mesh::NodeMatrix::Zero(mesh.num_nodes(), 3);
  if (options_.integrator != Integrator::kNewmark) return;
  // a₀ = M⁻¹ (f(x₀) + f_c(x₀) − α M v₀ − β K₀ v₀).
  Eigen::VectorXd f;
  assembler_.Evaluate(x_, activations, HessianKind::kProjected, &f, &damping_stiffness_);
  if (contact_) {
    mesh::NodeMatrix g = mesh::NodeMatrix::Zero(mesh.num_nodes(), 3);
    contact_->Evaluate(x_, &g, nullptr);
    f -= FreeVector(g);
  }
  const Eigen::VectorXd v0 = FreeVector(v_);
  f -= options_.rayleigh_mass * free_mass_.cwiseProduct(v0);
  const Eigen::VectorXd kv = damping_stiffness_.selfadjointView<Eigen::Upper>() * v0;
  f -= options_.rayleigh_stiffness * kv;
  const Eigen::VectorXd a0 = f.cwiseQuotient(free_mass_);
  const auto& free = mesh.free_nodes();
  for (size_t k = 0; k < free.size(); ++k) acceleration_.row(free[k]) = a0.segment<3>(3 * k).transpose();
}

double DynamicSolver::Potential(const mesh::NodeMatrix& x, const Eigen::VectorXd& a,
                                Eigen::VectorXd* gradient, double* energy_magnitude,
                                contact::ContactEvaluation* contact_eval) const {
  Eigen::VectorXd f;
  const fem::AssemblySummary e =
      assembler_.Evaluate(x, a, HessianKind::kNone, gradient ? &f : nullptr, nullptr);
  double phi = e.energy;
  double magnitude = e.energy_magnitude;
  if (gradient) *gradient = -f;
  if (mass_coefficient_ > 0.0 || stiffness_coefficient_ > 0.0 || linear_.size()) {
    const Eigen::VectorXd xf = FreeVector(x);
    if (mass_coefficient_ > 0.0) {
      const Eigen::VectorXd d = xf - target_;
      const double term = 0.5 * mass_coefficient_ * d.dot(free_mass_.cwiseProduct(d));
      phi += term;
      magnitude += std::abs(term);
      if (gradient) *gradient += mass_coefficient_ * free_mass_.cwiseProduct(d);
    }
    const Eigen::VectorXd e_n = xf - start_;
    if (stiffness_coefficient_ > 0.0) {
      const Eigen::VectorXd ke = damping_stiffness_.selfadjointView<Eigen::Upper>() * e_n;
      const double term = 0.5 * stiffness_coefficient_ * e_n.dot(ke);
      phi += term;
      magnitude += std::abs(term);
      if (gradient) *gradient += stiffness_coefficient_ * ke;
    }
    if (linear_.size()) {
      const double term = linear_.dot(e_n);
      phi -= term;
      magnitude += std::abs(term);
      if (gradient) *gradient -= linear_;
    }
  }
  if (contact_) {
    const mesh::TetMesh& mesh = assembler_.mesh();
    mesh::NodeMatrix g;
    if (gradient) g = mesh::NodeMatrix::Zero(mesh.num_nodes(), 3);
    const contact::ContactEvaluation c = contact_->Evaluate(x, gradient ? &g : nullptr, nullptr);
    phi += c.energy;
    magnitude += c.energy;
    if (gradient) *gradient += FreeVector(g);
    if (contact_eval) *contact_eval = c;
  }
  if (energy_magnitude) *energy_magnitude = magnitude;
  return phi;
}

bool DynamicSolver::FactorHessian(const mesh::NodeMatrix& x, const Eigen::VectorXd& a,
                                  HessianKind kind, solve::NewtonSummary* s) {
  s->assembly_seconds += assembler_.Evaluate(x, a, kind, nullptr, &tet_hessian_).seconds;
  const auto start = Clock::now();
  // Same pattern: add values.
  if (stiffness_coefficient_ > 0.0) {
    Eigen::Map<Eigen::VectorXd> h(tet_hessian_.valuePtr(), tet_hessian_.nonZeros());
    Eigen::Map<const Eigen::VectorXd> k(damping_stiffness_.valuePtr(), damping_stiffness_.nonZeros());
    h += stiffness_coefficient_ * k;
  }
  if (mass_coefficient_ > 0.0)
    for (int i = 0; i < tet_hessian_.rows(); ++i)
      tet_hessian_.coeffRef(i, i) += mass_coefficient_ * free_mass_(i);
  std::vector<contact::HessianBlock> blocks;
  if (contact_) contact_->Evaluate(x, nullptr, &blocks, kind != HessianKind::kExact);
  const bool ok = FactorWithContact(blocks);
  s->assembly_seconds += SecondsSince(start) - cholesky_.factorize_seconds();
  s->factorizations += 1;
  s->factor_seconds += cholesky_.factorize_seconds();
  return ok;
}

bool DynamicSolver::FactorWithContact(const std::vector<contact::HessianBlock>& blocks) {
  const std::vector<int>& free_index = assembler_.free_index();
  for (const auto& b : blocks)
    for (int i = 0; i < b.count; ++i)
      for (int j = i + 1; j < b.count; ++j) {
        const int fi = free_index[b.nodes[i]], fj = free_index[b.nodes[j]];
        if (fi >= 0 && fj >= 0 && fi != fj) contact_pairs_.insert({std::min(fi, fj), std::max(fi, fj)});
      }
  if (contact_pairs_.empty() && blocks.empty()) {
    hessian_ = tet_hessian_;
  } else {
    std::vector<Eigen::Triplet<double>> triplets;
    triplets.reserve(9 * contact_pairs_.size() + 78 * blocks.size());
    for (const auto& [i, j] : contact_pairs_)
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) triplets.emplace_back(3 * i + r, 3 * j + c, 0.0);
    for (const auto& b : blocks)
      for (int i = 0; i < b.count; ++i) {
        const int fi = free_index[b.nodes[i]];
        if (fi < 0) continue;
        for (int j = 0; j < b.count; ++j) {
          const int fj = free_index[b.nodes[j]];
          if (fj < 0) continue;
          for (int r = 0; r < 3; ++r)
            for (int c = 0; c < 3; ++c) {
              const int row = 3 * fi + r, col = 3 * fj + c;
              if (row <= col) triplets.emplace_back(row, col, b.h(3 * i + r, 3 * j + c));
            }
        }
      }
    fem::StiffnessMatrix extra(tet_hessian_.rows(), tet_hessian_.cols());
    extra.setFromTriplets(triplets.begin(), triplets.end());
    hessian_ = tet_hessian_ + extra;
    hessian_.makeCompressed();
  }
  return cholesky_.Factorize(hessian_);
}

solve::Sensitivities DynamicSolver::ComputeStaticSensitivities(const mesh::NodeMatrix& x,
                                                               const Eigen::VectorXd& activations,
                                                               const Eigen::Vector3d& theta,
                                                               const Eigen::MatrixXd* obstacle_jaw_forces) {
  const auto start = Clock::now();
  assembler_.CheckInputs(x, activations);
  if (!theta.allFinite())
    throw std::invalid_argument("DynamicSolver::ComputeStaticSensitivities: θ is not finite");
  if (obstacle_jaw_forces && (obstacle_jaw_forces->rows() != assembler_.num_free_dofs() ||
                              obstacle_jaw_forces->cols() != 3 || !obstacle_jaw_forces->allFinite()))
    throw std::invalid_argument(
        "DynamicSolver::ComputeStaticSensitivities: obstacle_jaw_forces must be finite, #free dofs × 3");
  const bool count = options_.newton.count_indefinite_tets;
  solve::Sensitivities out;
  const std::vector<int>& free_index = assembler_.free_index();
  const Eigen::MatrixXd jaw_motion = assembler_.JawMotion(theta);
  // −K_c,FJ ∂x_J/∂θ of the contact blocks (their non-free nodes move with
  // the jaw or not at all: zero rows of ∂x/∂θ).
  auto add_contact_jaw_forces = [&](const std::vector<contact::HessianBlock>& blocks,
                                    Eigen::MatrixXd* jaw_forces) {
    for (const auto& b : blocks)
      for (int i = 0; i < b.count; ++i) {
        const int fi = free_index[b.nodes[i]];
        if (fi < 0) continue;
        for (int j = 0; j < b.count; ++j) {
          if (free_index[b.nodes[j]] >= 0) continue;
          jaw_forces->middleRows<3>(3 * fi) -=
              b.h.block<3, 3>(3 * i, 3 * j) * jaw_motion.middleRows<3>(3 * b.nodes[j]);
        }
      }
  };
  Eigen::MatrixXd unit_forces, jaw_forces;
  const int indefinite = assembler_
                             .EvaluateWithSensitivityTerms(x, activations, theta, HessianKind::kExact,
                                                           &tet_hessian_, &unit_forces, &jaw_forces,
                                                           count)
                             .indefinite_tets;
  out.indefinite_tets = count ? indefinite : -1;
  std::vector<contact::HessianBlock> blocks;
  if (contact_) contact_->Evaluate(x, nullptr, &blocks, /*project=*/false);
  bool ok = FactorWithContact(blocks);
  if (ok) {
    add_contact_jaw_forces(blocks, &jaw_forces);
  } else {
    // Not SPD: the projected Hessians throughout, flagged approximate.
    out.approximate = true;
    assembler_.Evaluate(x, activations, HessianKind::kProjected, nullptr, &tet_hessian_);
    blocks.clear();
    if (contact_) contact_->Evaluate(x, nullptr, &blocks, /*project=*/true);
    ok = FactorWithContact(blocks);
    if (ok) {
      jaw_forces = assembler_.JawForceSensitivity(x, activations, theta, HessianKind::kProjected);
      add_contact_jaw_forces(blocks, &jaw_forces);
    }
  }
  out.ok = ok;
  if (!ok) {
    out.seconds = SecondsSince(start);
    return out;
  }
  const int m = assembler_.num_muscles();
  Eigen::MatrixXd rhs(assembler_.num_free_dofs(), m + 3);
  rhs.leftCols(m) = unit_forces;
  rhs.rightCols(3) = jaw_forces;
  if (obstacle_jaw_forces) rhs.rightCols(3) += *obstacle_jaw_forces;
  solve::ScatterSensitivities(assembler_, cholesky_.Solve(rhs), jaw_motion, &out);  // One blocked solve.
  out.seconds = SecondsSince(start);
  return out;
}

StepSummary DynamicSolver::Step(const Eigen::VectorXd& activations, const Eigen::Vector3d& theta,
                                double h) {
  const auto started = Clock::now();
  const mesh::TetMesh& mesh = assembler_.mesh();
  assembler_.CheckInputs(x_, activations);
  if (!theta.allFinite()) throw std::invalid_argument("DynamicSolver::Step: θ is not finite");
  const Integrator integrator = options_.integrator;
  if (integrator != Integrator::kStatic && !(h > 0.0 && std::isfinite(h)))
    throw std::invalid_argument("DynamicSolver::Step: the time step must be > 0 s");
  const double alpha = options_.rayleigh_mass, beta = options_.rayleigh_stiffness;
  StepSummary out;
  solve::NewtonSummary& s = out.newton;

  // The step's quadratic terms.
  start_ = FreeVector(x_);
  const Eigen::VectorXd v = FreeVector(v_);
  const Eigen::VectorXd acc = FreeVector(acceleration_);
  mass_coefficient_ = 0.0;
  stiffness_coefficient_ = 0.0;
  linear_.resize(0);
  Eigen::VectorXd guess = start_;
  if (integrator != Integrator::kStatic) {
    if (beta > 0.0)
      s.assembly_seconds += assembler_
                                .Evaluate(x_, activations, HessianKind::kProjected, nullptr,
                                          &damping_stiffness_)
                                .seconds;
    if (integrator == Integrator::kBackwardEuler) {
      const Eigen::VectorXd predicted = start_ + h * v;
      mass_coefficient_ = 1.0 / (h * h) + alpha / h;
      target_ = (predicted / (h * h) + (alpha / h) * start_) / mass_coefficient_;
      stiffness_coefficient_ = beta / h;
      guess = predicted;
    } else {
      const Eigen::VectorXd predicted = start_ + h * v + 0.25 * h * h * acc;
      mass_coefficient_ = 4.0 / (h * h) + 2.0 * alpha / h;
      target_ = (4.0 / (h * h) * predicted + (2.0 * alpha / h) * start_) / mass_coefficient_;
      stiffness_coefficient_ = 2.0 * beta / h;
      linear_ = alpha * free_mass_.cwiseProduct(v);
      if (beta > 0.0) {
        const Eigen::VectorXd kv = damping_stiffness_.selfadjointView<Eigen::Upper>() * v;
        linear_ += beta * kv;
      }
      guess = start_ + h * v;
    }
  }

  mesh::NodeMatrix x = x_;
  assembler_.ApplyJaw(theta, &x);
  {
    mesh::NodeMatrix trial = x;
    const auto& free = mesh.free_nodes();
    for (size_t k = 0; k < free.size(); ++k) trial.row(free[k]) = guess.segment<3>(3 * k).transpose();
    if (std::isfinite(Potential(trial, activations, nullptr, nullptr, nullptr))) x = trial;
  }
  Eigen::VectorXd g;
  double magnitude = 0.0;
  double phi = Potential(x, activations, &g, &magnitude, nullptr);
  double residual = g.norm();
  s.initial_residual = residual;
  auto finish = [&](solve::NewtonStatus status, const std::string& message) {
    s.status = status;
    s.message = message;
    s.final_residual = residual;
    s.energy = phi;
    s.seconds = SecondsSince(started);
    if (s.message.empty()) {
      std::ostringstream m;
      m << solve::NewtonStatusName(status) << " after " << s.iterations << " iterations, |∇Φ| "
        << s.initial_residual << " -> " << s.final_residual << " N";
      s.message = m.str();
    }
  };
  if (!std::isfinite(phi) || !std::isfinite(residual)) {
    finish(solve::NewtonStatus::kNonFinite, "incremental potential not finite at the start");
    return out;
  }
  const solve::NewtonOptions& opt = options_.newton;
  const double tolerance = std::max(opt.absolute_tolerance, opt.relative_tolerance * residual);
  mesh::NodeMatrix trial;
  Eigen::VectorXd trial_g;
  // Quasistatic: projected until a full step has been taken (as solve/newton.h).
  bool use_exact = integrator != Integrator::kStatic;
  bool last_exact = false;
  while (true) {
    if (residual <= tolerance) {
      finish(solve::NewtonStatus::kConverged, "");
      break;
    }
    if (s.iterations >= opt.max_iterations) {
      finish(solve::NewtonStatus::kMaxIterations, "");
      return out;
    }
    // Exact Hessian (with the mass term it is SPD for any reasonable step),
    // the projected one when it is not or gives no descent direction.
    Eigen::VectorXd step;
    bool ok = false;
    for (const HessianKind kind : {HessianKind::kExact, HessianKind::kProjected}) {
      if (kind == HessianKind::kExact && !use_exact) continue;
      if (!FactorHessian(x, activations, kind, &s)) {
        if (kind == HessianKind::kExact) s.projected_fallbacks += 1;
        continue;
      }
      const auto t = Clock::now();
      step = cholesky_.Solve(-g);
      s.linear_solve_seconds += SecondsSince(t);
      if (g.dot(step) < 0.0 && step.allFinite()) {
        ok = true;
        last_exact = kind == HessianKind::kExact;
        break;
      }
      if (kind == HessianKind::kExact) s.projected_fallbacks += 1;
    }
    if (!ok) {
      finish(solve::NewtonStatus::kSingularStiffness,
             "the step's Hessian is not positive definite even projected");
      return out;
    }
    const double slope = g.dot(step);  // < 0: a descent direction
    double a_step = 1.0;
    bool accepted = false;
    double trial_phi = 0.0, trial_magnitude = 0.0, trial_residual = 0.0;
    for (int b = 0; b <= opt.max_backtracks; ++b) {
      trial = x;
      AddFree(step, a_step, &trial);
      trial_phi = Potential(trial, activations, &trial_g, &trial_magnitude, nullptr);
      trial_residual = trial_g.norm();
      if (std::isfinite(trial_phi) && std::isfinite(trial_residual)) {
        const double noise = 1e-12 * std::max(magnitude, trial_magnitude);
        const bool armijo = trial_phi <= phi + opt.armijo_constant * a_step * slope;
        const bool flat = std::abs(trial_phi - phi) <= noise && trial_residual < residual;
        if (armijo || flat) {
          accepted = true;
          break;
        }
      }
      a_step *= opt.backtrack_factor;
      s.backtracks += 1;
    }
    if (!accepted) {
      std::ostringstream m;
      m << "no step along the Newton direction decreases the incremental potential (iteration "
        << s.iterations << ", |∇Φ| " << residual << " N, tolerance " << tolerance << " N)";
      finish(solve::NewtonStatus::kLineSearchFailed, m.str());
      return out;
    }
    std::swap(x, trial);
    s.iterations += 1;
    s.exact_iterations += last_exact ? 1 : 0;
    use_exact = a_step == 1.0 || (integrator != Integrator::kStatic && last_exact);
    phi = trial_phi;
    g = trial_g;
    magnitude = trial_magnitude;
    residual = trial_residual;
  }
  // Accept: update velocity and acceleration.
  const Eigen::VectorXd xf = FreeVector(x);
  const auto& free = mesh.free_nodes();
  Eigen::VectorXd v_next = Eigen::VectorXd::Zero(xf.size()), a_next = v_next;
  if (integrator == Integrator::kBackwardEuler) {
    v_next = (xf - start_) / h;
  } else if (integrator == Integrator::kNewmark) {
    a_next = 4.0 / (h * h) * (xf - start_ - h * v) - acc;
    v_next = v + 0.5 * h * (acc + a_next);
  }
  x_ = x;
  for (size_t k = 0; k < free.size(); ++k) {
    v_.row(free[k]) = v_next.segment<3>(3 * k).transpose();
    acceleration_.row(free[k]) = a_next.segment<3>(3 * k).transpose();
  }
  if (contact_) Potential(x_, activations, nullptr, nullptr, &out.contact);
  out.kinetic_energy = KineticEnergy();
  out.elastic_energy = assembler_.Energy(x_, activations);
  s.seconds = SecondsSince(started);
  return out;
}

}  // namespace physeme::dynamics
