// Shared types of the material kernels (energy densities of one element).
//
// A kernel maps a deformation gradient F (3 × 3, dimensionless) to an energy
// density W(F) in J/m³ = Pa, the first Piola–Kirchhoff stress P = ∂W/∂F (Pa)
// and optionally its derivative dP/dF (Pa) as a 9 × 9 matrix acting on
// vec(F) with the ROW-MAJOR index convention k = 3·i + j for F_ij.
//
// "Projected" Hessians are the exact ones with negative eigenvalues clamped to
// zero (so every Newton system is SPD); `projection_changed` says whether the
// clamp did anything beyond round-off (an eigenvalue below −1e-10 × the
// largest magnitude). Kernels are pure functions: thread-safe.
#pragma once

#include <Eigen/Core>

namespace physeme::material {

using Matrix9d = Eigen::Matrix<double, 9, 9>;
using Vector9d = Eigen::Matrix<double, 9, 1>;

enum class HessianKind {
  kNone,       // Energy and stress only.
  kExact,      // dP/dF as is (may be indefinite).
  kProjected,  // dP/dF clamped to positive semi-definite.
};

struct KernelResult {
  double energy = 0.0;                          // W(F), Pa.
  Eigen::Matrix3d stress = Eigen::Matrix3d::Zero();  // P = ∂W/∂F, Pa.
  Matrix9d hessian = Matrix9d::Zero();          // dP/dF (if requested), Pa.
  bool projection_changed = false;              // kProjected only: clamp acted.
};

// Row-major vec of a 3 × 3 matrix: v(3i + j) = M(i, j).
inline Vector9d Vec(const Eigen::Matrix3d& m) {
  Vector9d v;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) v(3 * i + j) = m(i, j);
  return v;
}

// F = U diag(sigma) Vᵀ with U, V proper rotations (det +1). sigma is sorted by
// decreasing magnitude; when det F < 0 the last (smallest) entry is negative.
void SignedSvd(const Eigen::Matrix3d& f, Eigen::Matrix3d* u, Eigen::Vector3d* sigma,
               Eigen::Matrix3d* v);

}  // namespace physeme::material
