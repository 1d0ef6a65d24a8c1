// Triangle-surface helpers of the model builder (internal to the model module).
//
// Coordinates are whatever the caller uses (the builder: millimetres). Error
// messages name vertices and faces by their 1-based OBJ numbers, as a user
// sees them in the file. Pure functions; thread-safe.
#pragma once

#include <Eigen/Core>
#include <string>

#include "physeme/model/anatomy_spec.h"

namespace physeme::model {

// Parses an OBJ file (v / f / g lines; others ignored). With `regions`, every
// face must lie in a `g skin|bone_fixed|bone_jaw|cavity` group and
// TriangleSurface::regions is filled. Coordinates are multiplied by `scale`.
// Throws std::invalid_argument "<name>:<line>: ..." on bad syntax, a missing
// file, an index out of range, or a face outside any known group.
TriangleSurface ReadObj(const std::string& path, const std::string& name, bool regions,
                        double scale);

// Checks that the surface is a closed, 2-manifold, consistently oriented,
// non-degenerate triangle surface without self-intersections (through
// OpenMesh's half-edge structure and a grid-accelerated triangle-triangle
// test) and orients it outward (flips every face if its signed volume is
// negative). Throws std::invalid_argument naming `name` and the edge/vertex/
// faces at fault.
void CheckAndOrientClosedSurface(TriangleSurface* surface, const std::string& name);

// Generalized winding number of a closed surface about p (≈ ±1 inside, ≈ 0
// outside; sum of the triangles' solid angles / 4π).
double WindingNumber(const TriangleSurface& surface, const Eigen::Vector3d& p);
inline bool Inside(const TriangleSurface& surface, const Eigen::Vector3d& p) {
  return std::abs(WindingNumber(surface, p)) > 0.5;
}

// Signed enclosed volume (positive for an outward-oriented surface).
double SignedVolume(const TriangleSurface& surface);

// Closest point to p on triangle (a, b, c); returns it and its barycentric
// coordinates (non-negative, sum 1).
Eigen::Vector3d ClosestPointOnTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                       const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                       Eigen::Vector3d* barycentric);

}  // namespace physeme::model
