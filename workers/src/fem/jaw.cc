#include "physeme/fem/jaw.h"

#include <Eigen/Geometry>
#include <cmath>

namespace physeme::fem {
namespace {

struct Rotations {
  Eigen::Matrix3d open, yaw;
  Eigen::Vector3d yaw_axis;
};

Rotations Rotate(const JawFrame& frame, const Eigen::Vector3d& theta) {
  Rotations r;
  r.yaw_axis = frame.tmj_axis.cross(frame.slide_direction);
  r.open = Eigen::AngleAxisd(theta(0), frame.tmj_axis).toRotationMatrix();
  r.yaw = Eigen::AngleAxisd((theta(1) - theta(2)) / frame.condyle_distance, r.yaw_axis)
              .toRotationMatrix();
  return r;
}

}  // namespace

bool JawFrame::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (!tmj_point.allFinite()) return fail("tmj_point must be finite");
  if (std::abs(tmj_axis.norm() - 1.0) > 1e-9) return fail("tmj_axis must be a unit vector");
  if (std::abs(slide_direction.norm() - 1.0) > 1e-9)
    return fail("slide_direction must be a unit vector");
  if (std::abs(tmj_axis.dot(slide_direction)) > 1e-9)
    return fail("slide_direction must be orthogonal to tmj_axis");
  if (!(condyle_distance > 0.0 && std::isfinite(condyle_distance)))
    return fail("condyle_distance must be positive");
  return true;
}

Eigen::Vector3d JawPosition(const JawFrame& frame, const Eigen::Vector3d& theta,
                            const Eigen::Vector3d& rest) {
  const Rotations r = Rotate(frame, theta);
  const Eigen::Vector3d t = 0.5 * (theta(1) + theta(2)) * frame.slide_direction;
  return frame.tmj_point + t + r.yaw * (r.open * (rest - frame.tmj_point));
}

Eigen::Matrix3d JawJacobian(const JawFrame& frame, const Eigen::Vector3d& theta,
                            const Eigen::Vector3d& rest) {
  const Rotations r = Rotate(frame, theta);
  const Eigen::Vector3d opened = r.open * (rest - frame.tmj_point);
  const Eigen::Vector3d yawed = r.yaw * opened;
  const Eigen::Vector3d twist = r.yaw_axis.cross(yawed) / frame.condyle_distance;
  Eigen::Matrix3d j;
  j.col(0) = r.yaw * frame.tmj_axis.cross(opened);
  j.col(1) = 0.5 * frame.slide_direction + twist;
  j.col(2) = 0.5 * frame.slide_direction - twist;
  return j;
}

Eigen::Isometry3d JawTransform(const JawFrame& frame, const Eigen::Vector3d& theta) {
  const Eigen::Vector3d origin = JawPosition(frame, theta, Eigen::Vector3d::Zero());
  Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
  for (int k = 0; k < 3; ++k)
    out.linear().col(k) = JawPosition(frame, theta, Eigen::Vector3d::Unit(k)) - origin;
  out.translation() = origin;
  return out;
}

}  // namespace physeme::fem
