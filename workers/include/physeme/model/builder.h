// The model builder: anatomy spec → TetGen mesh → model bundle.
//
// BuildModel meshes the flesh volume with TetGen (constrained, quality
// Delaunay: switches "p<facet merge angle>zq<quality>a<max volume>Q", boundary
// faces keep their region as TetGen facet markers), then derives
//   - node sets: nodes on bone_fixed faces are fixed, nodes on bone_jaw faces
//     move with the jaw (a node on both is fixed; the sets are disjoint);
//   - per-tet muscle membership: a tet belongs to a muscle when its centroid
//     lies within radius_mm of one of the muscle's fiber polylines (or inside
//     its closed surface); where tubes overlap the muscle whose fibers are
//     nearest wins, except that a muscle left with none (its volume's
//     centroids all nearer other fibers, as a narrow fascicle among its
//     neighbours on a coarse mesh) takes the centroid nearest its fibers from a
//     muscle that keeps at least one; a volume holding no centroid is an error;
//   - per-tet unit fiber direction: the tangents of the muscle's 3 nearest
//     polyline segments, sign-aligned with the nearest one and blended with
//     inverse-square-distance weights (smooth along bends);
//   - material ids (the muscle's material in muscle tets, the default one
//     elsewhere), skin and cavity triangles (outward), markers embedded on
//     their closest skin triangle (barycentric + signed normal offset),
//     landmarks and the jaw frame, all in metres.
//
// "About N tets": the first TetGen run uses a max tet volume of 4 · V / N
// (V = enclosed volume); while the count is off by more than 8% the bound is
// re-aimed through a power-law fit of the last two runs (at most 4 runs) and
// the run closest to N is kept. The result is deterministic for a given spec
// and options (`seed` permutes TetGen's insertion order; 0 keeps the file's
// order).
//
// Facets: a triangulated curved surface given to TetGen as one facet per
// triangle makes every triangle edge a segment TetGen must keep; it then
// splits them near the opposite surface of thin regions and rejects Steiner
// points near them, which multiplies the tet count and leaves many tets above
// the quality bound (5–10% on the generated face). Adjacent triangles of one
// region meeting at a dihedral angle above `facet_merge_angle_deg` are
// therefore merged into one facet (TetGen -p<angle>), so TetGen may flip and
// split them freely; the surface then deviates from the input triangles by at
// most their sagitta at that angle. TetGen 1.5 can fail an internal assert on
// merged facets that are not planar, or leave an input vertex off its
// region's surface; every run happens in a child process, every input vertex
// is checked to be on the meshed surface of each region it had, and a run
// that crashes or fails the check is repeated with the next larger angle (170,
// 175, 178, 179.9 = TetGen's default, which merges only coplanar facets); the
// summary's note says so.
//
// Quality: TetGen refines until every tet's radius-edge ratio is ≤ `quality`,
// except where it rejects the Steiner point at a bad tet's circumcentre
// (inside a vertex's protecting ball near sharp or small input features,
// nearly on an existing vertex, or on a boundary face it may not split).
// Only bounds ≥ 2 are guaranteed; below that a few tets (typically < 1%,
// next to sharp input edges) may exceed the bound. `physeme-model info`
// reports them as tets_above_quality_bound.
//
// Sliding nodes (free nodes of the slide_fixed / slide_jaw faces) get the
// bone's area-weighted normal there and its shape tensor, a least-squares
// quadric h = −½ uᵀ S u over the surface nodes of the same bone (held or
// sliding) within slide_curvature_fit_mm whose normals agree (cos > 0.7);
// with fewer than 5 such nodes, or too little spread, the support is flat.
//
// Errors a user can cause (invalid spec, a muscle that gets no tets, a marker
// farther than max_marker_distance_mm from the skin, TetGen refusing the
// surface) throw std::invalid_argument. Thread-safe (TetGen keeps no globals;
// each run forks a child process, so the caller must allow fork()).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "physeme/model/anatomy_spec.h"
#include "physeme/v1/model.pb.h"

namespace physeme::model {

struct BuildOptions {
  int target_tets = 20000;               // About this many tets (≥ 100).
  double quality = 1.5;                  // Radius-edge ratio bound, TetGen -q (≥ 1.1).
  uint64_t seed = 0;                     // 0 = input order; else permutes TetGen's input.
  double max_marker_distance_mm = 10.0;  // Markers farther from the skin are an error.
  // Adjacent surface triangles of one region whose dihedral angle exceeds
  // this (degrees) form one TetGen facet (see top); 179.9 = TetGen's default.
  double facet_merge_angle_deg = 165.0;
  // Each sliding node's support follows the bone's curvature, fitted as a
  // quadric to the bone's surface nodes within this distance (mm); radii below
  // it are clamped to it (the fit cannot tell them from the facets). 0: every
  // support is the bone's tangent plane.
  double slide_curvature_fit_mm = 10.0;

  bool IsValid(std::string* why) const;
};

struct BuildSummary {
  int tetgen_runs = 0;
  double max_volume_mm3 = 0;          // TetGen's `a` in the final run.
  std::string tetgen_switches;
  int tets = 0;
  int nodes = 0;
  double max_marker_distance_mm = 0;
  double seconds = 0;
  std::string bundle_sha256;          // Set by BuildModelDirectory.
  // Non-empty when the result deserves the user's attention (e.g. the tet
  // count is far from the target because the surface's own triangle size
  // forces a finer mesh).
  std::string note;
};

// The shape tensor S (1/mm, symmetric, S normal = 0) of a surface at points[n]
// with unit `normal`: the least-squares quadric h = −½ uᵀ S u through the
// points q within `radius_mm` whose `normals` (any length; zero: not on the
// surface) agree with it (cos > 0.7), u the tangent and h the normal part of
// q − points[n], weighted 1 − (|q − p| / radius)²; principal radii clamped to
// radius_mm; zero with fewer than 5 such points or too little spread.
Eigen::Matrix3d FitShapeTensor(const std::vector<Eigen::Vector3d>& points,
                               const std::vector<Eigen::Vector3d>& normals, int n,
                               const Eigen::Vector3d& normal, double radius_mm);

// Throws std::invalid_argument (see top).
v1::ModelBundle BuildModel(const AnatomySpec& spec, const BuildOptions& options,
                           BuildSummary* summary = nullptr);

// ReadAnatomySpec + BuildModel + WriteBundle: nothing is written to
// `out_dir` unless everything succeeds.
BuildSummary BuildModelDirectory(const std::string& spec_dir, const std::string& out_dir,
                                 const BuildOptions& options, bool overwrite = false);

}  // namespace physeme::model
