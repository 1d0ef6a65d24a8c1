#include "physeme/markers/head_pose.h"

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>
#include <stdexcept>

namespace physeme::markers {

Eigen::Matrix4d RigidTransform::ToMatrix() const {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() = rotation;
  m.topRightCorner<3, 1>() = translation;
  return m;
}

bool HeadPoseOptions::IsValid(std::string* why) const {
  if (min_markers < 3) {
    if (why) *why = "min_markers must be ≥ 3";
    return false;
  }
  if (!(collinear_ratio >= 0.0 && collinear_ratio < 1.0)) {
    if (why) *why = "collinear_ratio must be in [0, 1)";
    return false;
  }
  return true;
}

const char* HeadPoseStatusName(HeadPoseStatus status) {
  switch (status) {
    case HeadPoseStatus::kOk: return "ok";
    case HeadPoseStatus::kInsufficientMarkers: return "insufficient_markers";
    case HeadPoseStatus::kDegenerate: return "degenerate";
  }
  return "unknown";
}

HeadPose EstimateHeadPose(const MarkerMatrix& reference, const MarkerMatrix& observed,
                          const HeadPoseOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw std::invalid_argument("HeadPoseOptions: " + why);
  if (reference.rows() != observed.rows())
    throw std::invalid_argument("EstimateHeadPose: " + std::to_string(observed.rows()) +
                                " observed rigid markers, " + std::to_string(reference.rows()) +
                                " reference ones");
  if (!reference.allFinite())
    throw std::invalid_argument("EstimateHeadPose: reference positions must be finite");
  HeadPose pose;
  std::vector<int> used;
  for (Eigen::Index i = 0; i < observed.rows(); ++i) {
    if (observed.row(i).array().isInf().any())
      throw std::invalid_argument("EstimateHeadPose: observed rigid marker " + std::to_string(i) +
                                  " is infinite");
    if (observed.row(i).allFinite()) used.push_back(static_cast<int>(i));
  }
  pose.markers_used = static_cast<int>(used.size());
  if (pose.markers_used < options.min_markers) {
    pose.status = HeadPoseStatus::kInsufficientMarkers;
    return pose;
  }
  Eigen::Matrix3Xd src(3, used.size()), dst(3, used.size());
  for (size_t k = 0; k < used.size(); ++k) {
    src.col(k) = reference.row(used[k]).transpose();
    dst.col(k) = observed.row(used[k]).transpose();
  }
  const Eigen::Matrix3Xd centred = src.colwise() - src.rowwise().mean();
  const Eigen::Vector3d sv = Eigen::JacobiSVD<Eigen::Matrix3Xd>(centred).singularValues();
  if (!(sv(1) > options.collinear_ratio * sv(0)) || sv(0) == 0.0) {
    pose.status = HeadPoseStatus::kDegenerate;
    return pose;
  }
  // umeyama returns the least-squares proper rotation (it corrects a reflection).
  const Eigen::Matrix4d t = Eigen::umeyama(src, dst, /*with_scaling=*/false);
  pose.capture_from_model.rotation = t.topLeftCorner<3, 3>();
  pose.capture_from_model.translation = t.topRightCorner<3, 1>();
  const Eigen::Matrix3Xd fitted =
      (pose.capture_from_model.rotation * src).colwise() + pose.capture_from_model.translation;
  pose.rms_residual = std::sqrt((fitted - dst).colwise().squaredNorm().mean());
  pose.status = HeadPoseStatus::kOk;
  return pose;
}

MarkerMatrix ToModelFrame(const RigidTransform& capture_from_model, const MarkerMatrix& observed) {
  MarkerMatrix out(observed.rows(), 3);
  const Eigen::Matrix3d rt = capture_from_model.rotation.transpose();
  for (Eigen::Index i = 0; i < observed.rows(); ++i)
    out.row(i) = (rt * (observed.row(i).transpose() - capture_from_model.translation)).transpose();
  return out;
}

}  // namespace physeme::markers
