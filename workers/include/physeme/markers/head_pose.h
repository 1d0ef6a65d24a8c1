// Rigid head motion per capture frame from the rigid markers (forehead, nose
// bridge, temples), and the map of a frame's markers into the model frame
// (DESIGN §3 "Inverse activation, per frame").
//
// EstimateHeadPose finds the proper rotation R (det R = +1) and translation t
// minimizing Σ_visible |R pᵢ + t − oᵢ|², with pᵢ the reference positions of
// the rigid markers in the model frame (the neutral frame) and oᵢ their
// observed positions in the capture frame (Kabsch/Umeyama by SVD,
// Eigen::umeyama without scaling). Rows with a NaN (missing markers) are
// skipped; fewer than `min_markers` visible rows, or visible rows that are
// (nearly) collinear, give a status instead of a pose — never an exception.
// The pose is capture_from_model: o ≈ R p + t.
//
// ToModelFrame maps observed markers back: p = Rᵀ (o − t); NaN rows stay NaN.
//
// Units: metres. Pure functions; thread-safe.
#pragma once

#include <Eigen/Core>
#include <string>

#include "physeme/markers/embedding.h"

namespace physeme::markers {

struct RigidTransform {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();  // Proper rotation.
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();    // Metres.

  // Homogeneous 4 × 4 [R t; 0 1].
  Eigen::Matrix4d ToMatrix() const;
  // R p + t.
  Eigen::Vector3d Apply(const Eigen::Vector3d& p) const { return rotation * p + translation; }
};

struct HeadPoseOptions {
  // Visible rigid markers needed (≥ 3).
  int min_markers = 3;
  // The visible reference points are degenerate (collinear) when the second
  // singular value of their centred cloud is below this × the first.
  double collinear_ratio = 1e-6;

  bool IsValid(std::string* why) const;
};

enum class HeadPoseStatus {
  kOk,
  kInsufficientMarkers,  // Fewer than min_markers visible.
  kDegenerate,           // Visible markers (nearly) collinear.
};

const char* HeadPoseStatusName(HeadPoseStatus status);

struct HeadPose {
  HeadPoseStatus status = HeadPoseStatus::kInsufficientMarkers;
  RigidTransform capture_from_model;  // Identity unless status == kOk.
  int markers_used = 0;
  double rms_residual = 0.0;  // RMS over used markers of |R p + t − o|, m.
};

// reference: k × 3 rigid-marker positions in the model frame (finite);
// observed: k × 3 in the capture frame, NaN rows = missing. Throws
// std::invalid_argument if the sizes differ, the reference is not finite, or
// an observed row holds ±inf; otherwise the outcome is in the status.
HeadPose EstimateHeadPose(const MarkerMatrix& reference, const MarkerMatrix& observed,
                          const HeadPoseOptions& options = {});

// Rᵀ (o − t) per row; NaN rows stay NaN.
MarkerMatrix ToModelFrame(const RigidTransform& capture_from_model, const MarkerMatrix& observed);

}  // namespace physeme::markers
