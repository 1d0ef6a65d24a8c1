// Dynamic forward simulation of the flesh: M ẍ + D ẋ = f(x, a) + f_contact(x)
// on the free nodes, with the jaw nodes prescribed and the fixed nodes still.
//
// Mass: lumped, each tet giving ρ V / 4 to each of its nodes (LumpedMass).
// Damping: Rayleigh, D = α M + β K_n with K_n the PSD-projected stiffness
// at the start of the step (fixed during the step).
//
// Each time step of length h minimizes an incremental potential Φ over the
// free dofs, so every Newton system can be made SPD (projected element
// Hessians, diagonal mass, PSD contact Hessians) and is solved by CHOLMOD:
//
//   backward Euler:  Φ = E(x) + E_c(x) + ½|x − x̂|²_M / h² + α/(2h)|x − x_n|²_M
//                        + β/(2h)(x − x_n)ᵀK_n(x − x_n),            x̂ = x_n + h v_n
//                    v_{n+1} = (x − x_n)/h.  First order, dissipative.
//   Newmark (average acceleration, β_N = ¼, γ = ½):
//                    Φ = E + E_c + 2|x − x̂|²_M/h² + α/h |x − x_n|²_M + β/h (x−x_n)ᵀK_n(x−x_n)
//                        − (α M v_n + β K_n v_n)·(x − x_n),  x̂ = x_n + h v_n + h²/4 a_n
//                    a_{n+1} = 4(x − x_n − h v_n)/h² − a_n, v_{n+1} = v_n + h(a_n + a_{n+1})/2.
//                    Second order; undamped, it conserves energy (exactly for
//                    a linear system, to O(h²) per period otherwise).
// With Integrator::kStatic the inertia and damping terms vanish: Φ = E + E_c
// (quasistatic equilibrium with contact).
//
// Newton: direction H p = −∇Φ with the exact element and contact Hessians
// where H is SPD (always tried first in the dynamic modes, after a full step in the
// quasistatic one), else the projected ones; backtracking until Armijo holds on Φ (or Φ
// is flat at round-off and ‖∇Φ‖ drops), converged when ‖∇Φ_F‖ ≤
// max(absolute_tolerance, relative_tolerance·‖∇Φ_F(x₀)‖) (NewtonOptions;
// only these and the line-search fields are used). The contact energy is a
// function of x alone (SurfaceContact finds its pairs at every evaluation,
// line-search trials included), so Armijo compares like with like. The
// sparsity of H is the tets' pattern plus every self-contact node pair seen
// so far in this solver (it only grows, so CHOLMOD re-analyzes only when a
// new pair appears).
//
// Errors a user can cause throw std::invalid_argument; a step whose Newton
// fails leaves the state unchanged and reports its status. Not thread-safe.
#pragma once

#include <Eigen/Core>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "contact/contact.h"
#include "physeme/fem/assembler.h"
#include "physeme/solve/newton.h"
#include "physeme/solve/sparse_cholesky.h"

namespace physeme::dynamics {

enum class Integrator { kStatic, kBackwardEuler, kNewmark };
const char* IntegratorName(Integrator integrator);

struct DynamicsOptions {
  Integrator integrator = Integrator::kBackwardEuler;
  double rayleigh_mass = 10.0;       // α, 1/s.
  double rayleigh_stiffness = 0.002;  // β, s.
  // Newton tolerances, iteration and line-search limits (the linear solver
  // and Hessian choices of NewtonOptions are not used: always projected +
  // Cholesky).
  solve::NewtonOptions newton;

  bool IsValid(std::string* why) const;
};

// Lumped nodal masses (kg, #nodes): tet t gives density[material(t)] · V_t / 4
// to each node. `density` needs ≥ mesh.num_materials() entries, each > 0 (kg/m³).
Eigen::VectorXd LumpedMass(const mesh::TetMesh& mesh, const std::vector<double>& density);

struct StepSummary {
  solve::NewtonSummary newton;     // Iterations, factorizations, timings, status.
  contact::ContactEvaluation contact;  // At the end of the step.
  double kinetic_energy = 0.0;     // ½ vᵀMv after the step, J.
  double elastic_energy = 0.0;     // E(x, a) after the step, J.
};

class DynamicSolver {
 public:
  // `contact` may be null (no contact); it must outlive the solver. Throws
  // std::invalid_argument on invalid options or a mass vector of wrong size
  // or with a free node of zero mass.
  DynamicSolver(const fem::Assembler& assembler, Eigen::VectorXd mass, DynamicsOptions options,
                contact::SurfaceContact* contact = nullptr);

  // Starts from positions x (jaw rows as given) with free-node velocity v
  // (#nodes × 3; rows of non-free nodes ignored) at activations a. Newmark's
  // initial acceleration is M⁻¹(f(x) − D v) there.
  void Reset(const mesh::NodeMatrix& x, const mesh::NodeMatrix& velocity,
             const Eigen::VectorXd& activations);

  // One step of length h (s) to activations a and jaw θ at its end (the jaw
  // nodes are placed for θ). kStatic ignores h and solves the equilibrium.
  // On failure the state is unchanged.
  StepSummary Step(const Eigen::VectorXd& activations, const Eigen::Vector3d& theta, double h);

  // Sensitivities of the quasistatic equilibrium WITH contact (kStatic) at x,
  // an equilibrium of E + E_c for (a, θ) such as positions() after a
  // converged kStatic Step: with H = ∇²(E + E_c) over the free dofs (no
  // inertia or damping terms),
  //   dx_F/daᵢ = H_FF⁻¹ gᵢ,F,   dx_F/dθₖ = −H_FF⁻¹ H_FJ ∂x_J/∂θₖ,
  // H_FJ including the contact terms that couple free nodes to jaw nodes.
  // One factorization (the exact element and contact Hessians; if that H_FF
  // is not positive definite, the projected ones and `approximate` is set)
  // and one blocked solve, as solve::QuasistaticSolver::ComputeSensitivities
  // (same layout: #nodes·3 rows, jaw rows = ∂x_J/∂θ, fixed rows zero). The
  // obstacles are held where they are: an obstacle whose pose moves with θ
  // (teeth, an object on the jaw) adds its −∂²E_c/∂x_F∂θ, which the caller
  // passes as `obstacle_jaw_forces` (#free dofs × 3; null = none). Throws
  // std::invalid_argument on wrong sizes or non-finite input; leaves the
  // factorization for the next Step's pattern (values are refilled there).
  solve::Sensitivities ComputeStaticSensitivities(const mesh::NodeMatrix& x,
                                                  const Eigen::VectorXd& activations,
                                                  const Eigen::Vector3d& theta,
                                                  const Eigen::MatrixXd* obstacle_jaw_forces = nullptr);

  const mesh::NodeMatrix& positions() const { return x_; }
  const mesh::NodeMatrix& velocity() const { return v_; }
  const Eigen::VectorXd& mass() const { return mass_; }
  double KineticEnergy() const;
  const DynamicsOptions& options() const { return options_; }
  void set_integrator(Integrator integrator) { options_.integrator = integrator; }

 private:
  // Φ and, when non-null, its free-dof gradient ∇Φ (= −force).
  double Potential(const mesh::NodeMatrix& x, const Eigen::VectorXd& a,
                   Eigen::VectorXd* gradient, double* energy_magnitude,
                   contact::ContactEvaluation* contact_eval) const;
  // Fills hessian_ at x; returns false if it cannot be factored.
  bool FactorHessian(const mesh::NodeMatrix& x, const Eigen::VectorXd& a,
                     material::HessianKind kind, solve::NewtonSummary* s);
  // hessian_ = tet_hessian_ + the contact blocks (free rows and columns;
  // the pattern grows by their node pairs), factored; false if not SPD.
  bool FactorWithContact(const std::vector<contact::HessianBlock>& blocks);
  Eigen::VectorXd FreeVector(const mesh::NodeMatrix& m) const;
  void AddFree(const Eigen::VectorXd& step, double alpha, mesh::NodeMatrix* x) const;

  const fem::Assembler& assembler_;
  Eigen::VectorXd mass_;       // Per node.
  Eigen::VectorXd free_mass_;  // Per free dof.
  DynamicsOptions options_;
  contact::SurfaceContact* contact_;

  // State.
  mesh::NodeMatrix x_, v_, acceleration_;

  // Per-step quadratic terms (free dofs).
  double mass_coefficient_ = 0.0;       // c_m: ½ c_m |x − x̃|²_M
  Eigen::VectorXd target_;              // x̃
  double stiffness_coefficient_ = 0.0;  // c_d: ½ c_d (x − x_n)ᵀ K_n (x − x_n)
  Eigen::VectorXd linear_;              // b: − b·(x − x_n)
  Eigen::VectorXd start_;               // x_n (free dofs)
  fem::StiffnessMatrix damping_stiffness_;  // K_n (upper)

  fem::StiffnessMatrix tet_hessian_;
  fem::StiffnessMatrix hessian_;
  std::set<std::pair<int, int>> contact_pairs_;  // Free node pairs (lo < hi) in the pattern.
  solve::SparseCholesky cholesky_;
};

}  // namespace physeme::dynamics
