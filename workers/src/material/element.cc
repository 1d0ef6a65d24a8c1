#include "physeme/material/element.h"

namespace physeme::material {
namespace {

// D (4 × 3): F = xᵀ D.
Eigen::Matrix<double, 4, 3> ShapeGradients(const Eigen::Matrix3d& dm_inverse) {
  Eigen::Matrix<double, 4, 3> d;
  d.bottomRows<3>() = dm_inverse;
  d.row(0) = -dm_inverse.colwise().sum();
  return d;
}

}  // namespace

Eigen::Matrix3d DeformationGradient(const TetNodes& x, const Eigen::Matrix3d& dm_inverse) {
  Eigen::Matrix3d ds;
  for (int c = 0; c < 3; ++c) ds.col(c) = (x.row(c + 1) - x.row(0)).transpose();
  return ds * dm_inverse;
}

Vector12d ElementForces(const Eigen::Matrix3d& stress, const Eigen::Matrix3d& dm_inverse,
                        double volume) {
  const Eigen::Matrix<double, 3, 4> g = -volume * stress * ShapeGradients(dm_inverse).transpose();
  Vector12d f;
  for (int n = 0; n < 4; ++n) f.segment<3>(3 * n) = g.col(n);
  return f;
}

Matrix12d ElementStiffness(const Matrix9d& hessian, const Eigen::Matrix3d& dm_inverse,
                           double volume) {
  // B is block-sparse (∂F_ij/∂x_ni = D(n, j)), so K's (i, k) component block
  // over the nodes is V · D H_ik Dᵀ with H_ik = H[(i, ·), (k, ·)] (3 × 3).
  const Eigen::Matrix<double, 4, 3> d = volume * ShapeGradients(dm_inverse);
  const Eigen::Matrix<double, 4, 3> d_unscaled = ShapeGradients(dm_inverse);
  Matrix12d k;
  for (int i = 0; i < 3; ++i) {
    for (int c = i; c < 3; ++c) {
      const Eigen::Matrix<double, 4, 4> block =
          d * hessian.block<3, 3>(3 * i, 3 * c) * d_unscaled.transpose();
      for (int n = 0; n < 4; ++n)
        for (int m = 0; m < 4; ++m) {
          k(3 * n + i, 3 * m + c) = block(n, m);
          k(3 * m + c, 3 * n + i) = block(n, m);
        }
    }
  }
  // Symmetrize away round-off of H.
  return 0.5 * (k + k.transpose());
}

}  // namespace physeme::material
