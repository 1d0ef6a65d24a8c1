#include "physeme/fem/sliding.h"

#include <Eigen/Eigenvalues>
#include <array>
#include <cmath>
#include <string>

namespace physeme::fem {

bool SlidingSupport::IsValid(int num_nodes, std::string* why) const {
  auto fail = [&](const std::string& m) {
    if (why) *why = m;
    return false;
  };
  const size_t n = nodes.size();
  if (static_cast<size_t>(normals.rows()) != n || static_cast<size_t>(areas.size()) != n ||
      on_jaw.size() != n)
    return fail("sliding support: " + std::to_string(n) +
                " nodes need as many normals, areas and on_jaw flags");
  if (!(stiffness > 0.0) || !std::isfinite(stiffness))
    return fail("sliding support: the stiffness must be positive and finite");
  for (size_t i = 0; i < n; ++i) {
    const std::string which = "sliding node " + std::to_string(i);
    if (nodes[i] < 0 || nodes[i] >= num_nodes) return fail(which + " is out of range");
    if (i > 0 && nodes[i] <= nodes[i - 1]) return fail("sliding nodes must be sorted and unique");
    if (!normals.row(i).allFinite() || std::abs(normals.row(i).norm() - 1.0) > 1e-6)
      return fail(which + ": the normal is not a unit vector");
    if (!(areas(i) > 0.0) || !std::isfinite(areas(i)))
      return fail(which + ": the area must be positive and finite");
  }
  if (!lift_off.empty() && lift_off.size() != n)
    return fail("sliding support: " + std::to_string(n) + " nodes need as many lift-off flags (or none)");
  if (!curvatures.empty()) {
    if (curvatures.size() != n)
      return fail("sliding support: " + std::to_string(n) + " nodes need as many curvatures (or none)");
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Matrix3d& s = curvatures[i];
      const double scale = 1.0 + s.norm();
      const std::string which = "sliding node " + std::to_string(i);
      if (!s.allFinite() || (s - s.transpose()).norm() > 1e-9 * scale)
        return fail(which + ": the curvature is not a finite symmetric tensor");
      if ((s * normals.row(i).transpose()).norm() > 1e-6 * scale)
        return fail(which + ": the curvature bends along the normal (S n must be 0)");
    }
  }
  return true;
}

namespace {

// One node's support in the model frame at a pose of its bone.
struct PlacedSupport {
  Eigen::Vector3d normal;     // n = R n0.
  Eigen::Matrix3d curvature;  // S_w = R S Rᵀ.
  Eigen::Vector3d offset;     // d = x − T(X).
  double gap = 0.0;           // φ = n·d + ½ dᵀ S_w d.
  Eigen::Vector3d gradient;   // ∇φ = n + S_w d.
};

PlacedSupport Place(const SlidingSupport& support, int i, const Eigen::Vector3d& x_i,
                    const Eigen::Vector3d& rest_i, const Eigen::Isometry3d& pose) {
  const Eigen::Matrix3d rotation = pose.linear();
  PlacedSupport out;
  out.normal = rotation * support.normals.row(i).transpose();
  out.curvature = support.curvatures.empty()
                      ? Eigen::Matrix3d::Zero()
                      : Eigen::Matrix3d(rotation * support.curvatures[i] * rotation.transpose());
  out.offset = x_i - pose * rest_i;
  out.gap = out.normal.dot(out.offset) + 0.5 * out.offset.dot(out.curvature * out.offset);
  out.gradient = out.normal + out.curvature * out.offset;
  return out;
}

// A one-sided support off its bone (φ < 0: the node is on the flesh's side).
bool LiftedOff(const SlidingSupport& support, int i, double gap) {
  return gap < 0.0 && !support.lift_off.empty() && support.lift_off[i] != 0;
}

}  // namespace

SlidingNodeTerm SlidingTerm(const SlidingSupport& support, int i, const Eigen::Vector3d& x_i,
                            const Eigen::Vector3d& rest_i, const Eigen::Isometry3d& jaw_pose,
                            bool projected) {
  const bool jaw = support.on_jaw[i] != 0;
  const PlacedSupport s =
      Place(support, i, x_i, rest_i, jaw ? jaw_pose : Eigen::Isometry3d::Identity());
  const double k = support.stiffness * support.areas(i);
  SlidingNodeTerm term;
  if (LiftedOff(support, i, s.gap)) return term;
  term.energy = 0.5 * k * s.gap * s.gap;
  term.force = -k * s.gap * s.gradient;
  term.hessian = k * (s.gradient * s.gradient.transpose() + s.gap * s.curvature);
  if (projected && s.gap != 0.0 && !support.curvatures.empty()) {
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen(term.hessian);
    if (eigen.eigenvalues()(0) < 0.0)
      term.hessian = eigen.eigenvectors() * eigen.eigenvalues().cwiseMax(0.0).asDiagonal() *
                     eigen.eigenvectors().transpose();
  }
  return term;
}

Eigen::Matrix3d SlidingJawForceSensitivity(const SlidingSupport& support, int i,
                                           const Eigen::Vector3d& x_i,
                                           const Eigen::Vector3d& rest_i, const JawFrame& jaw,
                                           const Eigen::Vector3d& theta,
                                           const Eigen::Isometry3d& jaw_pose) {
  if (support.on_jaw[i] == 0) return Eigen::Matrix3d::Zero();
  const PlacedSupport s = Place(support, i, x_i, rest_i, jaw_pose);
  if (LiftedOff(support, i, s.gap)) return Eigen::Matrix3d::Zero();
  const double k = support.stiffness * support.areas(i);
  const Eigen::Vector3d n0 = support.normals.row(i).transpose();
  // The support point moves as a jaw point, and the rotation's derivative
  // applied to a vector v is the difference of two (the pose is affine):
  // ṗ = J(X), Ṙ v = J(X + v) − J(X).
  const Eigen::Matrix3d p_dot = JawJacobian(jaw, theta, rest_i);
  std::array<Eigen::Matrix3d, 3> axis_dot;  // Columns j: J(X + e_j) − J(X).
  for (int j = 0; j < 3; ++j)
    axis_dot[j] = JawJacobian(jaw, theta, rest_i + Eigen::Vector3d::Unit(j)) - p_dot;
  Eigen::Matrix3d out;
  for (int c = 0; c < 3; ++c) {
    Eigen::Matrix3d rotation_dot;  // ∂R/∂θ_c.
    for (int j = 0; j < 3; ++j) rotation_dot.col(j) = axis_dot[j].col(c);
    const Eigen::Vector3d normal_dot = rotation_dot * n0;
    Eigen::Matrix3d curvature_dot = Eigen::Matrix3d::Zero();
    if (!support.curvatures.empty()) {
      const Eigen::Matrix3d half =
          rotation_dot * support.curvatures[i] * jaw_pose.linear().transpose();
      curvature_dot = half + half.transpose();
    }
    const Eigen::Vector3d offset_dot = -p_dot.col(c);
    const double gap_dot = normal_dot.dot(s.offset) + s.gradient.dot(offset_dot) +
                           0.5 * s.offset.dot(curvature_dot * s.offset);
    const Eigen::Vector3d gradient_dot =
        normal_dot + curvature_dot * s.offset + s.curvature * offset_dot;
    out.col(c) = -k * (gap_dot * s.gradient + s.gap * gradient_dot);
  }
  return out;
}

}  // namespace physeme::fem
