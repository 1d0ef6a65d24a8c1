#include "surface.h"

#include <OpenMesh/Core/Mesh/TriMesh_ArrayKernelT.hh>

#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <map>
#include <sstream>
#include <stdexcept>
#include <unordered_map>
#include <vector>

namespace physeme::model {
namespace {

[[noreturn]] void Fail(const std::string& message) { throw std::invalid_argument(message); }

std::string Pair(int a, int b) {
  return "(" + std::to_string(a + 1) + ", " + std::to_string(b + 1) + ")";
}

bool ParseRegion(const std::string& name, Region* region) {
  for (int r = 0; r < kNumRegions; ++r)
    if (name == RegionName(static_cast<Region>(r))) {
      *region = static_cast<Region>(r);
      return true;
    }
  return false;
}

Eigen::Vector3d Vertex(const TriangleSurface& s, int i) { return s.vertices.row(i).transpose(); }

double Orient(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
              const Eigen::Vector3d& d) {
  return (b - a).cross(c - a).dot(d - a);
}

// True when segment pq crosses the interior (or boundary) of triangle abc,
// strictly crossing its plane.
bool SegmentCrossesTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& q,
                            const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                            const Eigen::Vector3d& c) {
  const double dp = Orient(a, b, c, p), dq = Orient(a, b, c, q);
  if (!(dp > 0 && dq < 0) && !(dp < 0 && dq > 0)) return false;
  const double s1 = Orient(p, q, a, b), s2 = Orient(p, q, b, c), s3 = Orient(p, q, c, a);
  return (s1 >= 0 && s2 >= 0 && s3 >= 0) || (s1 <= 0 && s2 <= 0 && s3 <= 0);
}

bool TrianglesIntersect(const std::array<Eigen::Vector3d, 3>& t, const std::array<Eigen::Vector3d, 3>& u) {
  for (int e = 0; e < 3; ++e) {
    if (SegmentCrossesTriangle(t[e], t[(e + 1) % 3], u[0], u[1], u[2])) return true;
    if (SegmentCrossesTriangle(u[e], u[(e + 1) % 3], t[0], t[1], t[2])) return true;
  }
  return false;
}

void CheckSelfIntersections(const TriangleSurface& s, const std::string& name) {
  const int n = static_cast<int>(s.triangles.rows());
  if (n == 0) return;
  const Eigen::Vector3d lo = s.vertices.colwise().minCoeff().transpose();
  const Eigen::Vector3d hi = s.vertices.colwise().maxCoeff().transpose();
  std::vector<Eigen::Vector3d> tlo(n), thi(n);
  double mean_size = 0;
  for (int f = 0; f < n; ++f) {
    Eigen::Vector3d a = Vertex(s, s.triangles(f, 0)), b = Vertex(s, s.triangles(f, 1)),
                    c = Vertex(s, s.triangles(f, 2));
    tlo[f] = a.cwiseMin(b).cwiseMin(c);
    thi[f] = a.cwiseMax(b).cwiseMax(c);
    mean_size += (thi[f] - tlo[f]).maxCoeff();
  }
  mean_size /= n;
  const Eigen::Vector3d extent = (hi - lo).cwiseMax(1e-12);
  // About one triangle per cell, capped so the grid stays small.
  double cell = std::max(mean_size, extent.maxCoeff() / 256.0);
  Eigen::Vector3i dims = ((extent / cell).array().ceil().cast<int>()).cwiseMax(1);
  auto cell_of = [&](const Eigen::Vector3d& p) {
    std::array<int, 3> c;
    for (int a = 0; a < 3; ++a)
      c[a] = std::clamp(static_cast<int>(std::floor((p[a] - lo[a]) / cell)), 0, dims[a] - 1);
    return c;
  };
  std::unordered_map<long long, std::vector<int>> grid;
  auto key = [&](int i, int j, int k) {
    return (static_cast<long long>(k) * dims.y() + j) * dims.x() + i;
  };
  for (int f = 0; f < n; ++f) {
    const auto c0 = cell_of(tlo[f]), c1 = cell_of(thi[f]);
    for (int k = c0[2]; k <= c1[2]; ++k)
      for (int j = c0[1]; j <= c1[1]; ++j)
        for (int i = c0[0]; i <= c1[0]; ++i) grid[key(i, j, k)].push_back(f);
  }
  std::vector<int> seen(n, -1);
  for (int f = 0; f < n; ++f) {
    const auto c0 = cell_of(tlo[f]), c1 = cell_of(thi[f]);
    std::array<Eigen::Vector3d, 3> t = {Vertex(s, s.triangles(f, 0)), Vertex(s, s.triangles(f, 1)),
                                        Vertex(s, s.triangles(f, 2))};
    for (int k = c0[2]; k <= c1[2]; ++k)
      for (int j = c0[1]; j <= c1[1]; ++j)
        for (int i = c0[0]; i <= c1[0]; ++i) {
          auto it = grid.find(key(i, j, k));
          if (it == grid.end()) continue;
          for (int g : it->second) {
            if (g <= f || seen[g] == f) continue;
            seen[g] = f;
            if ((tlo[f].array() > thi[g].array()).any() || (tlo[g].array() > thi[f].array()).any())
              continue;
            // Faces sharing a vertex or an edge are left to TetGen's own
            // check (it stops with "self-intersection", see builder.cc).
            bool shares = false;
            for (int x = 0; x < 3; ++x)
              for (int y = 0; y < 3; ++y) shares |= s.triangles(f, x) == s.triangles(g, y);
            if (shares) continue;
            std::array<Eigen::Vector3d, 3> u = {Vertex(s, s.triangles(g, 0)),
                                                Vertex(s, s.triangles(g, 1)),
                                                Vertex(s, s.triangles(g, 2))};
            if (TrianglesIntersect(t, u))
              Fail(name + ": faces " + std::to_string(f + 1) + " and " + std::to_string(g + 1) +
                   " intersect (self-intersecting surface)");
          }
        }
  }
}

}  // namespace

const char* RegionName(Region region) {
  switch (region) {
    case Region::kSkin: return "skin";
    case Region::kBoneFixed: return "bone_fixed";
    case Region::kBoneJaw: return "bone_jaw";
    case Region::kCavity: return "cavity";
    case Region::kSlideFixed: return "slide_fixed";
    case Region::kSlideJaw: return "slide_jaw";
    case Region::kOral: return "oral";
  }
  return "?";
}

TriangleSurface ReadObj(const std::string& path, const std::string& name, bool regions,
                        double scale) {
  std::ifstream in(path);
  if (!in) Fail(name + ": cannot open " + path);
  std::vector<Eigen::Vector3d> vertices;
  std::vector<Eigen::Vector3i> triangles;
  std::vector<Region> face_regions;
  bool have_group = false;
  Region group = Region::kSkin;
  std::string group_name;
  std::string line;
  int line_number = 0;
  while (std::getline(in, line)) {
    ++line_number;
    const std::string where = name + ":" + std::to_string(line_number);
    std::istringstream words(line);
    std::string tag;
    if (!(words >> tag) || tag[0] == '#') continue;
    if (tag == "v") {
      Eigen::Vector3d v;
      if (!(words >> v.x() >> v.y() >> v.z()) || !v.allFinite())
        Fail(where + ": a vertex needs three finite coordinates");
      vertices.push_back(v * scale);
    } else if (tag == "g" || tag == "o") {
      if (tag == "o") continue;
      if (!(words >> group_name)) group_name = "default";
      have_group = ParseRegion(group_name, &group);
      if (regions && !have_group)
        Fail(where + ": unknown region group '" + group_name +
             "' (expected skin, bone_fixed, bone_jaw, cavity, slide_fixed or slide_jaw)");
    } else if (tag == "f") {
      std::vector<int> corners;
      std::string token;
      while (words >> token) {
        char* end = nullptr;
        long index = std::strtol(token.c_str(), &end, 10);
        if (end == token.c_str() || (*end != '\0' && *end != '/') || index == 0)
          Fail(where + ": bad face index '" + token + "'");
        long resolved = index > 0 ? index - 1 : static_cast<long>(vertices.size()) + index;
        if (resolved < 0 || resolved >= static_cast<long>(vertices.size()))
          Fail(where + ": face index " + token + " refers to no vertex (" +
               std::to_string(vertices.size()) + " so far)");
        corners.push_back(static_cast<int>(resolved));
      }
      if (corners.size() < 3) Fail(where + ": a face needs at least 3 vertices");
      if (regions && !have_group)
        Fail(where + ": face outside any region group (put it under g skin, g bone_fixed, "
                     "g bone_jaw, g cavity, g slide_fixed or g slide_jaw)");
      for (size_t k = 1; k + 1 < corners.size(); ++k) {
        triangles.emplace_back(corners[0], corners[k], corners[k + 1]);
        if (regions) face_regions.push_back(group);
      }
    }
  }
  if (triangles.empty()) Fail(name + ": no faces");
  TriangleSurface surface;
  surface.vertices.resize(static_cast<Eigen::Index>(vertices.size()), 3);
  for (size_t i = 0; i < vertices.size(); ++i) surface.vertices.row(i) = vertices[i].transpose();
  surface.triangles.resize(static_cast<Eigen::Index>(triangles.size()), 3);
  for (size_t i = 0; i < triangles.size(); ++i) surface.triangles.row(i) = triangles[i].transpose();
  surface.regions = std::move(face_regions);
  return surface;
}

void CheckAndOrientClosedSurface(TriangleSurface* surface, const std::string& name) {
  TriangleSurface& s = *surface;
  const int nv = static_cast<int>(s.vertices.rows());
  const int nf = static_cast<int>(s.triangles.rows());
  const double diagonal =
      (s.vertices.colwise().maxCoeff() - s.vertices.colwise().minCoeff()).norm();
  // Degenerate faces.
  std::vector<int> uses(nv, 0);
  for (int f = 0; f < nf; ++f) {
    const int a = s.triangles(f, 0), b = s.triangles(f, 1), c = s.triangles(f, 2);
    if (a == b || b == c || a == c)
      Fail(name + ": face " + std::to_string(f + 1) + " repeats a vertex");
    const double area = (Vertex(s, b) - Vertex(s, a)).cross(Vertex(s, c) - Vertex(s, a)).norm() / 2;
    if (!(area > 1e-14 * diagonal * diagonal))
      Fail(name + ": face " + std::to_string(f + 1) + " has zero area (degenerate)");
    ++uses[a], ++uses[b], ++uses[c];
  }
  for (int v = 0; v < nv; ++v)
    if (uses[v] == 0) Fail(name + ": vertex " + std::to_string(v + 1) + " is used by no face");
  // Edges: each undirected edge must be used exactly twice, once per direction.
  std::map<std::pair<int, int>, std::vector<int>> directed;  // (from, to) -> faces
  for (int f = 0; f < nf; ++f)
    for (int e = 0; e < 3; ++e) directed[{s.triangles(f, e), s.triangles(f, (e + 1) % 3)}].push_back(f);
  for (const auto& [edge, faces] : directed) {
    const auto [a, b] = edge;
    const auto reverse = directed.find({b, a});
    const size_t total = faces.size() + (reverse == directed.end() ? 0 : reverse->second.size());
    if (total > 2)
      Fail(name + ": edge " + Pair(std::min(a, b), std::max(a, b)) + " is shared by " +
           std::to_string(total) + " faces (non-manifold)");
    if (total == 1)
      Fail(name + ": edge " + Pair(a, b) + " belongs to face " + std::to_string(faces[0] + 1) +
           " only (the surface is open, not closed)");
    if (faces.size() == 2)
      Fail(name + ": faces " + std::to_string(faces[0] + 1) + " and " +
           std::to_string(faces[1] + 1) + " run the same way along edge " + Pair(a, b) +
           " (inconsistent orientation)");
  }
  // Vertices: the faces around each vertex must form one fan (a disk), or
  // OpenMesh rejects the face as a "complex vertex".
  std::vector<std::vector<std::pair<int, int>>> ring(nv);  // per vertex: (next, after)
  for (int f = 0; f < nf; ++f)
    for (int e = 0; e < 3; ++e)
      ring[s.triangles(f, e)].push_back({s.triangles(f, (e + 1) % 3), s.triangles(f, (e + 2) % 3)});
  for (int v = 0; v < nv; ++v) {
    std::map<int, int> next(ring[v].begin(), ring[v].end());
    int start = ring[v][0].first, at = start;
    size_t steps = 0;
    do {
      at = next.at(at);
      ++steps;
    } while (at != start && steps <= ring[v].size());
    if (steps != ring[v].size())
      Fail(name + ": vertex " + std::to_string(v + 1) +
           " joins separate fans of faces (non-manifold vertex)");
  }
  // The half-edge structure; every face must go in.
  using Mesh = OpenMesh::TriMesh_ArrayKernelT<>;
  Mesh mesh;
  std::vector<OpenMesh::VertexHandle> handles(nv);
  for (int v = 0; v < nv; ++v) {
    const Mesh::Point point(static_cast<float>(s.vertices(v, 0)), static_cast<float>(s.vertices(v, 1)),
                            static_cast<float>(s.vertices(v, 2)));
    handles[v] = mesh.add_vertex(point);
  }
  for (int f = 0; f < nf; ++f) {
    if (!mesh.add_face(handles[s.triangles(f, 0)], handles[s.triangles(f, 1)],
                       handles[s.triangles(f, 2)]).is_valid())
      Fail(name + ": face " + std::to_string(f + 1) + " does not fit a 2-manifold (OpenMesh)");
  }
  for (auto vh : mesh.vertices())
    if (mesh.is_boundary(vh))
      Fail(name + ": vertex " + std::to_string(vh.idx() + 1) + " is on a boundary (open surface)");
  CheckSelfIntersections(s, name);
  const double volume = SignedVolume(s);
  if (!(std::abs(volume) > 1e-12 * diagonal * diagonal * diagonal))
    Fail(name + ": the surface encloses no volume");
  if (volume < 0) s.triangles.col(1).swap(s.triangles.col(2));
}

double WindingNumber(const TriangleSurface& s, const Eigen::Vector3d& p) {
  double total = 0;
  for (Eigen::Index f = 0; f < s.triangles.rows(); ++f) {
    const Eigen::Vector3d a = Vertex(s, s.triangles(f, 0)) - p, b = Vertex(s, s.triangles(f, 1)) - p,
                          c = Vertex(s, s.triangles(f, 2)) - p;
    const double la = a.norm(), lb = b.norm(), lc = c.norm();
    const double numerator = a.dot(b.cross(c));
    const double denominator = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
    total += 2 * std::atan2(numerator, denominator);
  }
  return total / (4 * M_PI);
}

double SignedVolume(const TriangleSurface& s) {
  double volume = 0;
  for (Eigen::Index f = 0; f < s.triangles.rows(); ++f)
    volume += Vertex(s, s.triangles(f, 0))
                  .dot(Vertex(s, s.triangles(f, 1)).cross(Vertex(s, s.triangles(f, 2))));
  return volume / 6;
}

Eigen::Vector3d ClosestPointOnTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                       const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                                       Eigen::Vector3d* bary) {
  // Ericson, Real-Time Collision Detection, 5.1.5.
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) { *bary = {1, 0, 0}; return a; }
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) { *bary = {0, 1, 0}; return b; }
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double v = d1 / (d1 - d3);
    *bary = {1 - v, v, 0};
    return a + v * ab;
  }
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) { *bary = {0, 0, 1}; return c; }
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double w = d2 / (d2 - d6);
    *bary = {1 - w, 0, w};
    return a + w * ac;
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    *bary = {0, 1 - w, w};
    return b + w * (c - b);
  }
  const double denom = 1 / (va + vb + vc);
  const double v = vb * denom, w = vc * denom;
  *bary = {1 - v - w, v, w};
  return a + ab * v + ac * w;
}

}  // namespace physeme::model
