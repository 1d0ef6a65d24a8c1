#include "contact/contact.h"

#include <Eigen/Eigenvalues>
#include <unsupported/Eigen/AutoDiff>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>
#include <unordered_map>

namespace physeme::contact {
namespace {

using Vec12 = Eigen::Matrix<double, 12, 1>;
using Mat12 = Eigen::Matrix<double, 12, 12>;

// ∇d of d = n̂·(v − a), n̂ = u/|u|, u = (b − a) × (c − a), for any scalar
// type (instantiated with an autodiff scalar to get the exact Hessian):
//   ∇_v d = n̂, ∇_b d = (c − a) × g, ∇_c d = g × (b − a), ∇_a d = −(sum of the others),
// with g = ∂d/∂u = (e − d n̂)/|u|, e = v − a.
template <typename S>
Eigen::Matrix<S, 12, 1> PlaneDistanceGradient(const Eigen::Matrix<S, 12, 1>& q, S* distance) {
  using V3 = Eigen::Matrix<S, 3, 1>;
  const V3 v = q.template segment<3>(0), a = q.template segment<3>(3),
           b = q.template segment<3>(6), c = q.template segment<3>(9);
  const V3 u = (b - a).cross(c - a);
  const S w = sqrt(u.squaredNorm());
  const V3 n = u / w;
  const V3 e = v - a;
  const S d = n.dot(e);
  const V3 g = (e - d * n) / w;
  Eigen::Matrix<S, 12, 1> out;
  const V3 gb = (c - a).cross(g), gc = g.cross(b - a);
  out.template segment<3>(0) = n;
  out.template segment<3>(6) = gb;
  out.template segment<3>(9) = gc;
  out.template segment<3>(3) = -n - gb - gc;
  if (distance) *distance = d;
  return out;
}

// ∇p of the penetration p of vertex v through the feature `region` of
// triangle (a, b, c) (0 face: p = −d; 1..3 vertex a/b/c: p = |v − x_k|;
// 4..6 edge ab/bc/ca: p = distance of v to the edge's line), any scalar type.
template <typename S>
Eigen::Matrix<S, 12, 1> PenetrationGradient(const Eigen::Matrix<S, 12, 1>& q, int region, S* pen) {
  using V3 = Eigen::Matrix<S, 3, 1>;
  Eigen::Matrix<S, 12, 1> out = Eigen::Matrix<S, 12, 1>::Zero();
  if (region == 0) {
    S d;
    out = -PlaneDistanceGradient<S>(q, &d);
    *pen = -d;
    return out;
  }
  const V3 v = q.template segment<3>(0);
  if (region <= 3) {
    const V3 w = v - q.template segment<3>(3 * region);
    const S r = sqrt(w.squaredNorm());
    const V3 m = w / r;
    out.template segment<3>(0) = m;
    out.template segment<3>(3 * region) = -m;
    *pen = r;
    return out;
  }
  const int i = 1 + (region - 4), j = 1 + (region - 3) % 3;
  const V3 xi = q.template segment<3>(3 * i), xj = q.template segment<3>(3 * j);
  const V3 u = xj - xi;
  const S s = (v - xi).dot(u) / u.squaredNorm();
  const V3 w = v - xi - s * u;
  const S r = sqrt(w.squaredNorm());
  const V3 m = w / r;
  out.template segment<3>(0) = m;
  out.template segment<3>(3 * i) = -(S(1) - s) * m;
  out.template segment<3>(3 * j) = -s * m;
  *pen = r;
  return out;
}

template <int N>
Eigen::Matrix<double, N, N> ProjectPsd(const Eigen::Matrix<double, N, N>& h) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, N, N>> eig(0.5 * (h + h.transpose()));
  Eigen::Matrix<double, N, 1> lambda = eig.eigenvalues().cwiseMax(0.0);
  return eig.eigenvectors() * lambda.asDiagonal() * eig.eigenvectors().transpose();
}

double Value(double x) { return x; }
template <typename T>
double Value(const Eigen::AutoDiffScalar<T>& x) {
  return Value(x.value());
}

// C² smooth step over t ∈ [−1, 1]: 0 below, 1 above, S(t) + S(−t) = 1.
template <typename S>
S SmoothStep(const S& t) {
  if (Value(t) <= -1.0) return S(0.0);
  if (Value(t) >= 1.0) return S(1.0);
  const S u = 0.5 * (t + 1.0);
  return u * u * u * (10.0 + u * (-15.0 + 6.0 * u));
}

// The geometry of the blended vertex–triangle term: d = signed distance of v
// to the plane of (a, b, c), s_k = signed in-plane distance of v's projection
// to edge k (ab, bc, ca; > 0 towards the triangle's inside).
template <typename S>
void BlendGeometry(const Eigen::Matrix<S, 12, 1>& q, S* d, S s[3]) {
  using V3 = Eigen::Matrix<S, 3, 1>;
  const V3 v = q.template segment<3>(0);
  const V3 x[3] = {q.template segment<3>(3), q.template segment<3>(6), q.template segment<3>(9)};
  const V3 u = (x[1] - x[0]).cross(x[2] - x[0]);
  const V3 n = u / sqrt(u.squaredNorm());
  *d = n.dot(v - x[0]);
  for (int k = 0; k < 3; ++k) {
    const V3 e = x[(k + 1) % 3] - x[k];
    s[k] = e.cross(v - x[k]).dot(n) / sqrt(e.squaredNorm());
  }
}

// E = scale · p³/3 · τ(p/D) · Π_k S(s_k/δ_k), p = −d, τ(r) = (1 − r²)³.
template <typename S>
S BlendedEnergy(const Eigen::Matrix<S, 12, 1>& q, double scale, double max_depth,
                const Eigen::Vector3d& blend) {
  S d, s[3];
  BlendGeometry<S>(q, &d, s);
  const S p = -d;
  const S r = p / max_depth;
  const S taper = (1.0 - r * r) * (1.0 - r * r) * (1.0 - r * r);
  S e = (scale / 3.0) * p * p * p * taper;
  for (int k = 0; k < 3; ++k) e *= SmoothStep<S>(s[k] / blend(k));
  return e;
}

// Closest point on triangle (a, b, c) to p (Ericson, Real-Time Collision
// Detection §5.1.5). region: 0 face, 1..3 vertex a/b/c, 4..6 edge ab/bc/ca.
Eigen::Vector3d ClosestOnTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                  const Eigen::Vector3d& b, const Eigen::Vector3d& c, int* region) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return *region = 1, a;
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return *region = 2, b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    *region = 4;
    return a + (d1 / (d1 - d3)) * ab;
  }
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return *region = 3, c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    *region = 6;
    return a + (d2 / (d2 - d6)) * ac;
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    *region = 5;
    return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
  }
  const double denom = 1.0 / (va + vb + vc);
  *region = 0;
  return a + ab * (vb * denom) + ac * (vc * denom);
}

struct CellKey {
  long x, y, z;
  bool operator==(const CellKey& o) const { return x == o.x && y == o.y && z == o.z; }
};
struct CellHash {
  size_t operator()(const CellKey& k) const {
    return static_cast<size_t>(k.x * 73856093L ^ k.y * 19349663L ^ k.z * 83492791L);
  }
};

// The closest of the candidate triangle features offered to it. Ties (a point
// over an edge between coplanar faces) go to the face (region 0).
struct ClosestFeature {
  double distance2 = std::numeric_limits<double>::infinity();
  int triangle = -1;
  int region = 0;  // ClosestOnTriangle's region.
  Eigen::Vector3d point = Eigen::Vector3d::Zero();

  void Offer(int t, const Eigen::Vector3d& c, int r, double r2) {
    const bool tie = std::isfinite(distance2) && std::abs(r2 - distance2) <= 1e-12 * distance2;
    if ((r2 < distance2 && !tie) || (tie && r == 0 && region != 0)) {
      distance2 = r2;
      triangle = t;
      region = r;
      point = c;
    }
  }
};

}  // namespace

bool ContactOptions::IsValid(std::string* why) const {
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (!(stiffness > 0.0 && std::isfinite(stiffness))) return fail("stiffness must be > 0");
  if (!(max_depth > 0.0 && std::isfinite(max_depth))) return fail("max_depth must be > 0");
  if (!(candidate_margin >= 0.0 && std::isfinite(candidate_margin)))
    return fail("candidate_margin must be ≥ 0");
  if (exclusion_rings < 1) return fail("exclusion_rings must be ≥ 1");
  if (!(edge_blend > 0.0 && edge_blend <= 1.0)) return fail("edge_blend must be in (0, 1]");
  return true;
}

Penalty CubicPenalty(double p, double scale) {
  Penalty out;
  if (p <= 0.0) return out;
  out.energy = scale * p * p * p / 3.0;
  out.first = scale * p * p;
  out.second = 2.0 * scale * p;
  return out;
}

Penalty TaperedPenalty(double p, double scale, double max_depth) {
  Penalty out;
  if (!(p > 0.0) || !(p < max_depth)) return out;
  const double r = p / max_depth, w = 1.0 - r * r;
  const double taper = w * w * w, taper1 = -6.0 * r * w * w / max_depth,
               taper2 = (-6.0 * w * w + 24.0 * r * r * w) / (max_depth * max_depth);
  const Penalty c = CubicPenalty(p, scale);
  out.energy = c.energy * taper;
  out.first = c.first * taper + c.energy * taper1;
  out.second = c.second * taper + 2.0 * c.first * taper1 + c.energy * taper2;
  return out;
}

double BlendWeight(double t) { return SmoothStep<double>(t); }

bool BlendedPointTriangleSupport(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                 const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                 double max_depth, const Eigen::Vector3d& blend,
                                 double* penetration, Eigen::Vector3d* edge_distance) {
  Vec12 q;
  q << v, a, b, c;
  if (!((b - a).cross(c - a).squaredNorm() > 0.0)) return false;
  double d, s[3];
  BlendGeometry<double>(q, &d, s);
  if (penetration) *penetration = -d;
  if (edge_distance) *edge_distance = Eigen::Vector3d(s[0], s[1], s[2]);
  if (!(-d > 0.0 && -d < max_depth)) return false;
  for (int k = 0; k < 3; ++k)
    if (!(s[k] > -blend(k))) return false;
  return true;
}

namespace {

// The blended term up to derivative `order` (0: energy, 1: + gradient, 2: +
// Hessian, projected when asked); the others stay zero.
PointTriangleTerm BlendedTerm(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                              const Eigen::Vector3d& b, const Eigen::Vector3d& c, double scale,
                              double max_depth, const Eigen::Vector3d& blend, int order,
                              bool project) {
  PointTriangleTerm out;
  double p = 0.0;
  Eigen::Vector3d edge_distance;
  if (!BlendedPointTriangleSupport(v, a, b, c, max_depth, blend, &p, &edge_distance)) return out;
  Vec12 qd;
  qd << v, a, b, c;
  using AD1 = Eigen::AutoDiffScalar<Vec12>;
  if (order == 0) {
    out.energy = BlendedEnergy<double>(qd, scale, max_depth, blend);
  } else if (order == 1) {
    Eigen::Matrix<AD1, 12, 1> q;
    for (int i = 0; i < 12; ++i) q(i) = AD1(qd(i), 12, i);
    const AD1 e = BlendedEnergy<AD1>(q, scale, max_depth, blend);
    out.energy = e.value();
    out.gradient = e.derivatives();
  } else {
    // Exact gradient and Hessian by nested forward-mode differentiation.
    using AD2 = Eigen::AutoDiffScalar<Eigen::Matrix<AD1, 12, 1>>;
    Eigen::Matrix<AD2, 12, 1> q;
    for (int i = 0; i < 12; ++i) {
      q(i).value() = AD1(qd(i), 12, i);
      q(i).derivatives() = Eigen::Matrix<AD1, 12, 1>::Constant(AD1(0.0, Vec12::Zero()));
      q(i).derivatives()(i) = AD1(1.0, Vec12::Zero());
    }
    const AD2 e = BlendedEnergy<AD2>(q, scale, max_depth, blend);
    Mat12 h;
    for (int i = 0; i < 12; ++i) h.row(i) = e.derivatives()(i).derivatives().transpose();
    h = 0.5 * (h + h.transpose());
    out.energy = e.value().value();
    out.gradient = e.value().derivatives();
    out.hessian = project ? ProjectPsd<12>(h) : h;
  }
  if (!(out.energy > 0.0) || !std::isfinite(out.energy)) return {};
  out.active = true;
  out.penetration = p;
  out.over_triangle = edge_distance.minCoeff() >= 0.0;
  return out;
}

}  // namespace

PointTriangleTerm BlendedPointTrianglePenalty(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                              const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                              double scale, double max_depth,
                                              const Eigen::Vector3d& blend, bool project) {
  if (!(max_depth > 0.0) || !(blend.minCoeff() > 0.0))
    throw std::invalid_argument("BlendedPointTrianglePenalty: max_depth and blend must be > 0");
  return BlendedTerm(v, a, b, c, scale, max_depth, blend, 2, project);
}

double PlaneDistance(const Eigen::Vector3d& v, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                     const Eigen::Vector3d& c, Vec12* gradient) {
  Vec12 q;
  q << v, a, b, c;
  double d = 0.0;
  Vec12 g = PlaneDistanceGradient<double>(q, &d);
  if (gradient) *gradient = g;
  return d;
}

PointTriangleTerm FeaturePenalty(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                 const Eigen::Vector3d& b, const Eigen::Vector3d& c, int region,
                                 double scale, bool project) {
  PointTriangleTerm out;
  if (region < 0 || region > 6) throw std::invalid_argument("FeaturePenalty: region must be in [0, 6]");
  using AD = Eigen::AutoDiffScalar<Vec12>;
  Eigen::Matrix<AD, 12, 1> qa;
  Vec12 qd;
  qd << v, a, b, c;
  for (int i = 0; i < 12; ++i) qa(i) = AD(qd(i), 12, i);
  AD pen_ad;
  // Exact Hessian of p by forward-mode differentiation of its gradient.
  const Eigen::Matrix<AD, 12, 1> grad = PenetrationGradient<AD>(qa, region, &pen_ad);
  const double p = pen_ad.value();
  if (!(p > 0.0) || !std::isfinite(p)) return out;
  Vec12 g;
  Mat12 hp;
  for (int i = 0; i < 12; ++i) {
    g(i) = grad(i).value();
    hp.row(i) = grad(i).derivatives().transpose();
  }
  const Penalty pen = CubicPenalty(p, scale);
  out.active = true;
  out.penetration = p;
  out.energy = pen.energy;
  out.gradient = pen.first * g;
  const Mat12 h = pen.second * g * g.transpose() + pen.first * 0.5 * (hp + hp.transpose());
  out.hessian = project ? ProjectPsd<12>(h) : h;
  return out;
}

PointTriangleTerm PointTrianglePenalty(const Eigen::Vector3d& v, const Eigen::Vector3d& a,
                                       const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                       double scale, double max_depth, bool project) {
  const Eigen::Vector3d u = (b - a).cross(c - a);
  const double w = u.norm();
  if (!(w > 0.0)) return {};
  const Eigen::Vector3d n = u / w;
  const double d = n.dot(v - a);
  if (!(d < 0.0 && d > -max_depth)) return {};
  // Inside test on the projection (barycentric signs).
  const Eigen::Vector3d q = v - d * n;
  if (n.dot((b - a).cross(q - a)) < 0.0 || n.dot((c - b).cross(q - b)) < 0.0 ||
      n.dot((a - c).cross(q - c)) < 0.0)
    return {};
  return FeaturePenalty(v, a, b, c, 0, scale, project);
}

// --- rigid meshes ------------------------------------------------------------

RigidMesh::RigidMesh(std::string name, Eigen::Matrix<double, Eigen::Dynamic, 3> vertices,
                     Eigen::Matrix<int, Eigen::Dynamic, 3> triangles)
    : name_(std::move(name)), vertices_(std::move(vertices)), triangles_(std::move(triangles)) {
  const std::string what = "rigid mesh '" + name_ + "'";
  if (vertices_.rows() < 3 || triangles_.rows() < 1)
    throw std::invalid_argument(what + " needs at least 3 vertices and 1 triangle");
  if (!vertices_.allFinite()) throw std::invalid_argument(what + " has non-finite vertices");
  const int nv = static_cast<int>(vertices_.rows());
  const int nt = static_cast<int>(triangles_.rows());
  face_normals_.resize(nt);
  vertex_normals_.assign(nv, Eigen::Vector3d::Zero());
  edge_normals_.resize(nt);
  edge_boundary_.resize(nt);
  vertex_boundary_.assign(nv, 0);
  vertex_area_.assign(nv, 0.0);
  std::map<std::pair<int, int>, std::vector<std::pair<int, int>>> edges;  // (lo, hi) → (tri, edge)
  for (int t = 0; t < nt; ++t) {
    for (int k = 0; k < 3; ++k)
      if (triangles_(t, k) < 0 || triangles_(t, k) >= nv)
        throw std::invalid_argument(what + ": triangle " + std::to_string(t) +
                                    " has vertex index " + std::to_string(triangles_(t, k)) +
                                    " outside [0, " + std::to_string(nv) + ")");
    const Eigen::Vector3d a = vertices_.row(triangles_(t, 0)), b = vertices_.row(triangles_(t, 1)),
                          c = vertices_.row(triangles_(t, 2));
    const Eigen::Vector3d u = (b - a).cross(c - a);
    if (!(u.norm() > 0.0))
      throw std::invalid_argument(what + ": triangle " + std::to_string(t) + " is degenerate");
    face_normals_[t] = u.normalized();
    for (int k = 0; k < 3; ++k) vertex_area_[triangles_(t, k)] += u.norm() / 6.0;
    for (int k = 0; k < 3; ++k) {
      const int i = triangles_(t, k), j = triangles_(t, (k + 1) % 3), l = triangles_(t, (k + 2) % 3);
      const Eigen::Vector3d e1 = (vertices_.row(j) - vertices_.row(i)).normalized();
      const Eigen::Vector3d e2 = (vertices_.row(l) - vertices_.row(i)).normalized();
      const double angle = std::acos(std::clamp(e1.dot(e2), -1.0, 1.0));
      vertex_normals_[i] += angle * face_normals_[t];
      edges[{std::min(i, j), std::max(i, j)}].push_back({t, k});
    }
  }
  for (const auto& [edge, uses] : edges) {
    Eigen::Vector3d n = Eigen::Vector3d::Zero();
    for (const auto& [t, k] : uses) n += face_normals_[t];
    const bool boundary = uses.size() != 2;
    if (boundary) {
      closed_ = false;
      vertex_boundary_[edge.first] = vertex_boundary_[edge.second] = 1;
    }
    for (const auto& [t, k] : uses) {
      edge_normals_[t][k] = n;
      edge_boundary_[t][k] = boundary;
    }
  }
  for (auto& n : vertex_normals_) n.normalize();
  box_ = Eigen::AlignedBox3d();
  for (int i = 0; i < nv; ++i) box_.extend(Eigen::Vector3d(vertices_.row(i).transpose()));
}

RigidMesh::Distance RigidMesh::SignedDistance(const Eigen::Vector3d& y) const {
  Distance out;
  ClosestFeature closest;
  for (int t = 0; t < triangles_.rows(); ++t) {
    int region = 0;
    const Eigen::Vector3d c = ClosestOnTriangle(y, vertices_.row(triangles_(t, 0)).transpose(),
                                                vertices_.row(triangles_(t, 1)).transpose(),
                                                vertices_.row(triangles_(t, 2)).transpose(), &region);
    closest.Offer(t, c, region, (y - c).squaredNorm());
  }
  const int best_t = closest.triangle, best_region = closest.region;
  const Eigen::Vector3d best_point = closest.point;
  Eigen::Vector3d normal;
  bool boundary = false;
  Eigen::Vector3d edge_direction = Eigen::Vector3d::Zero();
  if (best_region == 0) {
    normal = face_normals_[best_t];
  } else if (best_region <= 3) {
    const int v = triangles_(best_t, best_region - 1);
    normal = vertex_normals_[v];
    boundary = vertex_boundary_[v];
  } else {
    const int k = best_region - 4;
    normal = edge_normals_[best_t][k];
    boundary = edge_boundary_[best_t][k];
    edge_direction = (vertices_.row(triangles_(best_t, (k + 1) % 3)) -
                      vertices_.row(triangles_(best_t, k)))
                         .transpose()
                         .normalized();
  }
  if (boundary && !closed_) return out;
  const Eigen::Vector3d r = y - best_point;
  const double dist = r.norm();
  out.valid = true;
  if (best_region == 0 || dist < 1e-12) {
    // Plane of the face: φ = n·(y − c), no curvature.
    out.phi = normal.dot(r);
    out.gradient = normal;
    return out;
  }
  const double sign = normal.dot(r) >= 0.0 ? 1.0 : -1.0;
  const Eigen::Vector3d m = r / dist;
  out.phi = sign * dist;
  out.gradient = sign * m;
  Eigen::Matrix3d p = Eigen::Matrix3d::Identity() - m * m.transpose();
  if (best_region > 3) p -= edge_direction * edge_direction.transpose();
  out.hessian = sign * p / dist;
  return out;
}

RigidMesh ReadObj(const std::string& path, double scale) {
  std::ifstream in(path);
  if (!in) throw std::invalid_argument("cannot open OBJ file " + path);
  if (!(scale > 0.0 && std::isfinite(scale)))
    throw std::invalid_argument("OBJ scale must be > 0");
  std::vector<Eigen::Vector3d> v;
  std::vector<Eigen::Vector3i> f;
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    std::istringstream s(line);
    std::string tag;
    if (!(s >> tag)) continue;
    auto where = [&] { return path + ":" + std::to_string(number); };
    if (tag == "v") {
      Eigen::Vector3d p;
      if (!(s >> p(0) >> p(1) >> p(2)) || !p.allFinite())
        throw std::invalid_argument(where() + ": a vertex needs 3 finite numbers");
      v.push_back(scale * p);
    } else if (tag == "f") {
      std::vector<int> poly;
      std::string token;
      while (s >> token) {
        const int index = std::stoi(token.substr(0, token.find('/')));
        poly.push_back(index > 0 ? index - 1 : static_cast<int>(v.size()) + index);
      }
      if (poly.size() < 3) throw std::invalid_argument(where() + ": a face needs ≥ 3 vertices");
      for (size_t k = 1; k + 1 < poly.size(); ++k) f.emplace_back(poly[0], poly[k], poly[k + 1]);
    }
  }
  Eigen::Matrix<double, Eigen::Dynamic, 3> vertices(v.size(), 3);
  Eigen::Matrix<int, Eigen::Dynamic, 3> triangles(f.size(), 3);
  for (size_t i = 0; i < v.size(); ++i) vertices.row(i) = v[i].transpose();
  for (size_t i = 0; i < f.size(); ++i) triangles.row(i) = f[i].transpose();
  std::string name = path.substr(path.find_last_of('/') + 1);
  return RigidMesh(name, std::move(vertices), std::move(triangles));
}

// --- the deformable surface ---------------------------------------------------

SurfaceContact::SurfaceContact(const mesh::TetMesh& mesh, const mesh::TriangleMatrix& triangles,
                               ContactOptions options)
    : mesh_(mesh), triangles_(triangles), options_(options) {
  std::string why;
  if (!options_.IsValid(&why)) throw std::invalid_argument("ContactOptions: " + why);
  const int n = mesh.num_nodes();
  area_.assign(n, 0.0);
  std::vector<std::vector<int>> neighbors(n);
  const mesh::NodeMatrix& rest = mesh.rest_positions();
  for (int t = 0; t < triangles_.rows(); ++t) {
    for (int k = 0; k < 3; ++k)
      if (triangles_(t, k) < 0 || triangles_(t, k) >= n)
        throw std::invalid_argument("contact surface triangle " + std::to_string(t) +
                                    " has node " + std::to_string(triangles_(t, k)) +
                                    " outside the mesh");
    const Eigen::Vector3d a = rest.row(triangles_(t, 0)), b = rest.row(triangles_(t, 1)),
                          c = rest.row(triangles_(t, 2));
    const double area = 0.5 * (b - a).cross(c - a).norm();
    for (int k = 0; k < 3; ++k) {
      area_[triangles_(t, k)] += area / 3.0;
      neighbors[triangles_(t, k)].push_back(triangles_(t, (k + 1) % 3));
      neighbors[triangles_(t, k)].push_back(triangles_(t, (k + 2) % 3));
    }
  }
  std::vector<char> on_surface(n, 0);
  for (int t = 0; t < triangles_.rows(); ++t)
    for (int k = 0; k < 3; ++k) on_surface[triangles_(t, k)] = 1;
  for (int i = 0; i < n; ++i)
    if (on_surface[i]) vertices_.push_back(i);
  // Rings around each vertex (breadth first over surface edges).
  nearby_.assign(n, {});
  std::vector<int> mark(n, -1);
  for (int v : vertices_) {
    std::vector<int> frontier{v}, all{v};
    mark[v] = v;
    for (int ring = 0; ring < options_.exclusion_rings; ++ring) {
      std::vector<int> next;
      for (int u : frontier)
        for (int w : neighbors[u])
          if (mark[w] != v) {
            mark[w] = v;
            next.push_back(w);
            all.push_back(w);
          }
      frontier = std::move(next);
    }
    std::sort(all.begin(), all.end());
    nearby_[v] = std::move(all);
  }
  // Blend widths per triangle edge (rest lengths) and the widest.
  blend_.resize(triangles_.rows());
  for (int t = 0; t < triangles_.rows(); ++t)
    for (int k = 0; k < 3; ++k) {
      const double length =
          (rest.row(triangles_(t, (k + 1) % 3)) - rest.row(triangles_(t, k))).norm();
      if (!(length > 0.0))
        throw std::invalid_argument("contact surface triangle " + std::to_string(t) +
                                    " is degenerate at rest");
      blend_[t](k) = options_.edge_blend * length;
      max_blend_ = std::max(max_blend_, blend_[t](k));
    }
  // Pairs that would count at rest are the surface's own shape, never contact.
  if (options_.self_contact) {
    for (const auto& [v, t] : RawCandidates(rest))
      if (BlendedPointTriangleSupport(rest.row(v).transpose(), rest.row(triangles_(t, 0)).transpose(),
                                      rest.row(triangles_(t, 1)).transpose(),
                                      rest.row(triangles_(t, 2)).transpose(), options_.max_depth,
                                      blend_[t], nullptr, nullptr))
        excluded_at_rest_.emplace_back(v, t);
    std::sort(excluded_at_rest_.begin(), excluded_at_rest_.end());
  }
}

Eigen::AlignedBox3d SurfaceContact::ReachBox(const mesh::NodeMatrix& x, int t) const {
  // The triangle's box at x, inflated by everything its term can reach:
  // max_depth off its plane, and in the plane the corners of the region
  // {s_k > −δ_k}, which lie |δ_i e_j + δ_j e_i| / sin θ from the corner
  // (θ the corner's angle, e_i, e_j unit vectors along its edges, δ_i, δ_j
  // the blend widths of those edges).
  Eigen::AlignedBox3d box;
  Eigen::Vector3d corner[3];
  for (int k = 0; k < 3; ++k) {
    corner[k] = x.row(triangles_(t, k)).transpose();
    box.extend(corner[k]);
  }
  double reach = 0.0;
  for (int k = 0; k < 3; ++k) {
    // Edges at corner k: edge k (to k + 1) and edge k − 1 (from k − 1).
    const Eigen::Vector3d e1 = corner[(k + 1) % 3] - corner[k], e2 = corner[(k + 2) % 3] - corner[k];
    const double l1 = e1.norm(), l2 = e2.norm();
    const double sine = e1.cross(e2).norm() / (l1 * l2);
    const double d1 = blend_[t]((k + 2) % 3), d2 = blend_[t](k);  // widths of edges (k−1) and k
    const double r = (d1 * e1 / l1 + d2 * e2 / l2).norm() / sine;
    reach = std::max(reach, std::isfinite(r) ? r : std::numeric_limits<double>::infinity());
  }
  const double inflate = options_.max_depth + reach + options_.candidate_margin;
  if (!std::isfinite(inflate)) return Eigen::AlignedBox3d();  // Degenerate at x: no term.
  box.min().array() -= inflate;
  box.max().array() += inflate;
  return box;
}

std::vector<std::pair<int, int>> SurfaceContact::RawCandidates(const mesh::NodeMatrix& x) const {
  std::vector<std::pair<int, int>> out;
  if (triangles_.rows() == 0) return out;
  // Each triangle's box at x, inflated by everything its term can reach:
  // max_depth off its plane, and in the plane the corners of the region
  // {s_k > −δ_k}, which lie |δ_i e_j + δ_j e_i| / sin θ from the corner
  // (θ the corner's angle, e_i, e_j unit vectors along its edges, δ_i, δ_j
  // the blend widths of those edges).
  // Grid cells of the median box size. The median, not the mean: one box
  // blown up by a diverging Newton iterate (a triangle stretched to metres,
  // a sliver whose corner reach is long) would set a mean cell far off the
  // rest's size. Boxes spanning more than kMaxCellsPerBox cells are not put
  // in the grid but tested against every vertex, so the grid holds
  // O(#triangles) entries whatever x is (an earlier rule inserted such a box
  // into every cell it spans and ran a worker out of memory).
  constexpr double kMaxCellsPerBox = 512.0;
  std::vector<Eigen::AlignedBox3d> boxes(triangles_.rows());
  std::vector<double> sizes;
  sizes.reserve(triangles_.rows());
  for (int t = 0; t < triangles_.rows(); ++t) {
    boxes[t] = ReachBox(x, t);
    if (!boxes[t].isEmpty()) sizes.push_back(boxes[t].sizes().maxCoeff());
  }
  if (sizes.empty()) return out;
  std::nth_element(sizes.begin(), sizes.begin() + sizes.size() / 2, sizes.end());
  const double cell = sizes[sizes.size() / 2];
  if (!(cell > 0.0) || !std::isfinite(cell)) return out;
  auto key = [cell](const Eigen::Vector3d& p) {
    return CellKey{static_cast<long>(std::floor(p.x() / cell)),
                   static_cast<long>(std::floor(p.y() / cell)),
                   static_cast<long>(std::floor(p.z() / cell))};
  };
  std::unordered_map<CellKey, std::vector<int>, CellHash> grid;
  std::vector<int> oversized;
  for (int t = 0; t < triangles_.rows(); ++t) {
    if (boxes[t].isEmpty()) continue;
    const Eigen::Array3d span = (boxes[t].sizes() / cell).array().floor() + 2.0;
    if (span.prod() > kMaxCellsPerBox) {
      oversized.push_back(t);
      continue;
    }
    const CellKey lo = key(boxes[t].min());
    const CellKey hi = key(boxes[t].max());
    for (long i = lo.x; i <= hi.x; ++i)
      for (long j = lo.y; j <= hi.y; ++j)
        for (long k = lo.z; k <= hi.z; ++k) grid[{i, j, k}].push_back(t);
  }
  for (int v : vertices_) {
    const Eigen::Vector3d p = x.row(v).transpose();
    const std::vector<int>& near = nearby_[v];
    auto consider = [&](int t) {
      if (!boxes[t].contains(p)) return;
      for (int k = 0; k < 3; ++k)
        if (std::binary_search(near.begin(), near.end(), triangles_(t, k))) return;
      out.emplace_back(v, t);
    };
    auto it = grid.find(key(p));
    if (it != grid.end())
      for (int t : it->second) consider(t);
    for (int t : oversized) consider(t);
  }
  return out;
}

std::vector<std::pair<int, int>> SurfaceContact::SelfPairs(const mesh::NodeMatrix& x) const {
  std::vector<std::pair<int, int>> out;
  if (!options_.self_contact) return out;
  for (const auto& pair : RawCandidates(x))
    if (!std::binary_search(excluded_at_rest_.begin(), excluded_at_rest_.end(), pair))
      out.push_back(pair);
  return out;
}

void SurfaceContact::UpdateCandidates(const mesh::NodeMatrix& x) { candidates_ = SelfPairs(x); }

ContactEvaluation SurfaceContact::Evaluate(const mesh::NodeMatrix& x, mesh::NodeMatrix* gradient,
                                           std::vector<HessianBlock>* hessian, bool project) const {
  if (x.rows() != mesh_.num_nodes() || !x.allFinite())
    throw std::invalid_argument("SurfaceContact::Evaluate: x must be #nodes × 3 and finite");
  ContactEvaluation out;
  const double k = options_.stiffness;
  // Self contact: every pair whose blended term has support at x (found
  // from x itself, so the energy is a function of x alone).
  for (const auto& [v, t] : SelfPairs(x)) {
    const std::array<int, 4> nodes{v, triangles_(t, 0), triangles_(t, 1), triangles_(t, 2)};
    const Eigen::Vector3d p = x.row(v).transpose(), a = x.row(nodes[1]).transpose(),
                          b = x.row(nodes[2]).transpose(), c = x.row(nodes[3]).transpose();
    const PointTriangleTerm term = BlendedTerm(p, a, b, c, k * area_[v], options_.max_depth,
                                               blend_[t], hessian ? 2 : gradient ? 1 : 0, project);
    if (!term.active) continue;
    out.energy += term.energy;
    out.active += 1;
    if (term.over_triangle) out.max_penetration = std::max(out.max_penetration, term.penetration);
    if (gradient)
      for (int i = 0; i < 4; ++i) gradient->row(nodes[i]) += term.gradient.segment<3>(3 * i).transpose();
    if (hessian) {
      HessianBlock block;
      block.nodes = nodes;
      block.count = 4;
      block.h = term.hessian;
      hessian->push_back(block);
    }
  }
  for (const Obstacle& obstacle : obstacles_) {
    const RigidMesh& rigid = *obstacle.mesh;
    const Eigen::Isometry3d inverse = obstacle.pose.inverse();
    const Eigen::Matrix3d rotation = obstacle.pose.linear();
    Eigen::AlignedBox3d box = rigid.box();
    box.min().array() -= options_.max_depth;
    box.max().array() += options_.max_depth;
    for (int v : vertices_) {
      if (mesh_.role(v) != mesh::NodeRole::kFree) continue;
      if (obstacle.ignored_nodes &&
          std::binary_search(obstacle.ignored_nodes->begin(), obstacle.ignored_nodes->end(), v))
        continue;
      const Eigen::Vector3d y = inverse * Eigen::Vector3d(x.row(v).transpose());
      if (!box.contains(y)) continue;
      const RigidMesh::Distance d = rigid.SignedDistance(y);
      if (!d.valid || d.phi >= 0.0) continue;
      if (!rigid.closed() && d.phi <= -options_.max_depth) continue;
      const Penalty pen = CubicPenalty(-d.phi, k * area_[v]);
      out.energy += pen.energy;
      out.active += 1;
      out.max_penetration = std::max(out.max_penetration, -d.phi);
      const Eigen::Vector3d g = rotation * d.gradient;
      if (gradient) gradient->row(v) += -pen.first * g.transpose();
      if (hessian) {
        const Eigen::Matrix3d h = pen.second * g * g.transpose() -
                                  pen.first * rotation * d.hessian * rotation.transpose();
        HessianBlock block;
        block.nodes = {v, 0, 0, 0};
        block.count = 1;
        block.h.topLeftCorner<3, 3>() = project ? ProjectPsd<3>(h) : h;
        hessian->push_back(block);
      }
    }
    if (obstacle.vertices_against_surface) EvaluateObjectVertices(obstacle, x, gradient, hessian, project, &out);
  }
  return out;
}

void SurfaceContact::EvaluateObjectVertices(const Obstacle& obstacle, const mesh::NodeMatrix& x,
                                            mesh::NodeMatrix* gradient,
                                            std::vector<HessianBlock>* hessian, bool project,
                                            ContactEvaluation* out) const {
  const RigidMesh& rigid = *obstacle.mesh;
  // The object's vertices in the model frame and their box.
  const int nv = static_cast<int>(rigid.vertices().rows());
  std::vector<Eigen::Vector3d> y(nv);
  Eigen::AlignedBox3d object_box;
  for (int i = 0; i < nv; ++i) {
    y[i] = obstacle.pose * Eigen::Vector3d(rigid.vertices().row(i).transpose());
    object_box.extend(y[i]);
  }
  // Surface triangles with a free node (the others cannot move) whose
  // reach box (everything their blended term can touch) meets the object.
  std::vector<int> near;
  std::vector<Eigen::AlignedBox3d> boxes;
  for (int t = 0; t < triangles_.rows(); ++t) {
    bool moves = false;
    for (int k = 0; k < 3; ++k) moves = moves || mesh_.role(triangles_(t, k)) == mesh::NodeRole::kFree;
    if (!moves) continue;
    const Eigen::AlignedBox3d box = ReachBox(x, t);
    if (box.isEmpty() || !box.intersects(object_box)) continue;
    near.push_back(t);
    boxes.push_back(box);
  }
  if (near.empty()) return;
  const double k = options_.stiffness;
  const int order = hessian ? 2 : gradient ? 1 : 0;
  for (int i = 0; i < nv; ++i) {
    const Eigen::Vector3d& p = y[i];
    const double scale = k * rigid.vertex_area(i);
    for (size_t n = 0; n < near.size(); ++n) {
      if (!boxes[n].contains(p)) continue;
      const int t = near[n];
      const std::array<int, 3> nodes{triangles_(t, 0), triangles_(t, 1), triangles_(t, 2)};
      // The blended vertex–triangle term with the vertex fixed: only the
      // triangle's block of its exact Hessian, projected on its own.
      const PointTriangleTerm term =
          BlendedTerm(p, x.row(nodes[0]).transpose(), x.row(nodes[1]).transpose(),
                      x.row(nodes[2]).transpose(), scale, options_.max_depth, blend_[t], order,
                      /*project=*/false);
      if (!term.active) continue;
      out->energy += term.energy;
      out->active += 1;
      out->object_vertex_active += 1;
      if (term.over_triangle) out->max_penetration = std::max(out->max_penetration, term.penetration);
      if (gradient)
        for (int j = 0; j < 3; ++j)
          gradient->row(nodes[j]) += term.gradient.segment<3>(3 + 3 * j).transpose();
      if (hessian) {
        const Eigen::Matrix<double, 9, 9> h = term.hessian.bottomRightCorner<9, 9>();
        HessianBlock block;
        block.nodes = {nodes[0], nodes[1], nodes[2], 0};
        block.count = 3;
        block.h.topLeftCorner<9, 9>() = project ? ProjectPsd<9>(h) : h;
        hessian->push_back(block);
      }
    }
  }
}

}  // namespace physeme::contact
