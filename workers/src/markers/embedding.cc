#include "physeme/markers/embedding.h"

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace physeme::markers {
namespace {

Eigen::Matrix3d Cross(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return m;
}

std::string Label(const EmbeddedMarker& m, size_t i) {
  return "marker " + std::to_string(i) + (m.name.empty() ? "" : " ('" + m.name + "')");
}

// Closest point on triangle (a, b, c) to p, as barycentric weights (Ericson,
// Real-Time Collision Detection §5.1.5).
Eigen::Vector3d ClosestBarycentric(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                   const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return {1, 0, 0};
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return {0, 1, 0};
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double v = d1 / (d1 - d3);
    return {1 - v, v, 0};
  }
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return {0, 0, 1};
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double w = d2 / (d2 - d6);
    return {1 - w, 0, w};
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return {0, 1 - w, w};
  }
  const double denom = 1.0 / (va + vb + vc);
  const double v = vb * denom, w = vc * denom;
  return {1 - v - w, v, w};
}

}  // namespace

MarkerSet MarkerSet::Create(std::vector<EmbeddedMarker> markers, int num_nodes) {
  if (num_nodes <= 0) throw std::invalid_argument("MarkerSet: the mesh has no nodes");
  MarkerSet set;
  for (size_t i = 0; i < markers.size(); ++i) {
    const EmbeddedMarker& m = markers[i];
    for (int k = 0; k < 3; ++k) {
      if (m.nodes(k) < 0 || m.nodes(k) >= num_nodes)
        throw std::invalid_argument(Label(m, i) + ": node " + std::to_string(m.nodes(k)) +
                                    " is out of range (" + std::to_string(num_nodes) + " nodes)");
    }
    if (m.nodes(0) == m.nodes(1) || m.nodes(1) == m.nodes(2) || m.nodes(0) == m.nodes(2))
      throw std::invalid_argument(Label(m, i) + ": its triangle repeats a node");
    if (!m.barycentric.allFinite() || (m.barycentric.array() < -1e-6).any() ||
        std::abs(m.barycentric.sum() - 1.0) > 1e-6)
      throw std::invalid_argument(Label(m, i) +
                                  ": barycentric weights must be ≥ 0 and sum to 1");
    if (!std::isfinite(m.offset))
      throw std::invalid_argument(Label(m, i) + ": offset is not finite");
    if (m.rigid) set.rigid_.push_back(static_cast<int>(i));
  }
  set.markers_ = std::move(markers);
  set.num_nodes_ = num_nodes;
  return set;
}

MarkerMatrix MarkerSet::Positions(const mesh::NodeMatrix& x) const {
  if (x.rows() != num_nodes_)
    throw std::invalid_argument("MarkerSet::Positions: x has " + std::to_string(x.rows()) +
                                " rows, the mesh " + std::to_string(num_nodes_) + " nodes");
  MarkerMatrix out(size(), 3);
  for (int i = 0; i < size(); ++i) {
    const EmbeddedMarker& m = markers_[i];
    const Eigen::Vector3d a = x.row(m.nodes(0)).transpose(), b = x.row(m.nodes(1)).transpose(),
                          c = x.row(m.nodes(2)).transpose();
    Eigen::Vector3d p = m.barycentric(0) * a + m.barycentric(1) * b + m.barycentric(2) * c;
    if (m.offset != 0.0) {
      const Eigen::Vector3d n = (b - a).cross(c - a);
      const double len = n.norm();
      p = len > 0.0 ? Eigen::Vector3d(p + m.offset * n / len)
                    : Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
    }
    out.row(i) = p.transpose();
  }
  return out;
}

MarkerJacobianBlock MarkerSet::Jacobian(const mesh::NodeMatrix& x, int i) const {
  const EmbeddedMarker& m = markers_[i];
  MarkerJacobianBlock j = MarkerJacobianBlock::Zero();
  for (int k = 0; k < 3; ++k) j.block<3, 3>(0, 3 * k).diagonal().setConstant(m.barycentric(k));
  if (m.offset == 0.0) return j;
  const Eigen::Vector3d a = x.row(m.nodes(0)).transpose(), b = x.row(m.nodes(1)).transpose(),
                        c = x.row(m.nodes(2)).transpose();
  const Eigen::Vector3d e1 = b - a, e2 = c - a;
  const Eigen::Vector3d n = e1.cross(e2);
  const double len = n.norm();
  if (!(len > 0.0)) return MarkerJacobianBlock::Constant(std::numeric_limits<double>::quiet_NaN());
  const Eigen::Vector3d nh = n / len;
  const Eigen::Matrix3d p = m.offset * (Eigen::Matrix3d::Identity() - nh * nh.transpose()) / len;
  const Eigen::Matrix3d c1 = Cross(e1), c2 = Cross(e2);
  j.block<3, 3>(0, 0) += p * (c2 - c1);
  j.block<3, 3>(0, 3) += p * (-c2);
  j.block<3, 3>(0, 6) += p * c1;
  return j;
}

Eigen::MatrixXd MarkerSet::ChainRule(const mesh::NodeMatrix& x, const Eigen::MatrixXd& dx_dq) const {
  if (dx_dq.rows() != 3 * num_nodes_)
    throw std::invalid_argument("MarkerSet::ChainRule: dx_dq has " + std::to_string(dx_dq.rows()) +
                                " rows, expected 3 × #nodes = " + std::to_string(3 * num_nodes_));
  Eigen::MatrixXd out(3 * size(), dx_dq.cols());
  Eigen::MatrixXd rows(9, dx_dq.cols());
  for (int i = 0; i < size(); ++i) {
    for (int k = 0; k < 3; ++k) rows.middleRows<3>(3 * k) = dx_dq.middleRows<3>(3 * markers_[i].nodes(k));
    out.middleRows<3>(3 * i).noalias() = Jacobian(x, i) * rows;
  }
  return out;
}

std::vector<EmbeddedMarker> EmbedPoints(const mesh::NodeMatrix& x,
                                        const mesh::TriangleMatrix& triangles,
                                        const MarkerMatrix& points, const std::vector<bool>& rigid,
                                        EmbeddingSummary* summary) {
  if (triangles.rows() == 0) throw std::invalid_argument("EmbedPoints: no triangles");
  if (!rigid.empty() && rigid.size() != static_cast<size_t>(points.rows()))
    throw std::invalid_argument("EmbedPoints: `rigid` must be empty or have one flag per point");
  if ((triangles.array() < 0).any() || (triangles.array() >= x.rows()).any())
    throw std::invalid_argument("EmbedPoints: a triangle index is out of range");
  EmbeddingSummary s;
  std::vector<EmbeddedMarker> out(points.rows());
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    if (!points.row(i).allFinite())
      throw std::invalid_argument("EmbedPoints: point " + std::to_string(i) + " is not finite");
    const Eigen::Vector3d p = points.row(i).transpose();
    double best = std::numeric_limits<double>::infinity();
    for (Eigen::Index t = 0; t < triangles.rows(); ++t) {
      const Eigen::Vector3d a = x.row(triangles(t, 0)).transpose(),
                            b = x.row(triangles(t, 1)).transpose(),
                            c = x.row(triangles(t, 2)).transpose();
      const Eigen::Vector3d bary = ClosestBarycentric(p, a, b, c);
      const Eigen::Vector3d foot = bary(0) * a + bary(1) * b + bary(2) * c;
      const double d = (p - foot).squaredNorm();
      if (d < best) {
        const Eigen::Vector3d n = (b - a).cross(c - a);
        if (!(n.norm() > 0.0)) continue;
        best = d;
        const Eigen::Vector3d nh = n.normalized();
        EmbeddedMarker& m = out[i];
        m.nodes = triangles.row(t).transpose();
        m.barycentric = bary;
        m.offset = (p - foot).dot(nh);
        m.rigid = !rigid.empty() && rigid[i];
      }
    }
    const EmbeddedMarker& m = out[i];
    const Eigen::Vector3d a = x.row(m.nodes(0)).transpose(), b = x.row(m.nodes(1)).transpose(),
                          c = x.row(m.nodes(2)).transpose();
    const Eigen::Vector3d foot = m.barycentric(0) * a + m.barycentric(1) * b + m.barycentric(2) * c;
    const Eigen::Vector3d nh = (b - a).cross(c - a).normalized();
    s.max_tangential_distance =
        std::max(s.max_tangential_distance, (p - foot - m.offset * nh).norm());
    s.max_offset = std::max(s.max_offset, std::abs(m.offset));
  }
  if (summary) *summary = s;
  return out;
}

}  // namespace physeme::markers
