// Flesh that slides on bone: free nodes of the inner surface that move along
// the bone but neither into it nor away from it (the lips over the teeth, the
// cheek over the masseter and the mandible's body), as a stiff foundation on
// the bone's normal only:
//
//   E_s(x, θ) = Σ_i ½ k_i (n_i · (x_i − p_i))²,   k_i = stiffness · area_i,
//
// p_i = T(X_i) and n_i = R n0_i: the node's rest position (on the bone) and
// the bone's unit normal there, out of the flesh, carried by the skull
// (T = identity) or by the mandible (T = JawTransform(θ), R its rotation).
// The plane is the bone's tangent plane at rest: a node that slides d along a
// bone of curvature radius r leaves the true surface by about d²/2r (0.4 mm
// for 5 mm on 30 mm), which the flesh, not the bone, absorbs.
//
// With k_i much larger than the flesh's own stiffness at the node the normal
// gap stays micrometres (stiffness 1e10 Pa/m: 1 μm per 10 kPa of pressure),
// and the term is quadratic in x, so it never spoils Newton's convergence.
//
// SlidingTerm evaluates one node's energy, force and 3×3 Hessian block (k n nᵀ)
// and SlidingJawForceSensitivity its ∂f/∂θ, for a given pose of the mandible;
// the Assembler adds them to the flesh's. Pure functions; thread-safe.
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
  // Normal force per area per metre of gap, Pa/m. The default keeps the gap
  // under 1 μm at the pressures muscles produce (≲ 10 kPa).
  double stiffness = 1e10;

  bool empty() const { return nodes.empty(); }
  bool IsValid(int num_nodes, std::string* why) const;
};

// One node's term at its current plane: gap g = n·(x − p), energy ½ k g²,
// force −k g n on the node, Hessian k n nᵀ.
struct SlidingNodeTerm {
  double energy = 0.0;
  Eigen::Vector3d force = Eigen::Vector3d::Zero();
  Eigen::Matrix3d hessian = Eigen::Matrix3d::Zero();
};

// The term of node i of `support` at position x_i with the skull's planes
// fixed and the mandible's placed by `jaw_pose` (model_from_rest).
SlidingNodeTerm SlidingTerm(const SlidingSupport& support, int i, const Eigen::Vector3d& x_i,
                            const Eigen::Vector3d& rest_i, const Eigen::Isometry3d& jaw_pose);

// ∂f_i/∂θ (3 × 3) of a mandible-carried node i at x_i: the plane moves with
// θ while x_i stays (zero for the skull's nodes). `jaw_pose` is
// JawTransform(jaw, theta), computed once by the caller for all nodes.
Eigen::Matrix3d SlidingJawForceSensitivity(const SlidingSupport& support, int i,
                                           const Eigen::Vector3d& x_i,
                                           const Eigen::Vector3d& rest_i, const JawFrame& jaw,
                                           const Eigen::Vector3d& theta,
                                           const Eigen::Isometry3d& jaw_pose);

}  // namespace physeme::fem
