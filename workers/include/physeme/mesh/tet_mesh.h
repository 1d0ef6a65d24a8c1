// A validated linear-tetrahedron mesh of the face's flesh, in its rest state.
//
// TetMesh owns the rest positions X (#nodes × 3, metres, row-major so that
// X.data() is node-major x, y, z), the tets (#tets × 4 node indices), and per
// tet a material region id, a muscle id (-1 = passive tissue) and a unit fiber
// direction in the rest frame. It precomputes, per tet, Dm⁻¹ (Dm = [X1−X0,
// X2−X0, X3−X0]) and the rest volume V = det(Dm)/6 > 0, so the deformation
// gradient of a current configuration x is F = Ds Dm⁻¹.
//
// Every node has exactly one role: fixed (Dirichlet: it keeps whatever
// position the caller's x gives it — usually X, the cranium/maxilla
// interface), jaw-driven (moves rigidly with the mandible, see fem/jaw.h), or
// free (an unknown of the equilibrium solve).
//
// Create() validates everything a user file can get wrong and throws
// std::invalid_argument naming the offending tet/node: non-finite positions,
// out-of-range indices, repeated nodes in a tet, zero-volume (degenerate) tets,
// fiber directions that are zero or non-finite, overlapping node sets.
// Negatively oriented tets are re-oriented (nodes 1 and 2 swapped) by default,
// or rejected when `reorient_inverted` is false.
//
// Immutable after construction, so any number of threads may read it.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

namespace physeme::mesh {

// #nodes × 3 positions in metres; row-major, so data() is x0 y0 z0 x1 y1 z1 ...
using NodeMatrix = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
// #tets × 4 node indices.
using TetMatrix = Eigen::Matrix<int, Eigen::Dynamic, 4, Eigen::RowMajor>;
// #triangles × 3 node indices, counter-clockwise seen from outside.
using TriangleMatrix = Eigen::Matrix<int, Eigen::Dynamic, 3, Eigen::RowMajor>;

enum class NodeRole : signed char { kFree = 0, kFixed = 1, kJaw = 2 };

// Everything needed to build a TetMesh; the generators below return one so a
// caller can adjust node sets or fibers before validation.
struct TetMeshInput {
  NodeMatrix rest_positions;       // #nodes × 3, metres.
  TetMatrix tets;                  // #tets × 4 node indices into rest_positions.
  std::vector<int> material_ids;   // #tets region ids ≥ 0; empty = all 0.
  std::vector<int> muscle_ids;     // #tets muscle ids, -1 = none; empty = all -1.
  NodeMatrix fibers;               // #tets × 3 rest-frame fiber directions (normalized
                                   // on creation); may be empty if no tet is a muscle.
  std::vector<int> fixed_nodes;    // Dirichlet nodes (any order, no repeats).
  std::vector<int> jaw_nodes;      // Nodes that move with the mandible.
};

struct TetMeshOptions {
  // Swap nodes 1 and 2 of a negatively oriented rest tet instead of rejecting it.
  bool reorient_inverted = true;
  // A tet is degenerate when |det Dm| ≤ this × (longest edge)³ (shape-relative,
  // so it does not depend on units); a regular tet has ratio ≈ 0.118.
  double degenerate_volume_ratio = 1e-10;

  bool IsValid(std::string* why) const;
};

class TetMesh {
 public:
  // Validates and precomputes; throws std::invalid_argument (see top).
  static TetMesh Create(TetMeshInput input, const TetMeshOptions& options = {});

  int num_nodes() const { return static_cast<int>(rest_.rows()); }
  int num_tets() const { return static_cast<int>(tets_.rows()); }
  // 1 + the largest muscle id (0 when no tet is a muscle).
  int num_muscles() const { return num_muscles_; }
  // 1 + the largest material id.
  int num_materials() const { return num_materials_; }

  const NodeMatrix& rest_positions() const { return rest_; }
  const TetMatrix& tets() const { return tets_; }
  int material_id(int tet) const { return material_ids_[tet]; }
  int muscle_id(int tet) const { return muscle_ids_[tet]; }
  // Unit rest-frame fiber direction (zero for tets that are not muscles).
  Eigen::Vector3d fiber(int tet) const { return fibers_.row(tet).transpose(); }
  const Eigen::Matrix3d& dm_inverse(int tet) const { return dm_inverse_[tet]; }
  // Rest volume in m³, > 0.
  double rest_volume(int tet) const { return rest_volume_[tet]; }

  NodeRole role(int node) const { return roles_[node]; }
  const std::vector<int>& fixed_nodes() const { return fixed_nodes_; }  // sorted
  const std::vector<int>& jaw_nodes() const { return jaw_nodes_; }      // sorted
  const std::vector<int>& free_nodes() const { return free_nodes_; }    // sorted
  // Boundary faces (faces used by exactly one tet), outward oriented.
  const TriangleMatrix& surface_triangles() const { return surface_; }
  // Sum of rest volumes, m³.
  double total_volume() const;

 private:
  TetMesh() = default;

  NodeMatrix rest_;
  TetMatrix tets_;
  std::vector<int> material_ids_;
  std::vector<int> muscle_ids_;
  NodeMatrix fibers_;
  std::vector<Eigen::Matrix3d> dm_inverse_;
  std::vector<double> rest_volume_;
  std::vector<NodeRole> roles_;
  std::vector<int> fixed_nodes_, jaw_nodes_, free_nodes_;
  TriangleMatrix surface_;
  int num_muscles_ = 0;
  int num_materials_ = 1;
};

// Throws std::invalid_argument if x is not #nodes × 3 or holds a non-finite
// value (naming the node). `what` prefixes the message ("positions").
void CheckPositions(const TetMesh& mesh, const NodeMatrix& x, const char* what);

}  // namespace physeme::mesh
