// Isotropic, quasi-incompressible, uncoupled Mooney–Rivlin tissue, robust to
// inverted elements (DESIGN §3 "Isotropic tissue", "Robust to inversion").
//
//   W(F) = μ10 (g₁(J) I1 − 3) + μ01 (g₂(J) I2 − 3) + κ/2 h(J),
//   I1 = tr C, I2 = ½((tr C)² − tr C²), C = FᵀF, J = det F,
//   g₁(J) = J^(−2/3), g₂(J) = J^(−4/3), h(J) = (ln J)²   for J ≥ J_min.
//
// Inversion: for J < J_min each of g₁, g₂, h is replaced by its second-order
// Taylor polynomial about J_min. I1, I2 and J are polynomials in F, so W is C²
// in F everywhere, including det F ≤ 0; the Taylor pieces keep decreasing as
// J falls (their vertices lie right of J_min), so an inverted or collapsed
// element gets a finite stress pushing J back up. This is used instead of
// Irving et al.'s clamp of the singular values F̂ because the clamp makes the
// stress non-conservative (no energy to line-search on, no exact Hessian to
// finite-difference); here the model stays the gradient of one energy.
//
// Stress: P = 2 W_I1 F + 2 W_I2 (I1 F − F C) + W_J cof F. The exact Hessian is
// assembled in F space. The projected Hessian is built in diagonal space
// (Teran et al. 2005): with the signed SVD F = U Σ Vᵀ, dP/dF is block
// diagonal in the rotated basis — a 3 × 3 block ∂²Ψ/∂σ² and, for each pair
// (i, j) with third index k, the 2 × 2 block [[a, b], [b, a]] on (F̂_ij, F̂_ji)
// with a = 2 W_I1 + 2 W_I2 σ_k², b = −2 W_I2 σ_i σ_j − W_J σ_k (no divisions,
// so repeated singular values are fine). Each block's eigenvalues are clamped
// at 0 and the result rotated back; this equals the exact Frobenius-nearest
// PSD projection of the 9 × 9 Hessian (and, where nothing is clamped, the
// exact Hessian up to round-off).
//
// Units: Pa for μ10, μ01, κ, W, P and dP/dF. Pure functions; thread-safe.
#pragma once

#include <string>

#include "physeme/material/kernel.h"

namespace physeme::material {

struct MooneyRivlinParams {
  // Shear coefficient of Ĩ1 − 3, Pa (ArtiSynth face: C10 = 2.5 kPa).
  double mu10 = 2500.0;
  // Coefficient of Ĩ2 − 3, Pa (ArtiSynth face: C20 = 1.175 kPa).
  double mu01 = 1175.0;
  // Bulk modulus of the volumetric term κ/2 (ln J)², Pa (ArtiSynth: 10·C10).
  double kappa = 25000.0;
  // Below this J the J-dependent factors are continued by their 2nd-order
  // Taylor polynomials (inversion robustness). In (0, 1).
  double j_min = 0.1;

  bool IsValid(std::string* why) const;
};

// W, P and (per `kind`) dP/dF at F. Never throws; F must be finite (callers
// validate positions).
KernelResult EvaluateMooneyRivlin(const MooneyRivlinParams& params, const Eigen::Matrix3d& f,
                                  HessianKind kind);

}  // namespace physeme::material
