// Muscle fibers along a rest-frame unit direction d (DESIGN §3 "Muscle fibers").
//
//   λ = |F d|, ε = λ − 1,  T(λ, a) = σmax (a f_act(ε) + f_pas(ε))   [Pa]
//   f_act(ε) = 1 − (25/6) ε²            |ε| < 0.4
//            = (25/3)(0.6 − |ε|)²      0.4 ≤ |ε| < 0.6,   0 beyond (C¹)
//   f_pas(ε) = p1 (e^(p2 ε) − 1)       0 < ε ≤ 0.4, continued linearly (C¹)
//            = 0                        ε ≤ 0
//
// The energy density is W = σmax (a A(ε) + Pas(ε)) with A, Pas the closed-form
// antiderivatives from ε = 0, so P = ∂W/∂F = (T/λ) (F d) dᵀ exactly and the
// model is conservative. Note f_pas has a slope jump at ε = 0, so W is only C¹
// there (its Hessian jumps); everywhere else it is C².
// dP/dF = (T/λ)(I ⊗ d dᵀ) + ((T' − T/λ)/λ²) vec(w dᵀ) vec(w dᵀ)ᵀ, w = F d; its
// eigenvalues are T/λ (twice, across the fiber), T' (along w) and 0, so the
// projection clamps T and T' at 0.
//
// Activation enters linearly; `active_scale` and `passive_scale` weight the
// two parts, so (a, 1) is the full fiber and (1, 0) is the unit-activation
// part whose force is gᵢ. For λ ≤ 0.4 both curves vanish: zero stress, no
// division by λ. Pure functions; thread-safe.
#pragma once

#include <string>

#include "physeme/material/kernel.h"

namespace physeme::material {

struct FiberParams {
  // Peak isometric stress σmax, Pa.
  double sigma_max = 3.0e5;
  // Passive curve scale p1 (dimensionless, times σmax).
  double p1 = 0.05;
  // Passive curve exponent p2.
  double p2 = 6.6;

  bool IsValid(std::string* why) const;
};

// A scalar curve's value, slope d/dε and integral ∫₀^ε.
struct CurvePoint {
  double value = 0.0;
  double slope = 0.0;
  double integral = 0.0;
};

CurvePoint ActiveForceLength(double strain);
CurvePoint PassiveForceLength(double strain, const FiberParams& params);

// Fiber energy density, stress and Hessian (per `kind`) of a fiber along unit
// rest direction `d` (|d| = 1, caller guarantees).
KernelResult EvaluateFiber(const FiberParams& params, const Eigen::Matrix3d& f,
                           const Eigen::Vector3d& d, double active_scale, double passive_scale,
                           HessianKind kind);

}  // namespace physeme::material
