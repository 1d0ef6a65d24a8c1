// The inverse's equilibrium with contact (issue "contact in the inverse",
// off by default): x*(a, θ) minimizes E(x, a) + E_c(x, θ), E_c the penalty
// contact of contact/contact.h — the flesh's surface against itself (lip on
// lip) and against rigid teeth, the upper ones still with the maxilla, the
// lower ones moving with the mandible (pose fem::JawTransform(θ)).
//
// Solve: the contact Newton of dynamics::DynamicSolver (kStatic: Φ = E + E_c,
// SPD Newton systems, Armijo line search) by load steps from the last
// converged point (or the WarmStart state) — not from the *x given: a
// first-order prediction or one large step can carry a lip past the other
// one by more than the contact's max_depth, where the penalty lets go and
// the lips stay inside each other. Steps change an activation by ≤ 0.1, the
// opening by ≤ 5 mrad and a slide by ≤ 0.5 mm; a failed sequence is retried
// with twice as many steps. Without a known point it solves from *x.
// ComputeSensitivities: one factorization of H = ∇²(E + E_c) over the free
// dofs (DynamicSolver::ComputeStaticSensitivities) and one blocked solve;
// dx/dθ includes the lower teeth's own motion: for a skin vertex v touching
// them, with g_v and H_v the gradient and (exact) Hessian of its term and the
// teeth's point at x_v moving with velocity w_k = ∂x/∂θ_k (fem::JawJacobian
// at that point's rest position) and rotating with Ṙ_k,
//   ∂(∇_v E_c)/∂θ_k = Ṙ_k Rᵀ g_v − H_v w_k,
// whose negative is added to the θ right-hand sides (derived from
// E_c = f(R(θ)ᵀ(x − b(θ))), f the term in the teeth's frame). Rigid objects
// are not part of the inverse (they belong to synthesis).
//
// Not thread-safe. The FaceModel must outlive it.
#pragma once

#include <memory>
#include <vector>

#include "contact/contact.h"
#include "dynamics/dynamics.h"
#include "physeme/inverse/equilibrium.h"
#include "physeme/inverse/face_model.h"

namespace physeme::inverse {

// Teeth surfaces in the rest frame (either may be null) and the surface nodes
// that never touch them (sorted; e.g. inside them at rest).
struct Teeth {
  std::unique_ptr<contact::RigidMesh> upper;  // With the maxilla (never moves).
  std::unique_ptr<contact::RigidMesh> lower;  // With the mandible.
  std::vector<int> upper_ignored, lower_ignored;
};

class ContactEquilibrium final : public Equilibrium {
 public:
  // `surface`: the contact surface (node indices of model.mesh(), outward).
  // Throws std::invalid_argument on invalid options or surface.
  ContactEquilibrium(const FaceModel& model, const mesh::TriangleMatrix& surface,
                     contact::ContactOptions options, Teeth teeth,
                     const solve::NewtonOptions& newton);

  solve::NewtonSummary Solve(const Eigen::VectorXd& activations, const Eigen::Vector3d& theta,
                             mesh::NodeMatrix* x) override;
  solve::Sensitivities ComputeSensitivities(const mesh::NodeMatrix& x,
                                            const Eigen::VectorXd& activations,
                                            const Eigen::Vector3d& theta) override;
  void WarmStart(const Eigen::VectorXd& activations, const Eigen::Vector3d& theta,
                 const mesh::NodeMatrix& x) override;

  // The contact state at the end of the last converged Solve.
  const contact::ContactEvaluation& last_contact() const { return last_contact_; }

  // −∂²E_c/∂x_F∂θ of the lower teeth at x (#free dofs × 3; see the file comment).
  Eigen::MatrixXd MovingTeethForces(const mesh::NodeMatrix& x, const Eigen::Vector3d& theta);

 private:
  void Place(const Eigen::Vector3d& theta);

  const FaceModel& model_;
  Teeth teeth_;
  contact::SurfaceContact contact_;
  contact::SurfaceContact lower_teeth_only_;  // The same surface, no self contact.
  dynamics::DynamicSolver solver_;
  contact::ContactEvaluation last_contact_;
  // The last converged point (empty activations: none yet).
  Eigen::VectorXd known_a_;
  Eigen::Vector3d known_theta_ = Eigen::Vector3d::Zero();
  mesh::NodeMatrix known_x_;
};

}  // namespace physeme::inverse
