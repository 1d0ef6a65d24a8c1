// Rigid mandible kinematics: where a jaw-driven node is for jaw parameters θ.
//
// θ = (α, s_L, s_R): α = opening angle about the temporomandibular (TMJ) axis
// (radians, right-hand rule about `tmj_axis`), s_L / s_R = forward slide of the
// left / right condyle along `slide_direction` (metres). Exactly:
//
//   x(θ; X) = p + t + R_yaw(ψ) R_open(α) (X − p)
//   t = ½ (s_L + s_R) · s,   ψ = (s_L − s_R) / D,   yaw axis v = a × s
//
// with p = `tmj_point` (midpoint between the condyles), a = `tmj_axis` (unit,
// from the right condyle to the left one), s = `slide_direction` (unit, ⊥ a),
// D = `condyle_distance`. The yaw axis v = a × s is chosen so that, to first
// order, the left condyle (p + D/2 a) moves by s_L·s and the right one by
// s_R·s. θ = 0 is the rest pose (x = X).
//
// JawJacobian returns ∂x/∂θ analytically (3 × 3, column k = ∂x/∂θ_k):
//   ∂x/∂α   = R_yaw (a × R_open (X − p))
//   ∂x/∂s_L = ½ s + (1/D) v × (R_yaw R_open (X − p)),  ∂x/∂s_R = ½ s − (same).
// Pure functions; thread-safe.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>

namespace physeme::fem {

struct JawFrame {
  Eigen::Vector3d tmj_point{0.0, 0.0, 0.0};        // Midpoint between the condyles, m.
  Eigen::Vector3d tmj_axis{1.0, 0.0, 0.0};         // Unit, right → left condyle.
  Eigen::Vector3d slide_direction{0.0, 0.0, 1.0};  // Unit, ⊥ tmj_axis, forward.
  double condyle_distance = 0.1;                   // Distance between condyles, m.

  bool IsValid(std::string* why) const;
};

// Current position of a jaw-driven node with rest position `rest`.
Eigen::Vector3d JawPosition(const JawFrame& frame, const Eigen::Vector3d& theta,
                            const Eigen::Vector3d& rest);

// ∂x/∂θ (column k = derivative with respect to θ_k).
Eigen::Matrix3d JawJacobian(const JawFrame& frame, const Eigen::Vector3d& theta,
                            const Eigen::Vector3d& rest);

// The mandible's rigid motion for θ (model_from_rest): JawPosition(θ, p) =
// JawTransform(θ) · p for every p.
Eigen::Isometry3d JawTransform(const JawFrame& frame, const Eigen::Vector3d& theta);

}  // namespace physeme::fem
