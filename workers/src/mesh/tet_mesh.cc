#include "physeme/mesh/tet_mesh.h"

#include <Eigen/LU>
#include <algorithm>
#include <array>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace physeme::mesh {
namespace {

[[noreturn]] void Fail(const std::string& message) {
  throw std::invalid_argument("TetMesh: " + message);
}

std::vector<int> SortedUnique(std::vector<int> nodes, int num_nodes, const char* set_name) {
  for (int n : nodes) {
    if (n < 0 || n >= num_nodes) {
      std::ostringstream s;
      s << set_name << " node index " << n << " out of range [0, " << num_nodes << ")";
      Fail(s.str());
    }
  }
  std::sort(nodes.begin(), nodes.end());
  auto dup = std::adjacent_find(nodes.begin(), nodes.end());
  if (dup != nodes.end()) {
    std::ostringstream s;
    s << set_name << " node " << *dup << " listed twice";
    Fail(s.str());
  }
  return nodes;
}

TriangleMatrix ComputeSurface(const TetMatrix& tets) {
  struct Face {
    std::array<int, 3> key;
    std::array<int, 3> oriented;
  };
  static constexpr int kFaces[4][3] = {{0, 2, 1}, {0, 1, 3}, {0, 3, 2}, {1, 2, 3}};
  std::vector<Face> faces;
  faces.reserve(4 * static_cast<size_t>(tets.rows()));
  for (Eigen::Index t = 0; t < tets.rows(); ++t) {
    for (const auto& f : kFaces) {
      Face face;
      for (int c = 0; c < 3; ++c) face.oriented[c] = tets(t, f[c]);
      face.key = face.oriented;
      std::sort(face.key.begin(), face.key.end());
      faces.push_back(face);
    }
  }
  std::sort(faces.begin(), faces.end(),
            [](const Face& a, const Face& b) { return a.key < b.key; });
  std::vector<std::array<int, 3>> surface;
  for (size_t i = 0; i < faces.size();) {
    size_t j = i + 1;
    while (j < faces.size() && faces[j].key == faces[i].key) ++j;
    if (j - i == 1) surface.push_back(faces[i].oriented);
    i = j;
  }
  TriangleMatrix out(static_cast<Eigen::Index>(surface.size()), 3);
  for (size_t i = 0; i < surface.size(); ++i)
    for (int c = 0; c < 3; ++c) out(static_cast<Eigen::Index>(i), c) = surface[i][c];
  return out;
}

}  // namespace

bool TetMeshOptions::IsValid(std::string* why) const {
  if (!(degenerate_volume_ratio >= 0.0 && degenerate_volume_ratio < 0.1)) {
    if (why) *why = "degenerate_volume_ratio must be in [0, 0.1)";
    return false;
  }
  return true;
}

TetMesh TetMesh::Create(TetMeshInput input, const TetMeshOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) Fail("invalid options: " + why);
  TetMesh mesh;
  const int num_nodes = static_cast<int>(input.rest_positions.rows());
  const int num_tets = static_cast<int>(input.tets.rows());
  if (num_nodes == 0 || num_tets == 0) Fail("mesh has no nodes or no tets");
  for (int n = 0; n < num_nodes; ++n) {
    if (!input.rest_positions.row(n).allFinite()) {
      std::ostringstream s;
      s << "rest position of node " << n << " is not finite";
      Fail(s.str());
    }
  }
  if (input.material_ids.empty()) input.material_ids.assign(num_tets, 0);
  if (input.muscle_ids.empty()) input.muscle_ids.assign(num_tets, -1);
  if (static_cast<int>(input.material_ids.size()) != num_tets ||
      static_cast<int>(input.muscle_ids.size()) != num_tets) {
    Fail("material_ids and muscle_ids must have one entry per tet");
  }
  const bool any_muscle = std::any_of(input.muscle_ids.begin(), input.muscle_ids.end(),
                                      [](int m) { return m >= 0; });
  if (input.fibers.rows() == 0) {
    if (any_muscle) Fail("muscle tets need fiber directions (fibers is empty)");
    input.fibers = NodeMatrix::Zero(num_tets, 3);
  }
  if (input.fibers.rows() != num_tets) Fail("fibers must have one row per tet");

  mesh.dm_inverse_.resize(num_tets);
  mesh.rest_volume_.resize(num_tets);
  mesh.num_materials_ = 1;
  mesh.num_muscles_ = 0;
  for (int t = 0; t < num_tets; ++t) {
    std::ostringstream where;
    where << "tet " << t;
    for (int c = 0; c < 4; ++c) {
      const int n = input.tets(t, c);
      if (n < 0 || n >= num_nodes) {
        Fail(where.str() + ": node index " + std::to_string(n) + " out of range");
      }
      for (int d = 0; d < c; ++d) {
        if (input.tets(t, d) == n) Fail(where.str() + ": node " + std::to_string(n) + " repeated");
      }
    }
    if (input.material_ids[t] < 0) Fail(where.str() + ": negative material id");
    if (input.muscle_ids[t] < -1) Fail(where.str() + ": muscle id below -1");
    mesh.num_materials_ = std::max(mesh.num_materials_, input.material_ids[t] + 1);
    mesh.num_muscles_ = std::max(mesh.num_muscles_, input.muscle_ids[t] + 1);

    auto dm_of = [&](const Eigen::Matrix<int, 1, 4>& tet) {
      Eigen::Matrix3d dm;
      for (int c = 0; c < 3; ++c)
        dm.col(c) = (input.rest_positions.row(tet(c + 1)) - input.rest_positions.row(tet(0)))
                        .transpose();
      return dm;
    };
    Eigen::Matrix<int, 1, 4> tet = input.tets.row(t);
    Eigen::Matrix3d dm = dm_of(tet);
    double det = dm.determinant();
    double longest = 0.0;
    for (int a = 0; a < 4; ++a)
      for (int b = a + 1; b < 4; ++b)
        longest = std::max(longest, (input.rest_positions.row(tet(a)) -
                                     input.rest_positions.row(tet(b))).norm());
    if (!(std::abs(det) > options.degenerate_volume_ratio * longest * longest * longest)) {
      std::ostringstream s;
      s << where.str() << " (nodes " << tet(0) << " " << tet(1) << " " << tet(2) << " " << tet(3)
        << ") is degenerate: rest volume " << det / 6.0 << " m^3";
      Fail(s.str());
    }
    if (det < 0.0) {
      if (!options.reorient_inverted) {
        Fail(where.str() + " is inverted in the rest state (negative volume)");
      }
      std::swap(tet(1), tet(2));
      input.tets.row(t) = tet;
      dm = dm_of(tet);
      det = -det;
    }
    mesh.dm_inverse_[t] = dm.inverse();
    mesh.rest_volume_[t] = det / 6.0;
    if (input.muscle_ids[t] >= 0) {
      const Eigen::Vector3d d = input.fibers.row(t).transpose();
      const double norm = d.norm();
      if (!std::isfinite(norm) || norm < 1e-12) Fail(where.str() + ": fiber direction is zero or not finite");
      input.fibers.row(t) = (d / norm).transpose();
    } else {
      input.fibers.row(t).setZero();
    }
  }

  mesh.fixed_nodes_ = SortedUnique(std::move(input.fixed_nodes), num_nodes, "fixed");
  mesh.jaw_nodes_ = SortedUnique(std::move(input.jaw_nodes), num_nodes, "jaw");
  mesh.roles_.assign(num_nodes, NodeRole::kFree);
  for (int n : mesh.fixed_nodes_) mesh.roles_[n] = NodeRole::kFixed;
  for (int n : mesh.jaw_nodes_) {
    if (mesh.roles_[n] == NodeRole::kFixed) {
      Fail("node " + std::to_string(n) + " is in both the fixed and the jaw node sets");
    }
    mesh.roles_[n] = NodeRole::kJaw;
  }
  for (int n = 0; n < num_nodes; ++n)
    if (mesh.roles_[n] == NodeRole::kFree) mesh.free_nodes_.push_back(n);

  mesh.rest_ = std::move(input.rest_positions);
  mesh.tets_ = std::move(input.tets);
  mesh.material_ids_ = std::move(input.material_ids);
  mesh.muscle_ids_ = std::move(input.muscle_ids);
  mesh.fibers_ = std::move(input.fibers);
  mesh.surface_ = ComputeSurface(mesh.tets_);
  return mesh;
}

double TetMesh::total_volume() const {
  double v = 0.0;
  for (double vt : rest_volume_) v += vt;
  return v;
}

void CheckPositions(const TetMesh& mesh, const NodeMatrix& x, const char* what) {
  if (x.rows() != mesh.num_nodes()) {
    std::ostringstream s;
    s << what << ": expected " << mesh.num_nodes() << " × 3 positions, got " << x.rows()
      << " × 3";
    throw std::invalid_argument(s.str());
  }
  for (Eigen::Index n = 0; n < x.rows(); ++n) {
    if (!x.row(n).allFinite()) {
      std::ostringstream s;
      s << what << ": position of node " << n << " is not finite";
      throw std::invalid_argument(s.str());
    }
  }
}

}  // namespace physeme::mesh
