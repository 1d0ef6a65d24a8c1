// The equilibrium the per-frame inverse differentiates: x*(a, θ), solved
// from a warm start, and its sensitivities dx*/dq at a solution
// (shard_solver.h). FleshEquilibrium is the flesh alone
// (solve::QuasistaticSolver); the inverse module's ContactEquilibrium
// (src/inverse/contact_equilibrium.h) adds lip–lip and lip–teeth contact.
// Implementations are not thread-safe (they hold factorizations).
#pragma once

#include <Eigen/Core>

#include "physeme/fem/assembler.h"
#include "physeme/mesh/tet_mesh.h"
#include "physeme/solve/newton.h"

namespace physeme::inverse {

class Equilibrium {
 public:
  virtual ~Equilibrium() = default;
  // Equilibrium for (a, θ), warm-started from *x (#nodes × 3; jaw rows set
  // from θ). On return *x is the last accepted iterate.
  virtual solve::NewtonSummary Solve(const Eigen::VectorXd& activations,
                                     const Eigen::Vector3d& theta, mesh::NodeMatrix* x) = 0;
  // dx/da and dx/dθ at an equilibrium x of (a, θ), laid out as
  // solve::Sensitivities (#nodes·3 rows; jaw rows ∂x_J/∂θ, fixed rows 0).
  virtual solve::Sensitivities ComputeSensitivities(const mesh::NodeMatrix& x,
                                                    const Eigen::VectorXd& activations,
                                                    const Eigen::Vector3d& theta) = 0;
  // x is an equilibrium of (a, θ) (a shard's start state): implementations
  // that continue from a known solution start from it.
  virtual void WarmStart(const Eigen::VectorXd& activations, const Eigen::Vector3d& theta,
                         const mesh::NodeMatrix& x) {
    (void)activations, (void)theta, (void)x;
  }
};

// The flesh's own quasistatic equilibrium (no contact).
class FleshEquilibrium final : public Equilibrium {
 public:
  FleshEquilibrium(const fem::Assembler& assembler, const solve::NewtonOptions& newton)
      : solver_(assembler, newton) {}
  solve::NewtonSummary Solve(const Eigen::VectorXd& activations, const Eigen::Vector3d& theta,
                             mesh::NodeMatrix* x) override {
    return solver_.Solve(activations, theta, x);
  }
  solve::Sensitivities ComputeSensitivities(const mesh::NodeMatrix& x,
                                            const Eigen::VectorXd& activations,
                                            const Eigen::Vector3d& theta) override {
    return solver_.ComputeSensitivities(x, activations, theta);
  }

 private:
  solve::QuasistaticSolver solver_;
};

}  // namespace physeme::inverse
