// Penalty contact for the flesh's free surface: against itself (lip on lip)
// and against rigid triangle meshes (teeth, external objects).
//
// Every contact is a vertex of the deformable surface that penetrates a
// surface by p > 0 metres. Its energy is the C² penalty
//
//   E = k · A_v · p³ / 3       (k in Pa/m², A_v the vertex's rest area, m²)
//
// so the contact pressure is k p² (k = 1e12: 10 kPa at 0.1 mm) and energy,
// force and stiffness all vanish continuously at first touch. No unilateral
// constraint is ever imposed: the penalty is an energy like the flesh's own,
// minimized by the same Newton solve, with a PSD Hessian (the exact one,
// projected on its non-negative eigenvalues) so the Newton system stays SPD.
//
// Self contact: a sum over (vertex v, surface triangle t) pairs of smooth
// terms, so that the energy is C² in x wherever the triangles are not
// degenerate (Newton's line search then compares like with like):
//
//   E_vt = k · A_v · P(p) · Π_k S(s_k / δ_k)
//
// with p = −d, d the signed distance of v to t's plane (the consistent sign
// rule: v is inside when behind t's outward plane), P(p) = p³/3 · (1 −
// (p/D)²)³ for 0 < p < D = max_depth (the cubic penalty near first touch,
// tapered to zero with two vanishing derivatives at D: a vertex that deep is
// on the far side of a thin part), s_k the signed in-plane distance of v's
// projection to t's edge k (> 0 inside), δ_k = edge_blend × that edge's rest
// length, and S the C² quintic step from 0 at s = −δ to 1 at s = +δ. Two
// triangles sharing an edge share its δ, and S(s) + S(−s) = 1, so on a flat
// surface the terms of a vertex sliding across an edge add up to one
// triangle's: no closest-feature switch, no jump or kink in E or ∇E. The
// Hessian of each term is exact (nested forward-mode differentiation) and
// projected on its non-negative eigenvalues for Newton. Pairs are found from
// the x being evaluated (a spatial hash of the triangles' boxes inflated by
// everything a term can reach), so E is a function of x alone. Pairs (v, t)
// are excluded when t has a vertex within `exclusion_rings` edge rings of v
// on the surface, or when the term is non-zero at the rest shape (the
// surface's own folds and the mouth corners, where upper and lower lip
// meet). max_penetration reports the deepest p of the terms whose vertex
// projects inside its triangle (not only into the margin it fades out over,
// where a vertex beside a convex rounding can sit behind the plane of a
// triangle it is not inside).
//
// Rigid meshes: p = −φ with φ the signed distance to the mesh (closest point
// over all triangles, sign from angle-weighted pseudo-normals). A closed mesh
// (every edge shared by two triangles) counts every penetration; an open one
// (teeth) only those whose closest point is not on its boundary and that are
// shallower than max_depth. A rigid mesh lives in its own frame and is placed
// by a pose (model_from_object).
//
// Rigid vertices against the deformable surface (both directions, so an
// object finer than the flesh's surface mesh, e.g. an 8 mm ball between
// 5–10 mm skin triangles, cannot slip between the skin vertices): each
// vertex y of an obstacle with `vertices_against_surface` adds, for every
// surface triangle with a free node, the same smooth term as self contact,
// E_yt = k · A_y · P(p) · Π_k S(s_k / δ_k), with A_y the rigid vertex's area
// (a third of its triangles') and p, s_k those of y against the triangle at
// the current shape. No closest feature, no jump at max_depth (P tapers to
// zero there): the sum is C² in x, and on a flat patch the terms of a
// vertex sliding across an edge add up to one triangle's. Only the
// triangle's three nodes move: the term's Hessian is the 9 × 9 triangle
// block of the exact 12 × 12 one, projected on its own non-negative
// eigenvalues when asked.
//
// User errors (bad indices, non-finite vertices, invalid options) throw
// std::invalid_argument. SurfaceContact is not thread-safe.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <string>
#include <utility>
#include <vector>

#include "physeme/mesh/tet_mesh.h"

namespace physeme::contact {

struct ContactOptions {
  // k of E = k A p³ / 3, Pa/m² (pressure k p² at penetration p).
  double stiffness = 1e12;
  // Self contact and rigid vertices against the surface: the penalty tapers
  // to zero at this depth (m); skin vertices deeper than this in an open
  // rigid mesh are ignored (a vertex that deep is on the far side of a thin
  // part, not touching it).
  double max_depth = 2e-3;
  // Self contact: the width over which a triangle's term fades out across
  // each of its edges, as a fraction of the edge's rest length (δ_e).
  double edge_blend = 0.25;
  // Self-contact pairs: triangles whose box, inflated by max_depth + the
  // widest δ_e + this (m), holds the vertex (the terms vanish beyond
  // max_depth + δ_e, so 0 misses none).
  double candidate_margin = 0.0;
  // Self contact: surface edge rings around a vertex whose triangles it never
  // touches.
  int exclusion_rings = 2;
  // Vertices against the surface's own triangles.
  bool self_contact = true;

  bool IsValid(std::string* why) const;
};

// The penalty energy of penetration p ≥ 0 for k·A = `scale`, and its first
// and second derivatives with respect to p.
struct Penalty {
  double energy = 0.0, first = 0.0, second = 0.0;
};
Penalty CubicPenalty(double penetration, double scale);
// The self-contact profile: the cubic penalty tapered to zero at max_depth,
// E = scale · p³/3 · (1 − (p/D)²)³ for 0 < p < D, else 0 (C² at 0 and at D).
Penalty TaperedPenalty(double penetration, double scale, double max_depth);
// The C² blend S(t) of the self-contact term across a triangle's edge: 0 for
// t ≤ −1, 1 for t ≥ 1, the quintic smooth step between (S(t) + S(−t) = 1).
double BlendWeight(double t);

// One vertex–triangle term (self contact). Dofs: x_v, x_a, x_b, x_c.
struct PointTriangleTerm {
  bool active = false;
  double penetration = 0.0;  // m
  // Blended self-contact term: v's projection lies inside the triangle
  // (every s_k ≥ 0), not only in the margin its term fades out over.
  bool over_triangle = true;
  double energy = 0.0;       // J
  Eigen::Matrix<double, 12, 1> gradient = Eigen::Matrix<double, 12, 1>::Zero();   // ∂E/∂x
  Eigen::Matrix<double, 12, 12> hessian = Eigen::Matrix<double, 12, 12>::Zero();  // PSD
};
// `scale` = k·A_v. With project = false the exact Hessian is returned.
PointTriangleTerm PointTrianglePenalty(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                       const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                       double scale, double max_depth, bool project = true);
// The penalty of vertex v through one feature of triangle (a, b, c) it is
// closest to: region 0 = the face (p = −d, d the signed plane distance),
// 1..3 = vertex a/b/c (p = |v − x_k|), 4..6 = edge ab/bc/ca (p = distance to
// the edge's line). The caller decides that v is inside (pseudo-normals);
// inactive when p ≤ 0.
PointTriangleTerm FeaturePenalty(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                 const Eigen::Vector3d& b, const Eigen::Vector3d& c, int region,
                                 double scale, bool project = true);
// The smooth vertex–triangle self-contact term (see the file comment):
// E = scale · TaperedPenalty(p) · Π_k S(s_k/δ_k) with p = −d (d the signed
// distance of v to the plane of (a, b, c)) and s_k the signed in-plane
// distance of v's projection to edge k (ab, bc, ca), > 0 inside the triangle.
// `blend` = (δ_ab, δ_bc, δ_ca) > 0 (m). Exact gradient and Hessian (nested
// forward-mode differentiation), projected on its non-negative eigenvalues
// when asked. Inactive (all zero) outside its support.
PointTriangleTerm BlendedPointTrianglePenalty(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                              const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                              double scale, double max_depth,
                                              const Eigen::Vector3d& blend, bool project = true);
// Whether that term is non-zero: 0 < p < max_depth and s_k > −δ_k for every
// edge (p and (s_ab, s_bc, s_ca) are written where non-null).
bool BlendedPointTriangleSupport(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                 const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                 double max_depth, const Eigen::Vector3d& blend,
                                 double* penetration, Eigen::Vector3d* edge_distance);
// Signed distance d of v to the plane of (a, b, c) and its gradient (12).
double PlaneDistance(const Eigen::Vector3d& v, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                     const Eigen::Vector3d& c, Eigen::Matrix<double, 12, 1>* gradient);

// A rigid triangle mesh in its own frame.
class RigidMesh {
 public:
  // vertices: #v × 3 (m), triangles: #t × 3 counter-clockwise seen from
  // outside. Throws std::invalid_argument on bad indices, non-finite or
  // degenerate input.
  RigidMesh(std::string name, Eigen::Matrix<double, Eigen::Dynamic, 3> vertices,
            Eigen::Matrix<int, Eigen::Dynamic, 3> triangles);

  const std::string& name() const { return name_; }
  bool closed() const { return closed_; }
  const Eigen::Matrix<double, Eigen::Dynamic, 3>& vertices() const { return vertices_; }
  const Eigen::Matrix<int, Eigen::Dynamic, 3>& triangles() const { return triangles_; }

  struct Distance {
    bool valid = false;        // False: open mesh and the closest point is on its boundary.
    double phi = 0.0;          // Signed distance, m (> 0 outside).
    Eigen::Vector3d gradient = Eigen::Vector3d::Zero();  // ∂φ/∂y
    Eigen::Matrix3d hessian = Eigen::Matrix3d::Zero();   // ∂²φ/∂y²
  };
  // Signed distance of y (object frame) to the surface.
  Distance SignedDistance(const Eigen::Vector3d& y) const;
  // Axis-aligned box of the vertices (object frame).
  const Eigen::AlignedBox3d& box() const { return box_; }
  // A third of the area of the triangles around vertex i, m².
  double vertex_area(int i) const { return vertex_area_[i]; }

 private:
  std::string name_;
  Eigen::Matrix<double, Eigen::Dynamic, 3> vertices_;
  Eigen::Matrix<int, Eigen::Dynamic, 3> triangles_;
  std::vector<Eigen::Vector3d> face_normals_, vertex_normals_;
  std::vector<std::array<Eigen::Vector3d, 3>> edge_normals_;  // Per triangle edge (ab, bc, ca).
  std::vector<std::array<bool, 3>> edge_boundary_;
  std::vector<char> vertex_boundary_;
  std::vector<double> vertex_area_;
  Eigen::AlignedBox3d box_;
  bool closed_ = true;
};

// Reads a Wavefront OBJ (v and f lines; polygons fanned into triangles;
// texture/normal indices ignored) scaled by `scale` (e.g. 1e-3 for mm).
// Throws std::invalid_argument naming the line.
RigidMesh ReadObj(const std::string& path, double scale = 1.0);

// A rigid mesh placed in the model frame.
struct Obstacle {
  const RigidMesh* mesh = nullptr;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();  // model_from_object
  // Also the mesh's own vertices against the deformable surface's triangles
  // (off for the derived teeth, which copy the lips' back surface).
  bool vertices_against_surface = true;
  // Surface nodes (sorted) that never touch this mesh (e.g. inside it at rest); may be null.
  const std::vector<int>* ignored_nodes = nullptr;
};

// One Hessian contribution: up to 4 nodes, the 3·count × 3·count block.
struct HessianBlock {
  std::array<int, 4> nodes{};
  int count = 0;
  Eigen::Matrix<double, 12, 12> h = Eigen::Matrix<double, 12, 12>::Zero();
};

struct ContactEvaluation {
  double energy = 0.0;           // J
  int active = 0;                // Terms with p > 0.
  double max_penetration = 0.0;  // m
  int object_vertex_active = 0;  // Of `active`: (rigid vertex, skin triangle) terms.
};

class SurfaceContact {
 public:
  // `triangles`: the deformable surface (node indices of `mesh`, outward
  // oriented). Throws std::invalid_argument.
  SurfaceContact(const mesh::TetMesh& mesh, const mesh::TriangleMatrix& triangles,
                 ContactOptions options);

  const ContactOptions& options() const { return options_; }
  // The rigid meshes for the next evaluations (must outlive them).
  void SetObstacles(std::vector<Obstacle> obstacles) { obstacles_ = std::move(obstacles); }
  // Stores the self-contact pairs near x for inspection (candidates());
  // Evaluate finds its own pairs from the x it is given.
  void UpdateCandidates(const mesh::NodeMatrix& x);
  // Energy at x; adds ∂E/∂x to *gradient (#nodes × 3) and appends Hessian
  // blocks when non-null: PSD-projected, or exact with project = false.
  ContactEvaluation Evaluate(const mesh::NodeMatrix& x, mesh::NodeMatrix* gradient,
                             std::vector<HessianBlock>* hessian, bool project = true) const;
  // Every (vertex, triangle) self-contact pair of the last UpdateCandidates.
  const std::vector<std::pair<int, int>>& candidates() const { return candidates_; }
  const std::vector<int>& vertices() const { return vertices_; }
  double vertex_area(int node) const { return area_[node]; }

 private:
  std::vector<std::pair<int, int>> RawCandidates(const mesh::NodeMatrix& x) const;
  // RawCandidates less the pairs excluded at rest (empty without self contact).
  std::vector<std::pair<int, int>> SelfPairs(const mesh::NodeMatrix& x) const;
  // The obstacle's vertices against the surface triangles (adds to *out).
  void EvaluateObjectVertices(const Obstacle& obstacle, const mesh::NodeMatrix& x,
                              mesh::NodeMatrix* gradient, std::vector<HessianBlock>* hessian,
                              bool project, ContactEvaluation* out) const;
  // Triangle t's box at x inflated by everything its blended term reaches
  // (max_depth off its plane, the blend margins in it, candidate_margin);
  // empty when t is degenerate at x.
  Eigen::AlignedBox3d ReachBox(const mesh::NodeMatrix& x, int t) const;

  const mesh::TetMesh& mesh_;
  mesh::TriangleMatrix triangles_;
  ContactOptions options_;
  std::vector<int> vertices_;            // Surface nodes, sorted.
  std::vector<double> area_;             // Per node (0 off the surface), m².
  std::vector<std::vector<int>> nearby_; // Per surface node: nodes within the exclusion rings (sorted).
  std::vector<std::pair<int, int>> excluded_at_rest_;  // Sorted (vertex, triangle).
  std::vector<std::pair<int, int>> candidates_;
  std::vector<Eigen::Vector3d> blend_;   // Per triangle: δ of edges ab, bc, ca (m).
  double max_blend_ = 0.0;
  std::vector<Obstacle> obstacles_;
};

}  // namespace physeme::contact
