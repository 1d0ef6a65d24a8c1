// Markers glued on the skin: positions m(x) and their exact Jacobian ∂m/∂x.
//
// A marker is embedded on one skin triangle (nodes i, j, k, counter-clockwise
// seen from outside) by barycentric weights b and a signed offset h along the
// triangle's current unit outward normal (marker thickness, or a marker that
// sits slightly off the skin):
//
//   m(x) = b₀ x_i + b₁ x_j + b₂ x_k + h · n̂(x),
//   n̂ = n / |n|,  n = (x_j − x_i) × (x_k − x_i).
//
// Its Jacobian depends on the three nodes only (a 3 × 9 block per marker):
//   ∂m/∂x_i = b₀ I + h P (∂n/∂x_i), ...,  P = (I − n̂ n̂ᵀ) / |n|,
//   ∂n/∂x_j = −[e₂]×,  ∂n/∂x_k = [e₁]×,  ∂n/∂x_i = [e₂]× − [e₁]×,
// with e₁ = x_j − x_i, e₂ = x_k − x_i and [v]× the cross-product matrix.
//
// Units: positions in metres, MarkerMatrix rows = markers (#markers × 3,
// row-major like mesh::NodeMatrix). Marker order is the embedding order, the
// same as the columns of an observed frame.
//
// MarkerSet::Create validates what a user file can get wrong (node indices,
// barycentrics, non-finite offsets) and throws std::invalid_argument naming
// the marker. Immutable afterwards; thread-safe to read.
//
// EmbedPoints is the registration step on a neutral frame (DESIGN §3 "Marker
// registration"): each point goes to its closest triangle. It assumes the
// points are already in the model frame; a rigid/similarity alignment of a
// captured cloud to the skin comes first (see head_pose.h for the rigid fit).
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "physeme/mesh/tet_mesh.h"

namespace physeme::markers {

// #markers × 3, metres, row-major. NaN rows mean "not seen" where a frame of
// observations is meant (see head_pose.h and inverse/shard_solver.h).
using MarkerMatrix = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

struct EmbeddedMarker {
  std::string name;                       // For messages; may be empty.
  Eigen::Vector3i nodes{0, 0, 0};         // Triangle's mesh node indices (outward CCW).
  Eigen::Vector3d barycentric{1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0};  // ≥ 0 (slack 1e-6), sum 1.
  double offset = 0.0;                    // Signed distance along the outward normal, m.
  bool rigid = false;                     // On bone-backed skin: used for the head pose.
};

// The 3 × 9 derivative of one marker w.r.t. its triangle's nodes (columns:
// x_i, y_i, z_i, x_j, ..., z_k).
using MarkerJacobianBlock = Eigen::Matrix<double, 3, 9>;

class MarkerSet {
 public:
  MarkerSet() = default;
  // Throws std::invalid_argument (see top). `num_nodes` bounds the indices.
  static MarkerSet Create(std::vector<EmbeddedMarker> markers, int num_nodes);

  int size() const { return static_cast<int>(markers_.size()); }
  const EmbeddedMarker& marker(int i) const { return markers_[i]; }
  const std::vector<EmbeddedMarker>& markers() const { return markers_; }
  // Indices of the rigid markers, ascending.
  const std::vector<int>& rigid_indices() const { return rigid_; }

  // m(x) for every marker. x: #nodes × 3. Throws std::invalid_argument if x
  // has the wrong size; a collapsed triangle (|n| = 0) makes its row NaN.
  MarkerMatrix Positions(const mesh::NodeMatrix& x) const;

  // ∂mᵢ/∂x at x for marker i (see top).
  MarkerJacobianBlock Jacobian(const mesh::NodeMatrix& x, int i) const;

  // (∂m/∂x) · dx_dq for a dense node-major derivative dx_dq (#nodes·3 × k,
  // e.g. solve::Sensitivities::dx_da): returns #markers·3 × k, rows marker-major
  // (3i + c). Only the rows of each marker's 3 nodes are read.
  Eigen::MatrixXd ChainRule(const mesh::NodeMatrix& x, const Eigen::MatrixXd& dx_dq) const;

 private:
  std::vector<EmbeddedMarker> markers_;
  std::vector<int> rigid_;
  int num_nodes_ = 0;
};

struct EmbeddingSummary {
  double max_tangential_distance = 0.0;  // Largest distance of a point from its
                                         // triangle's normal line through the foot, m
                                         // (0 when every foot is inside its triangle).
  double max_offset = 0.0;               // Largest |offset|, m.
};

// Embeds each row of `points` (#points × 3, m) on its closest triangle of
// `triangles` (node indices into x, outward CCW) at configuration x (usually
// the rest positions): barycentrics of the closest point, offset = signed
// distance along that triangle's normal. Brute force, O(#points · #triangles).
// `rigid` (empty or #points) flags the rigid markers. Throws
// std::invalid_argument on empty triangles, bad indices or non-finite points.
std::vector<EmbeddedMarker> EmbedPoints(const mesh::NodeMatrix& x,
                                        const mesh::TriangleMatrix& triangles,
                                        const MarkerMatrix& points,
                                        const std::vector<bool>& rigid = {},
                                        EmbeddingSummary* summary = nullptr);

}  // namespace physeme::markers
