// Flesh that slides on bone: free nodes of the inner surface that move along
// the bone but neither into it nor away from it (the lips over the teeth, the
// cheek over the masseter and the mandible's body), as a stiff foundation on
// the bone's normal only:
//
//   E_s(x, θ) = Σ_i ½ k_i φ_i(x_i)²,   k_i = stiffness · area_i,
//   φ_i(x) = n0_i · d + ½ dᵀ S_i d,    d = T⁻¹(x) − X_i,
//
// the gap to the bone's osculating quadric at the node: X_i is the node's rest
// position (on the bone), n0_i the bone's unit normal there (out of the flesh)
// and S_i its shape tensor (symmetric, S n0 = 0, 1/m; none: the tangent plane),
// carried by the skull (T = identity) or by the mandible (T = JawTransform(θ)).
// With the curvature a node that slides d along a bone of radius r follows it
// (on the plane it would leave the surface by about d²/2r: 2 mm for 10 mm on
// 25 mm, which the lips' corners slide along the dental arch in a smile).
//
// With k_i much larger than the flesh's own stiffness at the node the gap stays
// micrometres (stiffness 1e10 Pa/m: 1 μm per 10 kPa of pressure). The Hessian
// is exact, k (g gᵀ + φ S) with g = ∇φ: the second part is the pressure's
// stiffness on a curved support (k φ is the contact pressure).
//
// SlidingTerm evaluates one node's energy, force and 3×3 Hessian block and
// SlidingJawForceSensitivity its ∂f/∂θ, for a given pose of the mandible; the
// Assembler adds them to the flesh's. Pure functions; thread-safe.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "physeme/fem/jaw.h"

namespace physeme::fem {

struct SlidingSupport {
  std::vector<int> nodes;                             // Sorted, no repeats, free nodes.
  Eigen::Matrix<double, Eigen::Dynamic, 3> normals;   // #nodes × 3, unit, into the bone.
  Eigen::VectorXd areas;                              // #nodes, m² (the node's share of the surface).
  std::vector<char> on_jaw;                           // #nodes; 1: the mandible's plane.
  // #nodes shape tensors at rest (symmetric, S n = 0, 1/m), or none: every
  // support is its tangent plane.
  std::vector<Eigen::Matrix3d> curvatures;
  // #nodes flags, or none (all 0): 1 = the flesh may leave the bone there (a
  // one-sided support, E = ½ k max(φ, 0)²: the bone pushes, never pulls, as the
  // cheek on the teeth that air in the vestibule lifts off), 0 = it stays on it.
  std::vector<char> lift_off;
  // Normal force per area per metre of gap, Pa/m. The default keeps the gap
  // under 1 μm at the pressures muscles produce (≲ 10 kPa).
  double stiffness = 1e10;

  bool empty() const { return nodes.empty(); }
  bool IsValid(int num_nodes, std::string* why) const;
};

// One node's term at its current support: gap φ, energy ½ k φ², force −k φ ∇φ
// on the node, Hessian k (∇φ ∇φᵀ + φ ∇²φ).
struct SlidingNodeTerm {
  double energy = 0.0;
  Eigen::Vector3d force = Eigen::Vector3d::Zero();
  Eigen::Matrix3d hessian = Eigen::Matrix3d::Zero();
};

// The term of node i of `support` at position x_i with the skull's supports
// fixed and the mandible's placed by `jaw_pose` (model_from_rest). `projected`:
// the Hessian clamped to positive semi-definite (the pressure's stiffness on a
// curved support is indefinite where the flesh pulls away from a convex bone),
// for the solvers' SPD Newton steps.
SlidingNodeTerm SlidingTerm(const SlidingSupport& support, int i, const Eigen::Vector3d& x_i,
                            const Eigen::Vector3d& rest_i, const Eigen::Isometry3d& jaw_pose,
                            bool projected = false);

// ∂f_i/∂θ (3 × 3) of a mandible-carried node i at x_i: the plane moves with
// θ while x_i stays (zero for the skull's nodes). `jaw_pose` is
// JawTransform(jaw, theta), computed once by the caller for all nodes.
Eigen::Matrix3d SlidingJawForceSensitivity(const SlidingSupport& support, int i,
                                           const Eigen::Vector3d& x_i,
                                           const Eigen::Vector3d& rest_i, const JawFrame& jaw,
                                           const Eigen::Vector3d& theta,
                                           const Eigen::Isometry3d& jaw_pose);

}  // namespace physeme::fem
