#include "physeme/solve/newton.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <utility>

namespace physeme::solve {
namespace {

using material::HessianKind;
using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

void AddToFree(const mesh::TetMesh& mesh, const Eigen::VectorXd& step, double alpha,
               mesh::NodeMatrix* x) {
  const auto& free = mesh.free_nodes();
  for (size_t k = 0; k < free.size(); ++k)
    x->row(free[k]) += alpha * step.segment<3>(3 * k).transpose();
}

// Largest node displacement of a step over the free nodes (3 entries each).
double MaxNodeStep(const Eigen::VectorXd& step, double alpha) {
  double worst = 0.0;
  for (Eigen::Index k = 0; 3 * k < step.size(); ++k)
    worst = std::max(worst, step.segment<3>(3 * k).squaredNorm());
  return alpha * std::sqrt(worst);
}

}  // namespace

const char* NewtonStatusName(NewtonStatus status) {
  switch (status) {
    case NewtonStatus::kConverged: return "converged";
    case NewtonStatus::kMaxIterations: return "max_iterations";
    case NewtonStatus::kLineSearchFailed: return "line_search_failed";
    case NewtonStatus::kNonFinite: return "non_finite";
    case NewtonStatus::kSingularStiffness: return "singular_stiffness";
  }
  return "unknown";
}

bool NewtonOptions::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (!(absolute_tolerance >= 0.0)) return fail("absolute_tolerance must be ≥ 0");
  if (!(relative_tolerance >= 0.0 && relative_tolerance < 1.0))
    return fail("relative_tolerance must be in [0, 1)");
  if (absolute_tolerance == 0.0 && relative_tolerance == 0.0)
    return fail("absolute_tolerance and relative_tolerance cannot both be 0");
  if (max_iterations < 0) return fail("max_iterations must be ≥ 0");
  if (!(armijo_constant > 0.0 && armijo_constant < 1.0)) return fail("armijo_constant must be in (0, 1)");
  if (!(backtrack_factor > 0.0 && backtrack_factor < 1.0))
    return fail("backtrack_factor must be in (0, 1)");
  if (max_backtracks < 0) return fail("max_backtracks must be ≥ 0");
  if (!(pcg_relative_tolerance > 0.0 && pcg_relative_tolerance < 1.0))
    return fail("pcg_relative_tolerance must be in (0, 1)");
  if (pcg_max_iterations < 1) return fail("pcg_max_iterations must be ≥ 1");
  if (!(chord_contraction >= 0.0 && chord_contraction < 1.0))
    return fail("chord_contraction must be in [0, 1)");
  if (!(step_tolerance >= 0.0 && std::isfinite(step_tolerance)))
    return fail("step_tolerance must be finite and ≥ 0");
  return true;
}

QuasistaticSolver::QuasistaticSolver(const fem::Assembler& assembler, NewtonOptions options)
    : assembler_(assembler), stiffness_(assembler.MakeStiffness()) {
  set_options(options);
}

void QuasistaticSolver::set_options(const NewtonOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw std::invalid_argument("NewtonOptions: " + why);
  options_ = options;
}

bool QuasistaticSolver::FactorStiffness(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                                        HessianKind kind, bool allow_projected_fallback,
                                        NewtonSummary* summary) {
  bool ok = cholesky_.Factorize(stiffness_);
  summary->factorizations += 1;
  summary->failed_factorizations += ok ? 0 : 1;
  summary->factor_seconds += cholesky_.factorize_seconds();
  if (!ok && kind == HessianKind::kExact && allow_projected_fallback) {
    const fem::AssemblySummary a =
        assembler_.Evaluate(x, activations, HessianKind::kProjected, nullptr, &stiffness_);
    summary->assembly_seconds += a.seconds;
    ok = cholesky_.Factorize(stiffness_);
    summary->factorizations += 1;
    summary->failed_factorizations += ok ? 0 : 1;
    summary->factor_seconds += cholesky_.factorize_seconds();
    summary->projected_fallbacks += 1;
  }
  have_factor_ = ok;
  chord_rejected_since_factor_ = false;
  return ok;
}

int QuasistaticSolver::Pcg(const Eigen::VectorXd& rhs, double tolerance,
                           Eigen::VectorXd* solution, bool* indefinite,
                           const Eigen::VectorXd* preconditioned_rhs) const {
  *indefinite = false;
  const auto k = stiffness_.selfadjointView<Eigen::Upper>();
  Eigen::VectorXd x = Eigen::VectorXd::Zero(rhs.size());
  Eigen::VectorXd r = rhs;
  Eigen::VectorXd z;
  if (preconditioned_rhs)
    z = *preconditioned_rhs;
  else
    z = cholesky_.Solve(r);
  Eigen::VectorXd p = z;
  double rz = r.dot(z);
  Eigen::VectorXd q(rhs.size());
  for (int it = 1; it <= options_.pcg_max_iterations; ++it) {
    q.noalias() = k * p;
    const double pq = p.dot(q);
    if (!(pq > 0.0)) {  // Not SPD along p.
      *indefinite = true;
      return -it;
    }
    const double alpha = rz / pq;
    x.noalias() += alpha * p;
    r.noalias() -= alpha * q;
    if (r.norm() <= tolerance) {
      *solution = std::move(x);
      return it;
    }
    z = cholesky_.Solve(r);
    const double rz_next = r.dot(z);
    p = z + (rz_next / rz) * p;
    rz = rz_next;
  }
  return -options_.pcg_max_iterations;
}

NewtonSummary QuasistaticSolver::Solve(const Eigen::VectorXd& activations,
                                       const Eigen::Vector3d& theta, mesh::NodeMatrix* x) {
  const auto start = Clock::now();
  if (x == nullptr) throw std::invalid_argument("QuasistaticSolver::Solve: x is null");
  assembler_.CheckInputs(*x, activations);
  assembler_.ApplyJaw(theta, x);
  const bool projected_by_default = options_.projected_hessian;
  bool use_exact = !projected_by_default ||
                   (options_.exact_hessian_near_solution && last_solve_ended_exact_);
  bool last_step_exact = false;
  const mesh::TetMesh& mesh = assembler_.mesh();

  NewtonSummary s;
  Eigen::VectorXd f;
  fem::AssemblySummary current = assembler_.Evaluate(*x, activations, HessianKind::kNone, &f, nullptr);
  double residual = f.norm();
  s.initial_residual = residual;
  if (!std::isfinite(current.energy) || !std::isfinite(residual)) {
    s.status = NewtonStatus::kNonFinite;
    s.message = "energy or forces are not finite at the start";
    s.seconds = SecondsSince(start);
    return s;
  }
  const double tolerance =
      std::max(options_.absolute_tolerance, options_.relative_tolerance * s.initial_residual);
  mesh::NodeMatrix trial;
  Eigen::VectorXd trial_f, step;
  bool try_chord = options_.chord_contraction > 0.0;
  // After a rejected chord step: its K_cached⁻¹ f, which is the first
  // preconditioned residual of the PCG that follows at the same x.
  bool chord_step_at_hand = false;
  while (true) {
    if (residual <= tolerance) {
      s.status = NewtonStatus::kConverged;
      break;
    }
    if (s.iterations >= options_.max_iterations) {
      s.status = NewtonStatus::kMaxIterations;
      break;
    }
    // A cached factorization only grows staler until the next one is made:
    // after one rejected chord step, later solves go straight to Newton (on
    // the generated face's inverse, 29.8k tets, 40 frames: 12 instead of 50
    // rejected chord steps, each a wasted back-substitution and force
    // evaluation, for 1 instead of 10 accepted ones).
    if (try_chord && have_factor_ && !chord_rejected_since_factor_) {
      // Chord step with the cached factorization: no assembly, no factoring.
      const auto t = Clock::now();
      step = cholesky_.Solve(f);
      s.linear_solve_seconds += SecondsSince(t);
      const double slope = f.dot(step);
      bool accepted = false;
      fem::AssemblySummary trial_summary;
      double trial_residual = 0.0;
      if (slope > 0.0 && step.allFinite()) {
        trial = *x;
        AddToFree(mesh, step, 1.0, &trial);
        trial_summary = assembler_.Evaluate(trial, activations, HessianKind::kNone, &trial_f, nullptr);
        trial_residual = trial_f.norm();
        if (std::isfinite(trial_summary.energy) && std::isfinite(trial_residual) &&
            (trial_residual <= options_.chord_contraction * residual ||
             trial_residual <= tolerance)) {
          const double noise =
              1e-12 * std::max(current.energy_magnitude, trial_summary.energy_magnitude);
          const bool armijo =
              trial_summary.energy <= current.energy - options_.armijo_constant * slope;
          const bool flat = std::abs(trial_summary.energy - current.energy) <= noise;
          accepted = armijo || flat;
        }
      }
      if (accepted) {
        std::swap(*x, trial);
        std::swap(f, trial_f);
        current = trial_summary;
        residual = trial_residual;
        s.iterations += 1;
        s.chord_iterations += 1;
        if (options_.step_tolerance > 0.0 && MaxNodeStep(step, 1.0) <= options_.step_tolerance) {
          s.status = NewtonStatus::kConverged;
          break;
        }
        continue;
      }
      try_chord = false;
      chord_rejected_since_factor_ = true;
      s.rejected_chords += 1;
      chord_step_at_hand = step.allFinite();
    }
    // Newton direction K p = f for the Hessian `kind`; false when K is
    // singular or p is not a descent direction.
    bool factor_next_direction = false;
    auto direction = [&](HessianKind kind) {
      s.assembly_seconds += assembler_.Evaluate(*x, activations, kind, nullptr, &stiffness_).seconds;
      bool solved = false;
      if (options_.linear_solver == LinearSolverType::kPcgWithPreviousFactor && have_factor_ &&
          !std::exchange(factor_next_direction, false)) {
        const auto t = Clock::now();
        // Inexact Newton: the linear residual f − K p is (to first order)
        // the force after the step, so solving below half the Newton
        // tolerance buys nothing.
        const double target =
            std::max(options_.pcg_relative_tolerance * residual, 0.5 * tolerance);
        bool indefinite = false;
        Eigen::VectorXd chord_step;
        if (std::exchange(chord_step_at_hand, false)) chord_step = step;
        const int it =
            Pcg(f, target, &step, &indefinite, chord_step.size() ? &chord_step : nullptr);
        s.linear_solve_seconds += SecondsSince(t);
        s.pcg_iterations += std::abs(it);
        solved = it > 0;
        // CG met negative curvature: this exact K is not SPD, so factoring
        // it would fail too; the caller falls back to the projected K and
        // factors that at once, which saves the doomed factorization (on the
        // ~95k generated face most warm trial points came here, each paying
        // a failed and a projected factorization).
        if (!solved && indefinite && kind == HessianKind::kExact) {
          factor_next_direction = true;
          return false;
        }
      }
      if (!solved) {
        chord_step_at_hand = false;
        if (!FactorStiffness(*x, activations, kind, true, &s)) return false;
        const auto t = Clock::now();
        step = cholesky_.Solve(f);
        s.linear_solve_seconds += SecondsSince(t);
      }
      return f.dot(step) > 0.0 && step.allFinite();  // f·p = −∇E·p
    };
    const int fallbacks_before = s.projected_fallbacks;
    bool ok = direction(use_exact ? HessianKind::kExact : HessianKind::kProjected);
    if (!ok && use_exact) {
      s.projected_fallbacks += 1;
      ok = direction(HessianKind::kProjected);
    }
    if (!ok) {
      s.status = have_factor_ ? NewtonStatus::kLineSearchFailed : NewtonStatus::kSingularStiffness;
      s.message = have_factor_
                      ? "Newton direction is not a descent direction"
                      : "stiffness is singular even after PSD projection (a free part is unconstrained?)";
      break;
    }
    const bool exact_step = use_exact && s.projected_fallbacks == fallbacks_before;
    const double slope = f.dot(step);
    double alpha = 1.0;
    bool accepted = false;
    fem::AssemblySummary trial_summary;
    double trial_residual = 0.0;
    for (int b = 0; b <= options_.max_backtracks; ++b) {
      trial = *x;
      AddToFree(mesh, step, alpha, &trial);
      trial_summary = assembler_.Evaluate(trial, activations, HessianKind::kNone, &trial_f, nullptr);
      trial_residual = trial_f.norm();
      if (std::isfinite(trial_summary.energy) && std::isfinite(trial_residual)) {
        const double noise =
            1e-12 * std::max(current.energy_magnitude, trial_summary.energy_magnitude);
        const bool armijo =
            trial_summary.energy <= current.energy - options_.armijo_constant * alpha * slope;
        const bool flat = std::abs(trial_summary.energy - current.energy) <= noise &&
                          trial_residual < residual;
        if (armijo || flat) {
          accepted = true;
          break;
        }
      }
      alpha *= options_.backtrack_factor;
      s.backtracks += 1;
    }
    if (!accepted) {
      s.status = NewtonStatus::kLineSearchFailed;
      s.message = "no step along the Newton direction decreases the energy";
      break;
    }
    s.exact_iterations += exact_step ? 1 : 0;
    last_step_exact = exact_step;
    // Exact Hessian after full steps (see NewtonOptions), projected otherwise.
    const bool fell_back = use_exact && !exact_step;
    use_exact = !projected_by_default ||
                (options_.exact_hessian_near_solution && alpha == 1.0 && !fell_back);
    std::swap(*x, trial);
    std::swap(f, trial_f);
    current = trial_summary;
    residual = trial_residual;
    s.iterations += 1;
    if (options_.step_tolerance > 0.0 && alpha == 1.0 &&
        MaxNodeStep(step, 1.0) <= options_.step_tolerance) {
      s.status = NewtonStatus::kConverged;
      break;
    }
  }
  if (s.iterations > s.chord_iterations) {  // Chord steps alone leave the choice as it was.
    last_solve_ended_exact_ = s.status == NewtonStatus::kConverged && last_step_exact;
  }
  s.final_residual = residual;
  s.energy = current.energy;
  s.seconds = SecondsSince(start);
  if (s.message.empty()) {
    std::ostringstream m;
    m << NewtonStatusName(s.status) << " after " << s.iterations << " iterations, |f| "
      << s.initial_residual << " -> " << s.final_residual << " N";
    s.message = m.str();
  }
  return s;
}

Sensitivities QuasistaticSolver::ComputeSensitivities(const mesh::NodeMatrix& x,
                                                      const Eigen::VectorXd& activations,
                                                      const Eigen::Vector3d& theta) {
  const auto start = Clock::now();
  assembler_.CheckInputs(x, activations);
  if (!theta.allFinite()) throw std::invalid_argument("ComputeSensitivities: θ is not finite");
  Sensitivities out;
  const bool count = options_.count_indefinite_tets;
  // Exact K, unit-activation forces gᵢ and −K_FJ ∂x_J/∂θ in one pass.
  Eigen::MatrixXd unit_forces, jaw_forces;
  const int indefinite =
      assembler_
          .EvaluateWithSensitivityTerms(x, activations, theta, HessianKind::kExact, &stiffness_,
                                        &unit_forces, &jaw_forces, count)
          .indefinite_tets;
  out.indefinite_tets = count ? indefinite : -1;
  HessianKind kind = HessianKind::kExact;
  bool ok = cholesky_.Factorize(stiffness_);
  if (!ok) {
    out.approximate = true;
    kind = HessianKind::kProjected;
    assembler_.Evaluate(x, activations, kind, nullptr, &stiffness_);
    ok = cholesky_.Factorize(stiffness_);
  }
  have_factor_ = ok;
  chord_rejected_since_factor_ = false;
  out.ok = ok;
  if (!ok) {
    out.seconds = SecondsSince(start);
    return out;
  }
  const int m = assembler_.num_muscles();
  const int n = assembler_.num_free_dofs();
  Eigen::MatrixXd rhs(n, m + 3);
  rhs.leftCols(m) = unit_forces;
  rhs.rightCols(3) = kind == HessianKind::kExact
                         ? jaw_forces
                         : assembler_.JawForceSensitivity(x, activations, theta, kind);
  ScatterSensitivities(assembler_, cholesky_.Solve(rhs), assembler_.JawMotion(theta), &out);
  out.seconds = SecondsSince(start);
  return out;
}

void ScatterSensitivities(const fem::Assembler& assembler, const Eigen::MatrixXd& free_solution,
                          Eigen::MatrixXd jaw_motion, Sensitivities* out) {
  const int m = assembler.num_muscles();
  const mesh::TetMesh& mesh = assembler.mesh();
  out->dx_da = Eigen::MatrixXd::Zero(3 * mesh.num_nodes(), m);
  out->dx_dtheta = std::move(jaw_motion);
  const auto& free = mesh.free_nodes();
  for (size_t k = 0; k < free.size(); ++k) {
    out->dx_da.middleRows<3>(3 * free[k]) = free_solution.block(3 * k, 0, 3, m);
    out->dx_dtheta.middleRows<3>(3 * free[k]) = free_solution.block(3 * k, m, 3, 3);
  }
}

}  // namespace physeme::solve
