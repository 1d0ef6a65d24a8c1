#include "physeme/material/mooney_rivlin.h"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>

namespace physeme::material {
namespace {

// A scalar function of J with its first two derivatives.
struct JFactor {
  double v, d1, d2;
};

// J^p above j_min, its 2nd-order Taylor polynomial about j_min below.
JFactor PowerFactor(double j, double p, double j_min) {
  const double at = j >= j_min ? j : j_min;
  const double v = std::pow(at, p);
  const double d1 = p * v / at;
  const double d2 = p * (p - 1.0) * v / (at * at);
  if (j >= j_min) return {v, d1, d2};
  const double dj = j - j_min;
  return {v + d1 * dj + 0.5 * d2 * dj * dj, d1 + d2 * dj, d2};
}

// (ln J)² above j_min, its 2nd-order Taylor polynomial about j_min below.
JFactor LogSquaredFactor(double j, double j_min) {
  const double at = j >= j_min ? j : j_min;
  const double l = std::log(at);
  const double v = l * l;
  const double d1 = 2.0 * l / at;
  const double d2 = (2.0 - 2.0 * l) / (at * at);
  if (j >= j_min) return {v, d1, d2};
  const double dj = j - j_min;
  return {v + d1 * dj + 0.5 * d2 * dj * dj, d1 + d2 * dj, d2};
}

// Derivatives of W = f(I1, I2, J); f is linear in I1 and I2.
struct InvariantDerivatives {
  double w, w1, w2, wj, w1j, w2j, wjj;
};

InvariantDerivatives Derivatives(const MooneyRivlinParams& p, double i1, double i2, double j) {
  const JFactor g1 = PowerFactor(j, -2.0 / 3.0, p.j_min);
  const JFactor g2 = PowerFactor(j, -4.0 / 3.0, p.j_min);
  const JFactor h = LogSquaredFactor(j, p.j_min);
  InvariantDerivatives d;
  d.w = p.mu10 * (g1.v * i1 - 3.0) + p.mu01 * (g2.v * i2 - 3.0) + 0.5 * p.kappa * h.v;
  d.w1 = p.mu10 * g1.v;
  d.w2 = p.mu01 * g2.v;
  d.wj = p.mu10 * g1.d1 * i1 + p.mu01 * g2.d1 * i2 + 0.5 * p.kappa * h.d1;
  d.w1j = p.mu10 * g1.d1;
  d.w2j = p.mu01 * g2.d1;
  d.wjj = p.mu10 * g1.d2 * i1 + p.mu01 * g2.d2 * i2 + 0.5 * p.kappa * h.d2;
  return d;
}

Eigen::Matrix3d Cofactor(const Eigen::Matrix3d& f) {
  Eigen::Matrix3d c;
  c.row(0) = f.row(1).cross(f.row(2));
  c.row(1) = f.row(2).cross(f.row(0));
  c.row(2) = f.row(0).cross(f.row(1));
  return c;
}

// Levi-Civita symbol.
int Epsilon(int i, int j, int k) {
  return (i - j) * (j - k) * (k - i) / 2;
}

Matrix9d ExactHessian(const Eigen::Matrix3d& f, double i1, const InvariantDerivatives& d,
                      const Eigen::Matrix3d& cof) {
  const Eigen::Matrix3d c = f.transpose() * f;
  const Eigen::Matrix3d b = f * f.transpose();
  const Vector9d vc = Vec(cof);
  const Vector9d vg1 = Vec(2.0 * f);
  const Vector9d vg2 = Vec(2.0 * (i1 * f - f * c));
  Matrix9d h = d.wjj * vc * vc.transpose() + d.w1j * (vg1 * vc.transpose() + vc * vg1.transpose()) +
               d.w2j * (vg2 * vc.transpose() + vc * vg2.transpose());
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 3; ++k)
        for (int l = 0; l < 3; ++l) {
          const double dik = i == k ? 1.0 : 0.0;
          const double djl = j == l ? 1.0 : 0.0;
          const double d2i2 = 2.0 * (2.0 * f(k, l) * f(i, j) + i1 * dik * djl - dik * c(l, j) -
                                     f(i, l) * f(k, j) - b(i, k) * djl);
          double d2j = 0.0;
          if (i != k && j != l) {
            const int m = 3 - i - k, n = 3 - j - l;
            d2j = Epsilon(i, k, m) * Epsilon(j, l, n) * f(m, n);
          }
          h(3 * i + j, 3 * k + l) += 2.0 * d.w1 * dik * djl + d.w2 * d2i2 + d.wj * d2j;
        }
  return h;
}

}  // namespace

// GCC 12 flags Eigen's fixed-size JacobiSVD internals as maybe-uninitialized
// (a known false positive); keep the build warning-free.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
void SignedSvd(const Eigen::Matrix3d& f, Eigen::Matrix3d* u, Eigen::Vector3d* sigma,
               Eigen::Matrix3d* v) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(f, Eigen::ComputeFullU | Eigen::ComputeFullV);
  *u = svd.matrixU();
  *v = svd.matrixV();
  *sigma = svd.singularValues();
  if (u->determinant() < 0.0) {
    u->col(2) *= -1.0;
    (*sigma)(2) *= -1.0;
  }
  if (v->determinant() < 0.0) {
    v->col(2) *= -1.0;
    (*sigma)(2) *= -1.0;
  }
}
#pragma GCC diagnostic pop

bool MooneyRivlinParams::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (!(mu10 >= 0.0 && std::isfinite(mu10))) return fail("mu10 must be finite and ≥ 0");
  if (!(mu01 >= 0.0 && std::isfinite(mu01))) return fail("mu01 must be finite and ≥ 0");
  if (!(kappa > 0.0 && std::isfinite(kappa))) return fail("kappa must be finite and > 0");
  if (!(mu10 + mu01 > 0.0)) return fail("mu10 + mu01 must be > 0");
  if (!(j_min > 0.0 && j_min < 1.0)) return fail("j_min must be in (0, 1)");
  return true;
}

KernelResult EvaluateMooneyRivlin(const MooneyRivlinParams& params, const Eigen::Matrix3d& f,
                                  HessianKind kind) {
  KernelResult out;
  const Eigen::Matrix3d c = f.transpose() * f;
  const double i1 = c.trace();
  const double i2 = 0.5 * (i1 * i1 - c.squaredNorm());
  const double j = f.determinant();
  const InvariantDerivatives d = Derivatives(params, i1, i2, j);
  const Eigen::Matrix3d cof = Cofactor(f);
  out.energy = d.w;
  out.stress = 2.0 * d.w1 * f + 2.0 * d.w2 * (i1 * f - f * c) + d.wj * cof;
  if (kind == HessianKind::kNone) return out;
  if (kind == HessianKind::kExact) {
    out.hessian = ExactHessian(f, i1, d, cof);
    return out;
  }

  // Diagonal space (Teran et al. 2005).
  Eigen::Matrix3d u, v;
  Eigen::Vector3d s;
  SignedSvd(f, &u, &s, &v);
  Eigen::Vector3d di1, di2, dj;
  for (int a = 0; a < 3; ++a) {
    const int b = (a + 1) % 3, e = (a + 2) % 3;
    di1(a) = 2.0 * s(a);
    di2(a) = 2.0 * s(a) * (s(b) * s(b) + s(e) * s(e));
    dj(a) = s(b) * s(e);
  }
  Eigen::Matrix3d h3 = d.wjj * dj * dj.transpose() +
                       d.w1j * (di1 * dj.transpose() + dj * di1.transpose()) +
                       d.w2j * (di2 * dj.transpose() + dj * di2.transpose());
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) {
      if (a == b) {
        const int p = (a + 1) % 3, q = (a + 2) % 3;
        h3(a, a) += 2.0 * d.w1 + d.w2 * 2.0 * (s(p) * s(p) + s(q) * s(q));
      } else {
        const int k = 3 - a - b;
        h3(a, b) += d.w2 * 4.0 * s(a) * s(b) + d.wj * s(k);
      }
    }
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(h3);
  double lambdas[9];
  for (int r = 0; r < 3; ++r) lambdas[r] = eig.eigenvalues()(r);
  const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
  for (int p = 0; p < 3; ++p) {
    const int i = pairs[p][0], jj = pairs[p][1], k = 3 - i - jj;
    const double a = 2.0 * d.w1 + 2.0 * d.w2 * s(k) * s(k);
    const double b = -2.0 * d.w2 * s(i) * s(jj) - d.wj * s(k);
    lambdas[3 + 2 * p] = a + b;  // (F̂_ij + F̂_ji)/√2
    lambdas[4 + 2 * p] = a - b;  // (F̂_ij − F̂_ji)/√2
  }
  double largest = 0.0;
  for (double l : lambdas) largest = std::max(largest, std::abs(l));
  for (double l : lambdas) out.projection_changed |= l < -1e-10 * largest;
  // H = Q diag(max(λ, 0)) Qᵀ, the columns of Q being vec(U Ê Vᵀ) for the
  // unit eigenmatrices Ê of the diagonal-space blocks. Without clamping this
  // is the exact Hessian (the blocks diagonalize it exactly).
  Matrix9d q;
  for (int r = 0; r < 3; ++r)
    q.col(r) = Vec(u * eig.eigenvectors().col(r).asDiagonal() * v.transpose());
  for (int p = 0; p < 3; ++p) {
    const int i = pairs[p][0], jj = pairs[p][1];
    const Eigen::Matrix3d uv = u.col(i) * v.col(jj).transpose();
    const Eigen::Matrix3d vu = u.col(jj) * v.col(i).transpose();
    q.col(3 + 2 * p) = Vec((uv + vu) * M_SQRT1_2);
    q.col(4 + 2 * p) = Vec((uv - vu) * M_SQRT1_2);
  }
  Vector9d clamped;
  for (int r = 0; r < 9; ++r) clamped(r) = std::max(lambdas[r], 0.0);
  const Matrix9d q_scaled = q * clamped.asDiagonal();
  out.hessian.noalias() = q_scaled.lazyProduct(q.transpose());  // no GEMM overhead at 9 × 9
  return out;
}

}  // namespace physeme::material
