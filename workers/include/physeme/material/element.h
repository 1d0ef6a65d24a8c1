// From a material kernel's P and dP/dF to one linear tet's nodal forces and
// stiffness.
//
// Nodes: x is 4 × 3 (row n = current position of the tet's node n, metres).
// F = Ds Dm⁻¹ = xᵀ D with D (4 × 3) = [−1ᵀDm⁻¹; Dm⁻¹]. The element energy is
// V·W(F) (V = rest volume, m³). 12-vectors are node-major (3n + i).
//   forces     f = −∂(V W)/∂x       (N)
//   stiffness  K = ∂²(V W)/∂x²       (N/m), = V Bᵀ (dP/dF) B with B = ∂vec F/∂x.
// Pure functions; thread-safe.
#pragma once

#include <Eigen/Core>

#include "physeme/material/kernel.h"

namespace physeme::material {

using Vector12d = Eigen::Matrix<double, 12, 1>;
using Matrix12d = Eigen::Matrix<double, 12, 12>;
using TetNodes = Eigen::Matrix<double, 4, 3, Eigen::RowMajor>;

Eigen::Matrix3d DeformationGradient(const TetNodes& x, const Eigen::Matrix3d& dm_inverse);

// f = −V P Dᵀ, node-major.
Vector12d ElementForces(const Eigen::Matrix3d& stress, const Eigen::Matrix3d& dm_inverse,
                        double volume);

// K = V Bᵀ H B.
Matrix12d ElementStiffness(const Matrix9d& hessian, const Eigen::Matrix3d& dm_inverse,
                           double volume);

}  // namespace physeme::material
