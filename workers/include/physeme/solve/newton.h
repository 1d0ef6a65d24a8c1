// Quasistatic equilibrium of the flesh and its sensitivities (DESIGN §3
// "Quasistatic equilibrium", "Sensitivities").
//
// QuasistaticSolver::Solve minimizes E(x, a) over the free nodes for given
// muscle activations a (#muscles) and jaw parameters θ (see fem/jaw.h):
// the jaw nodes of x are set from θ, fixed nodes keep the positions given in
// x, and the free nodes start from x (warm start). Each Newton iteration
// assembles K_FF (PSD-projected by default, so the system is SPD), solves
// K p = f, and backtracks along p until the Armijo condition on E holds
// (E(x + αp) ≤ E(x) − c α fᵀp); when |ΔE| is at round-off level (below
// 1e-12 Σ_tets|E_t|) a step that lowers ‖f‖ is accepted instead.
// Convergence: ‖f_F‖₂ ≤ max(absolute_tolerance, relative_tolerance·‖f_F(x₀)‖₂),
// or (step_tolerance > 0) a full step that moved no free node by more than
// step_tolerance.
//
// Linear solver: kCholesky factors K at every iteration (CHOLMOD, symbolic
// analysis once). kPcgWithPreviousFactor runs preconditioned CG with the most
// recent factorization this solver holds (from an earlier iteration or frame,
// or from ComputeSensitivities), refactoring only when CG does not reach its
// tolerance within pcg_max_iterations — "factorizations per frame" is the cost
// it avoids; where CG meets negative curvature on the exact K (not SPD), the
// projected K is factored at once instead of trying to factor the exact one.
// With chord_contraction > 0, iterations first try chord steps
// p = K_cached⁻¹ f with whatever factorization is cached (no assembly at all)
// while each one contracts ‖f‖ enough.
//
// ComputeSensitivities at an equilibrium x*: one factorization of the EXACT
// K_FF and one blocked solve give dx_F/daᵢ = K⁻¹ gᵢ and dx_F/dθₖ =
// −K⁻¹ K_FJ ∂x_J/∂θₖ. If the exact K_FF is not positive definite, the
// projected one is used and the result is flagged `approximate`. The count of
// tets whose Hessian projection would change something is reported either way.
//
// Errors a user can cause (wrong sizes, non-finite inputs) throw
// std::invalid_argument; numerical trouble is a status in the summary. Not
// thread-safe (holds the cached factorization): one solver per thread. The
// Assembler must outlive the solver.
#pragma once

#include <Eigen/Core>
#include <string>

#include "physeme/fem/assembler.h"
#include "physeme/solve/sparse_cholesky.h"

namespace physeme::solve {

enum class LinearSolverType {
  kCholesky,               // Refactor K at every Newton iteration.
  kPcgWithPreviousFactor,  // CG preconditioned by the cached factorization.
};

struct NewtonOptions {
  // Converged when ‖f_F‖₂ ≤ this, N.
  double absolute_tolerance = 1e-9;
  // ... or when ‖f_F‖₂ ≤ this × ‖f_F‖₂ at the start.
  double relative_tolerance = 1e-8;
  // Newton iterations at most.
  int max_iterations = 50;
  // Armijo sufficient-decrease constant c in (0, 1).
  double armijo_constant = 1e-4;
  // Step shrink factor per backtrack, in (0, 1).
  double backtrack_factor = 0.5;
  // Backtracks per line search at most before giving up.
  int max_backtracks = 30;
  // Use the PSD-projected element Hessians (SPD Newton). If false, the exact
  // Hessian is tried first and the projected one is used when it is not SPD.
  bool projected_hessian = true;
  // With projected_hessian: once a full step (α = 1) has been accepted, use
  // the exact Hessian (falling back to projected when it is not SPD, and
  // returning to projected after a shortened step). Projected Newton only
  // converges linearly where elements are compressed (their rotational modes
  // get clamped); the exact Hessian restores quadratic convergence near the
  // solution, where it is SPD at a stable equilibrium. A solve that follows
  // one which ended on exact steps (a warm-started next frame) starts exact.
  bool exact_hessian_near_solution = true;
  // How Newton systems are solved.
  LinearSolverType linear_solver = LinearSolverType::kCholesky;
  // PCG: relative residual target per Newton system (inexact Newton); the
  // target is never below half the Newton tolerance (the linear residual is
  // the next force to first order, so a tighter solve buys nothing).
  double pcg_relative_tolerance = 1e-3;
  // PCG: iterations before falling back to a fresh factorization.
  int pcg_max_iterations = 60;
  // ComputeSensitivities: count the tets whose Hessian projection would
  // change something (Sensitivities::indefinite_tets). Costs one extra
  // projected kernel evaluation (eigen-decomposition) per tet; when false,
  // indefinite_tets is reported as −1 and dx/dq are identical. Default true
  // (InverseOptions::DefaultNewton turns it off).
  bool count_indefinite_tets = true;
  // Chord (modified Newton) steps: while this solver holds a factorization
  // (from an earlier iteration, frame or ComputeSensitivities), first try
  // p = K_cached⁻¹ f, which needs no assembly and no factorization — one
  // back-substitution and one energy/force evaluation. The full step
  // (α = 1) is kept if it satisfies the line-search condition and lowers
  // ‖f_F‖₂ at least by this factor or to the convergence tolerance;
  // otherwise chord steps stop, for the rest of this solve and of later ones
  // until the next factorization (a stale factor does not get fresher), and
  // regular Newton iterations take over. In [0, 1); 0
  // (default) = off. Counted in NewtonSummary::iterations and
  // chord_iterations. InverseOptions::DefaultNewton uses 0.5.
  double chord_contraction = 0.0;
  // Also converged once an accepted full step (α = 1, chord or Newton) moved
  // no free node by more than this, m: Newton and chord iterations contract,
  // so the remaining error is at most about that step. 0 (default) = off.
  // (On the generated face's inverse, 1e-7 and 1e-6 m saved no iteration:
  // the force tolerance is met first, so the inverse leaves it off.)
  double step_tolerance = 0.0;

  bool IsValid(std::string* why) const;
};

enum class NewtonStatus {
  kConverged,
  kMaxIterations,
  kLineSearchFailed,
  kNonFinite,          // Energy or forces not finite at the start.
  kSingularStiffness,  // Even the projected K_FF is singular (unconstrained piece).
};

const char* NewtonStatusName(NewtonStatus status);

struct NewtonSummary {
  NewtonStatus status = NewtonStatus::kMaxIterations;
  std::string message;          // Human-readable outcome.
  int iterations = 0;           // Newton steps taken.
  int factorizations = 0;       // Numeric Cholesky factorizations.
  int failed_factorizations = 0;  // Of which found K not positive definite.
  int pcg_iterations = 0;       // CG iterations over all steps.
  int backtracks = 0;           // Line-search step halvings over all steps.
  int projected_fallbacks = 0;  // Exact K was not SPD → projected.
  int exact_iterations = 0;     // Newton steps taken with the exact Hessian.
  int chord_iterations = 0;     // Of `iterations`, chord steps (see chord_contraction).
  int rejected_chords = 0;      // Chord steps tried and not kept (0 or 1 per solve).
  double initial_residual = 0.0;  // ‖f_F‖₂ at the start, N.
  double final_residual = 0.0;    // ‖f_F‖₂ at the end, N.
  double energy = 0.0;            // E at the end, J.
  double seconds = 0.0;           // Wall time.
  double assembly_seconds = 0.0;  // Of which stiffness assembly.
  double factor_seconds = 0.0;    // Of which numeric factorization.
  double linear_solve_seconds = 0.0;  // Of which back-substitution and CG.
};

struct Sensitivities {
  Eigen::MatrixXd dx_da;      // #nodes·3 × #muscles, m per unit activation (node-major rows).
  Eigen::MatrixXd dx_dtheta;  // #nodes·3 × 3, m per rad / per m (jaw rows = ∂x_J/∂θ).
  bool ok = false;            // False if no K could be factored.
  bool approximate = false;   // The projected K was used (exact one not SPD).
  int indefinite_tets = 0;    // Tets whose Hessian projection changes something at x
                              // (−1 when NewtonOptions::count_indefinite_tets is false).
  double seconds = 0.0;
};

// Fills out->dx_da and out->dx_dtheta (#nodes·3 rows) from the blocked solve
// over the free dofs (columns: #muscles activations, then 3 jaw parameters):
// free rows from `free_solution`, jaw rows from `jaw_motion` (∂x_J/∂θ,
// Assembler::JawMotion), fixed rows zero.
void ScatterSensitivities(const fem::Assembler& assembler, const Eigen::MatrixXd& free_solution,
                          Eigen::MatrixXd jaw_motion, Sensitivities* out);

class QuasistaticSolver {
 public:
  // Throws std::invalid_argument if !options.IsValid.
  QuasistaticSolver(const fem::Assembler& assembler, NewtonOptions options = {});

  // Equilibrium for (a, θ), warm-started from *x (#nodes × 3; jaw rows are
  // overwritten from θ). On return *x is the last accepted iterate.
  NewtonSummary Solve(const Eigen::VectorXd& activations, const Eigen::Vector3d& theta,
                      mesh::NodeMatrix* x);

  // dx/da and dx/dθ at an equilibrium x of (a, θ). Leaves its factorization
  // cached as the next PCG preconditioner.
  Sensitivities ComputeSensitivities(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                                     const Eigen::Vector3d& theta);

  const NewtonOptions& options() const { return options_; }
  void set_options(const NewtonOptions& options);
  // Forgets the cached factorization (the symbolic analysis is kept).
  void DropFactorization() {
    have_factor_ = false;
    chord_rejected_since_factor_ = false;
  }
  const SparseCholesky& cholesky() const { return cholesky_; }

 private:
  // Factors stiffness_ (refilled as projected if the exact one fails and
  // allowed); returns false if no SPD factor could be made.
  bool FactorStiffness(const mesh::NodeMatrix& x, const Eigen::VectorXd& activations,
                       material::HessianKind kind, bool allow_projected_fallback,
                       NewtonSummary* summary);
  // PCG on stiffness_ preconditioned by cholesky_; returns iterations, or
  // −iterations on failure with *indefinite set when it met negative
  // curvature (stiffness_ is not SPD). `preconditioned_rhs`, if not null, is
  // cholesky_.Solve(rhs) already at hand (a rejected chord step's).
  int Pcg(const Eigen::VectorXd& rhs, double tolerance, Eigen::VectorXd* solution,
          bool* indefinite, const Eigen::VectorXd* preconditioned_rhs = nullptr) const;

  const fem::Assembler& assembler_;
  NewtonOptions options_;
  fem::StiffnessMatrix stiffness_;
  SparseCholesky cholesky_;
  bool have_factor_ = false;
  // A chord step with the cached factorization was rejected (see
  // NewtonOptions::chord_contraction); cleared by the next factorization.
  bool chord_rejected_since_factor_ = false;
  bool last_solve_ended_exact_ = false;
};

}  // namespace physeme::solve
