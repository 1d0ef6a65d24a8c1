#include "physeme/fem/sliding.h"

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
  return true;
}

SlidingNodeTerm SlidingTerm(const SlidingSupport& support, int i, const Eigen::Vector3d& x_i,
                            const Eigen::Vector3d& rest_i, const Eigen::Isometry3d& jaw_pose) {
  const bool jaw = support.on_jaw[i] != 0;
  const Eigen::Vector3d n0 = support.normals.row(i).transpose();
  const Eigen::Vector3d n = jaw ? Eigen::Vector3d(jaw_pose.linear() * n0) : n0;
  const Eigen::Vector3d p = jaw ? Eigen::Vector3d(jaw_pose * rest_i) : rest_i;
  const double k = support.stiffness * support.areas(i);
  const double gap = n.dot(x_i - p);
  SlidingNodeTerm term;
  term.energy = 0.5 * k * gap * gap;
  term.force = -k * gap * n;
  term.hessian = k * n * n.transpose();
  return term;
}

Eigen::Matrix3d SlidingJawForceSensitivity(const SlidingSupport& support, int i,
                                           const Eigen::Vector3d& x_i,
                                           const Eigen::Vector3d& rest_i, const JawFrame& jaw,
                                           const Eigen::Vector3d& theta,
                                           const Eigen::Isometry3d& jaw_pose) {
  if (support.on_jaw[i] == 0) return Eigen::Matrix3d::Zero();
  const Eigen::Vector3d n0 = support.normals.row(i).transpose();
  const Eigen::Vector3d n = jaw_pose.linear() * n0;
  const Eigen::Vector3d d = x_i - jaw_pose * rest_i;
  const double k = support.stiffness * support.areas(i);
  const double gap = n.dot(d);
  // The plane point moves as a jaw point; the normal as the difference of two
  // (the pose is affine): ṗ = J(X), ṅ = J(X + n0) − J(X).
  const Eigen::Matrix3d p_dot = JawJacobian(jaw, theta, rest_i);
  const Eigen::Matrix3d n_dot = JawJacobian(jaw, theta, rest_i + n0) - p_dot;
  Eigen::Matrix3d out;
  for (int c = 0; c < 3; ++c) {
    const double gap_dot = n_dot.col(c).dot(d) - n.dot(p_dot.col(c));
    out.col(c) = -k * (gap_dot * n + gap * n_dot.col(c));
  }
  return out;
}

}  // namespace physeme::fem
