// Structured tet meshes for tests, benchmarks and the demo face.
//
// MakeBlock: an axis-aligned box of nx × ny × nz cubes, each split into 6
// tets along its main diagonal (Freudenthal/Kuhn split; conforming across
// cubes without alternation). Node (i, j, k) has index i + (nx+1)(j + (ny+1)k).
//
// MakeFaceShell: a thick segment of an ellipsoidal shell, a stand-in for the
// lower face: the inner surface (bone) is fixed, except its lower part which
// is jaw-driven; `num_muscles` bands of muscle tets run around it with fibers
// along the band (azimuthal tangent). Sized to about `target_tets` tets.
//
// Both return a TetMeshInput (unvalidated) so a caller can change node sets
// before TetMesh::Create. Pure functions; thread-safe.
#pragma once

#include <Eigen/Core>
#include <functional>
#include <string>
#include <vector>

#include "physeme/mesh/tet_mesh.h"

namespace physeme::mesh {

struct BlockOptions {
  int nx = 4;                                 // Cubes along x (≥ 1).
  int ny = 2;                                 // Cubes along y (≥ 1).
  int nz = 2;                                 // Cubes along z (≥ 1).
  Eigen::Vector3d size{0.04, 0.02, 0.02};     // Box edge lengths, metres.
  Eigen::Vector3d origin{0.0, 0.0, 0.0};      // Minimum corner, metres.
  int muscle_id = -1;                         // Muscle id of every tet (-1 = passive).
  Eigen::Vector3d fiber{1.0, 0.0, 0.0};       // Fiber direction of every tet.

  bool IsValid(std::string* why) const;
};

// Throws std::invalid_argument when !options.IsValid. No fixed or jaw nodes.
TetMeshInput MakeBlock(const BlockOptions& options);

struct FaceShellOptions {
  int target_tets = 10000;                   // Approximate tet count (≥ 48).
  Eigen::Vector3d semi_axes{0.07, 0.09, 0.08};  // Inner ellipsoid semi-axes x, y, z, m.
  double thickness = 0.012;                  // Shell thickness, metres.
  double azimuth_half_range = 1.2;           // Half opening about y (left-right), rad.
  double elevation_half_range = 0.7;         // Half opening up-down, rad.
  double jaw_fraction = 0.4;                 // Lower fraction of the inner surface driven by the jaw.
  int num_muscles = 4;                       // Muscle bands (≥ 0).
  double muscle_band_fraction = 0.12;        // Elevation width of each band / total.

  bool IsValid(std::string* why) const;
};

// Face-like shell; throws std::invalid_argument when !options.IsValid.
TetMeshInput MakeFaceShell(const FaceShellOptions& options);

// Indices of rest positions for which `predicate(X.row(i))` is true, sorted.
std::vector<int> NodesWhere(
    const NodeMatrix& rest_positions,
    const std::function<bool(const Eigen::Vector3d&)>& predicate);

}  // namespace physeme::mesh
