#include "physeme/model/info.h"

#include <Eigen/Dense>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>

namespace physeme::model {
namespace {

Eigen::Vector3d P(const double* p) { return Eigen::Vector3d(p[0], p[1], p[2]); }

}  // namespace

double RadiusEdgeRatio(const double* p0, const double* p1, const double* p2, const double* p3) {
  const Eigen::Vector3d a = P(p0), b = P(p1) - a, c = P(p2) - a, d = P(p3) - a;
  // Circumcenter relative to a: solves 2 [b c d]ᵀ x = [|b|² |c|² |d|²].
  Eigen::Matrix3d m;
  m.row(0) = b.transpose();
  m.row(1) = c.transpose();
  m.row(2) = d.transpose();
  const double det = m.determinant();
  if (std::abs(det) < 1e-300) return INFINITY;
  const Eigen::Vector3d rhs(b.squaredNorm(), c.squaredNorm(), d.squaredNorm());
  const Eigen::Vector3d x = m.partialPivLu().solve(rhs) / 2;
  const double radius = x.norm();
  const double shortest = std::sqrt(std::min({b.squaredNorm(), c.squaredNorm(), d.squaredNorm(),
                                              (c - b).squaredNorm(), (d - b).squaredNorm(),
                                              (d - c).squaredNorm()}));
  return radius / shortest;
}

void DihedralAngles(const double* p0, const double* p1, const double* p2, const double* p3,
                    double angles_deg[6]) {
  const Eigen::Vector3d p[4] = {P(p0), P(p1), P(p2), P(p3)};
  // The dihedral angle at edge (i, j) is between the faces through (i, j, k) and (i, j, l).
  static constexpr int kEdges[6][4] = {{0, 1, 2, 3}, {0, 2, 1, 3}, {0, 3, 1, 2},
                                       {1, 2, 0, 3}, {1, 3, 0, 2}, {2, 3, 0, 1}};
  for (int e = 0; e < 6; ++e) {
    const auto [i, j, k, l] = kEdges[e];
    const Eigen::Vector3d axis = (p[j] - p[i]).normalized();
    Eigen::Vector3d u = p[k] - p[i], v = p[l] - p[i];
    u -= u.dot(axis) * axis;
    v -= v.dot(axis) * axis;
    const double cosine = std::clamp(u.normalized().dot(v.normalized()), -1.0, 1.0);
    angles_deg[e] = std::acos(cosine) * 180 / M_PI;
  }
}

BundleInfo ComputeBundleInfo(const v1::ModelBundle& b) {
  BundleInfo info;
  info.nodes = b.nodes_size() / 3;
  info.tets = b.tets_size() / 4;
  info.muscles = b.muscles_size();
  info.markers = b.markers_size();
  for (const auto& marker : b.markers()) info.rigid_markers += marker.rigid();
  info.landmarks = b.landmarks_size();
  info.skin_triangles = b.skin_triangles_size() / 3;
  info.cavity_triangles = b.cavity_triangles_size() / 3;
  info.fixed_nodes = b.fixed_nodes_size();
  info.jaw_nodes = b.jaw_nodes_size();
  info.free_nodes = info.nodes - info.fixed_nodes - info.jaw_nodes;
  info.slide_nodes = b.slide_nodes_size();
  info.max_marker_distance_mm = b.build().max_marker_distance_m() * 1e3;
  for (const auto& muscle : b.muscles()) {
    if (muscle.pressure_triangles_size() > 0)
      info.triangles_per_pressure[muscle.name()] = muscle.pressure_triangles_size() / 3;
    else
      info.tets_per_muscle[muscle.name()] = 0;
    if (muscle.rest_tone() > 0.0) info.rest_tones[muscle.name()] = muscle.rest_tone();
  }
  info.quality_bound = b.build().quality();
  info.min_dihedral_deg = 180;
  double volume = 0, ratio_sum = 0;
  const double* x = b.nodes().data();
  for (int t = 0; t < info.tets; ++t) {
    const double* p[4];
    for (int c = 0; c < 4; ++c) p[c] = x + 3 * b.tets(4 * t + c);
    const double v = (P(p[1]) - P(p[0])).cross(P(p[2]) - P(p[0])).dot(P(p[3]) - P(p[0])) / 6;
    volume += v;
    if (!(v > 0)) ++info.nonpositive_tets;
    double angles[6];
    DihedralAngles(p[0], p[1], p[2], p[3], angles);
    for (double a : angles) {
      info.min_dihedral_deg = std::min(info.min_dihedral_deg, a);
      info.max_dihedral_deg = std::max(info.max_dihedral_deg, a);
    }
    const double ratio = RadiusEdgeRatio(p[0], p[1], p[2], p[3]);
    info.max_radius_edge_ratio = std::max(info.max_radius_edge_ratio, ratio);
    ratio_sum += ratio;
    if (info.quality_bound > 0 && ratio > info.quality_bound + 1e-9) ++info.tets_above_quality_bound;
    if (b.tet_muscle(t) >= 0) ++info.tets_per_muscle[b.muscles(b.tet_muscle(t)).name()];
  }
  info.mean_radius_edge_ratio = info.tets ? ratio_sum / info.tets : 0;
  info.volume_cm3 = volume * 1e6;
  return info;
}

std::string BundleInfoJson(const BundleInfo& info, const std::string& sha256) {
  nlohmann::json j = {
      {"nodes", info.nodes},
      {"tets", info.tets},
      {"muscles", info.muscles},
      {"markers", info.markers},
      {"rigid_markers", info.rigid_markers},
      {"landmarks", info.landmarks},
      {"skin_triangles", info.skin_triangles},
      {"cavity_triangles", info.cavity_triangles},
      {"fixed_nodes", info.fixed_nodes},
      {"jaw_nodes", info.jaw_nodes},
      {"slide_nodes", info.slide_nodes},
      {"free_nodes", info.free_nodes},
      {"nonpositive_tets", info.nonpositive_tets},
      {"min_dihedral_deg", info.min_dihedral_deg},
      {"max_dihedral_deg", info.max_dihedral_deg},
      {"max_radius_edge_ratio", info.max_radius_edge_ratio},
      {"mean_radius_edge_ratio", info.mean_radius_edge_ratio},
      {"quality_bound", info.quality_bound},
      {"tets_above_quality_bound", info.tets_above_quality_bound},
      {"fraction_above_quality_bound",
       info.tets ? static_cast<double>(info.tets_above_quality_bound) / info.tets : 0.0},
      {"volume_cm3", info.volume_cm3},
      {"max_marker_distance_mm", info.max_marker_distance_mm},
      {"tets_per_muscle", info.tets_per_muscle},
      {"triangles_per_pressure", info.triangles_per_pressure},
      {"rest_tones", info.rest_tones}};
  if (!sha256.empty()) j["sha256"] = sha256;
  return j.dump(2);
}

}  // namespace physeme::model
