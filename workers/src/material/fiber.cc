#include "physeme/material/fiber.h"

#include <algorithm>
#include <cmath>

namespace physeme::material {
namespace {

constexpr double kA04 = 0.4 - 25.0 / 18.0 * 0.064;     // A(0.4)
constexpr double kA06 = kA04 + 25.0 / 9.0 * 0.008;     // A(0.6) = A(∞)

}  // namespace

bool FiberParams::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (!(sigma_max >= 0.0 && std::isfinite(sigma_max))) return fail("sigma_max must be finite and ≥ 0");
  if (!(p1 >= 0.0 && std::isfinite(p1))) return fail("p1 must be finite and ≥ 0");
  if (!(p2 > 0.0 && p2 < 50.0)) return fail("p2 must be in (0, 50)");
  return true;
}

CurvePoint ActiveForceLength(double strain) {
  const double x = std::abs(strain);
  const double sign = strain < 0.0 ? -1.0 : 1.0;
  CurvePoint c;
  if (x < 0.4) {
    c.value = 1.0 - 25.0 / 6.0 * strain * strain;
    c.slope = -25.0 / 3.0 * strain;
    c.integral = strain - 25.0 / 18.0 * strain * strain * strain;
  } else if (x < 0.6) {
    const double r = 0.6 - x;
    c.value = 25.0 / 3.0 * r * r;
    c.slope = -50.0 / 3.0 * r * sign;
    c.integral = sign * (kA04 + 25.0 / 9.0 * (0.008 - r * r * r));
  } else {
    c.integral = sign * kA06;
  }
  return c;
}

CurvePoint PassiveForceLength(double strain, const FiberParams& p) {
  CurvePoint c;
  if (strain <= 0.0) return c;
  const double e = std::exp(p.p2 * std::min(strain, 0.4));
  const double v = p.p1 * (e - 1.0);
  const double s = p.p1 * p.p2 * e;
  const double integral = p.p1 * ((e - 1.0) / p.p2 - std::min(strain, 0.4));
  if (strain <= 0.4) return {v, s, integral};
  const double d = strain - 0.4;
  return {v + s * d, s, integral + v * d + 0.5 * s * d * d};
}

KernelResult EvaluateFiber(const FiberParams& params, const Eigen::Matrix3d& f,
                           const Eigen::Vector3d& d, double active_scale, double passive_scale,
                           HessianKind kind) {
  KernelResult out;
  const Eigen::Vector3d w = f * d;
  const double lambda = w.norm();
  const double strain = lambda - 1.0;
  const CurvePoint act = ActiveForceLength(strain);
  const CurvePoint pas = PassiveForceLength(strain, params);
  out.energy = params.sigma_max * (active_scale * act.integral + passive_scale * pas.integral);
  if (lambda <= 0.4) return out;  // Both curves are flat zero here.
  const double t = params.sigma_max * (active_scale * act.value + passive_scale * pas.value);
  const double dt = params.sigma_max * (active_scale * act.slope + passive_scale * pas.slope);
  out.stress = (t / lambda) * w * d.transpose();
  if (kind == HessianKind::kNone) return out;
  double tension = t, slope = dt;
  if (kind == HessianKind::kProjected) {
    const double tol = 1e-12 * params.sigma_max;
    out.projection_changed = t < -tol || dt < -tol;
    tension = std::max(t, 0.0);
    slope = std::max(dt, 0.0);
  }
  const double across = tension / lambda;
  const double along = (slope - across) / (lambda * lambda);
  const Vector9d wd = Vec(w * d.transpose());
  const Eigen::Matrix3d dd = d * d.transpose();
  out.hessian = along * wd * wd.transpose();
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      for (int l = 0; l < 3; ++l) out.hessian(3 * i + j, 3 * i + l) += across * dd(j, l);
  return out;
}

}  // namespace physeme::material
