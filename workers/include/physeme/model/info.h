// Counts and mesh-quality statistics of a model bundle (`physeme-model info`).
//
// Angles in degrees; the radius-edge ratio is circumradius / shortest edge
// (TetGen's -q measure; a regular tet has √6/4 ≈ 0.612). Pure; thread-safe.
#pragma once

#include <map>
#include <string>

#include "physeme/v1/model.pb.h"

namespace physeme::model {

struct BundleInfo {
  int nodes = 0;
  int tets = 0;
  int muscles = 0;
  int markers = 0;
  int rigid_markers = 0;
  int landmarks = 0;
  int skin_triangles = 0;
  int cavity_triangles = 0;
  int fixed_nodes = 0;
  int jaw_nodes = 0;
  int free_nodes = 0;
  int slide_nodes = 0;             // Free nodes that slide on a bone (of free_nodes).
  int nonpositive_tets = 0;        // Tets with signed volume ≤ 0.
  double min_dihedral_deg = 0;
  double max_dihedral_deg = 0;
  double max_radius_edge_ratio = 0;
  double mean_radius_edge_ratio = 0;
  double quality_bound = 0;        // BuildInfo.quality (TetGen -q).
  int tets_above_quality_bound = 0;  // Radius-edge ratio > quality_bound (see builder.h).
  double volume_cm3 = 0;           // Sum of signed tet volumes.
  double max_marker_distance_mm = 0;
  std::map<std::string, int> tets_per_muscle;  // Counted from tet_muscle (fibre muscles).
  // Pressure actuators (of `muscles`): their triangles, counted.
  std::map<std::string, int> triangles_per_pressure;
  // Muscles with a resting tone (> 0; inverse/face_model.h): the tone.
  std::map<std::string, double> rest_tones;
};

// Expects a validated bundle (ValidateBundle).
BundleInfo ComputeBundleInfo(const v1::ModelBundle& bundle);

// One JSON object, keys as the field names above (+ "sha256" when given).
std::string BundleInfoJson(const BundleInfo& info, const std::string& sha256 = "");

// Radius-edge ratio and the 6 dihedral angles (degrees) of one tet.
double RadiusEdgeRatio(const double* p0, const double* p1, const double* p2, const double* p3);
void DihedralAngles(const double* p0, const double* p1, const double* p2, const double* p3,
                    double angles_deg[6]);

}  // namespace physeme::model
