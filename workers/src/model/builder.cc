#include "physeme/model/builder.h"

#include <sys/wait.h>
#include <tetgen.h>
#include <unistd.h>
#include <oneapi/tbb/parallel_for.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstring>
#include <iomanip>
#include <limits>
#include <map>
#include <random>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "physeme/base/versions.h"
#include "physeme/model/bundle.h"
#include "surface.h"

namespace physeme::model {
namespace {

[[noreturn]] void Fail(const std::string& message) { throw std::invalid_argument(message); }

constexpr double kMetresPerMm = 1e-3;
// First TetGen volume bound = kFirstVolumeFactor · enclosed volume / target:
// quality refinement leaves the mean tet this many times smaller than the bound.
constexpr double kFirstVolumeFactor = 4.0;

// The raw TetGen result, millimetres.
struct TetGenMesh {
  std::vector<Eigen::Vector3d> nodes;
  std::vector<std::array<int, 4>> tets;            // positively oriented
  std::map<std::array<int, 3>, Region> face_region;  // sorted boundary face → region
  std::vector<int> input_node;  // input surface vertex → node (-1: not in the mesh)
};

// Empty when every input surface vertex is a node on boundary faces of every
// region its input triangles have; else what is missing. TetGen keeps input
// vertices, but on merged facets that are not planar its flips can leave one
// off a region's surface (seen on the ICT lips), which would misplace the
// markers and node sets there.
std::string MissingInputVertex(const TriangleSurface& surface, const TetGenMesh& mesh) {
  const int nv = static_cast<int>(surface.vertices.rows());
  std::vector<unsigned> wanted(nv, 0), found(mesh.nodes.size(), 0);
  for (Eigen::Index f = 0; f < surface.triangles.rows(); ++f)
    for (int c = 0; c < 3; ++c)
      wanted[surface.triangles(f, c)] |= 1u << static_cast<int>(surface.regions[f]);
  for (const auto& [key, region] : mesh.face_region)
    for (int n : key) found[n] |= 1u << static_cast<int>(region);
  for (int v = 0; v < nv; ++v) {
    const int n = mesh.input_node[v];
    const unsigned missing = n < 0 ? wanted[v] : wanted[v] & ~found[n];
    if (missing == 0) continue;
    for (int r = 0; r < kNumRegions; ++r)
      if (missing & (1u << r))
        return "surface vertex " + std::to_string(v + 1) + " is not on the meshed " +
               RegionName(static_cast<Region>(r)) + " surface";
  }
  return "";
}

std::string TetGenSwitches(double facet_merge_angle_deg, double quality, double max_volume) {
  std::ostringstream s;
  s << std::setprecision(8) << "p" << facet_merge_angle_deg << "zq" << quality << "a" << max_volume
    << "Q";
  return s.str();
}

double Orient(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
              const Eigen::Vector3d& d) {
  return (b - a).cross(c - a).dot(d - a);
}

TetGenMesh RunTetGen(const TriangleSurface& surface, const std::vector<int>& order,
                     const std::string& switches) {
  // order[k] = the input vertex placed at TetGen point k.
  const int nv = static_cast<int>(surface.vertices.rows());
  const int nf = static_cast<int>(surface.triangles.rows());
  std::vector<int> position(nv);
  for (int k = 0; k < nv; ++k) position[order[k]] = k;

  tetgenio in, out;
  in.firstnumber = 0;
  in.numberofpoints = nv;
  in.pointlist = new REAL[3 * nv];  // tetgenio owns and frees its arrays.
  for (int k = 0; k < nv; ++k)
    for (int c = 0; c < 3; ++c) in.pointlist[3 * k + c] = surface.vertices(order[k], c);
  in.numberoffacets = nf;
  in.facetlist = new tetgenio::facet[nf];
  in.facetmarkerlist = new int[nf];
  for (int f = 0; f < nf; ++f) {
    tetgenio::facet& facet = in.facetlist[f];
    tetgenio::init(&facet);
    facet.numberofpolygons = 1;
    facet.polygonlist = new tetgenio::polygon[1];
    tetgenio::init(&facet.polygonlist[0]);
    facet.polygonlist[0].numberofvertices = 3;
    facet.polygonlist[0].vertexlist = new int[3];
    for (int c = 0; c < 3; ++c) facet.polygonlist[0].vertexlist[c] = position[surface.triangles(f, c)];
    in.facetmarkerlist[f] = static_cast<int>(surface.regions[f]) + 1;
  }
  std::vector<char> sw(switches.begin(), switches.end());
  sw.push_back('\0');
  try {
    tetrahedralize(sw.data(), &in, &out);
  } catch (int code) {
    switch (code) {
      case 1: throw std::runtime_error("TetGen ran out of memory (try fewer --tets)");
      case 3: Fail("surface: TetGen found a self-intersection of the surface");
      case 4: Fail("surface: TetGen found a very small input feature (nearly coincident vertices "
                   "or a sliver face)");
      case 5: Fail("surface: TetGen found two very close (nearly overlapping) facets");
      case 10: Fail("surface: TetGen found an input facet with too few vertices");
      default: throw std::runtime_error("TetGen failed with code " + std::to_string(code));
    }
  }
  if (out.numberoftetrahedra <= 0 || out.numberofcorners != 4)
    throw std::runtime_error("TetGen produced no tetrahedra");

  TetGenMesh mesh;
  // Keep only nodes used by a tet, renumbered in order of first use is not
  // needed: TetGen's order is deterministic; drop unused ones.
  std::vector<int> used(out.numberofpoints, 0);
  for (int t = 0; t < out.numberoftetrahedra; ++t)
    for (int c = 0; c < 4; ++c) used[out.tetrahedronlist[4 * t + c]] = 1;
  std::vector<int> renumber(out.numberofpoints, -1);
  for (int p = 0; p < out.numberofpoints; ++p)
    if (used[p]) {
      renumber[p] = static_cast<int>(mesh.nodes.size());
      mesh.nodes.emplace_back(out.pointlist[3 * p], out.pointlist[3 * p + 1], out.pointlist[3 * p + 2]);
    }
  mesh.tets.resize(out.numberoftetrahedra);
  for (int t = 0; t < out.numberoftetrahedra; ++t) {
    std::array<int, 4>& tet = mesh.tets[t];
    for (int c = 0; c < 4; ++c) tet[c] = renumber[out.tetrahedronlist[4 * t + c]];
    if (Orient(mesh.nodes[tet[0]], mesh.nodes[tet[1]], mesh.nodes[tet[2]], mesh.nodes[tet[3]]) < 0)
      std::swap(tet[1], tet[2]);
  }
  for (int f = 0; f < out.numberoftrifaces; ++f) {
    const int marker = out.trifacemarkerlist ? out.trifacemarkerlist[f] : 0;
    if (marker < 1 || marker > kNumRegions) continue;  // not an input facet
    std::array<int, 3> key;
    for (int c = 0; c < 3; ++c) key[c] = renumber[out.trifacelist[3 * f + c]];
    std::sort(key.begin(), key.end());
    mesh.face_region[key] = static_cast<Region>(marker - 1);
  }
  mesh.input_node.resize(nv);
  for (int v = 0; v < nv; ++v) mesh.input_node[v] = renumber[position[v]];
  return mesh;
}

// --- TetGen in a child process ---------------------------------------------------
//
// TetGen 1.5 stops the whole process with a failed assert() on some inputs it
// cannot handle (seen in insertpoint/fillcavity when merged facets are not
// quite planar). So each run happens in a forked child that sends the mesh back
// through a pipe; a child that dies of a signal is reported as a failed run
// instead of taking the builder down. The child only computes and writes.

enum class ChildStatus { kOk, kCrashed };

void WriteAll(int fd, const void* data, size_t size) {
  const char* p = static_cast<const char*>(data);
  while (size > 0) {
    const ssize_t n = ::write(fd, p, size);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) ::_exit(4);
    p += n;
    size -= static_cast<size_t>(n);
  }
}

template <typename T>
void WriteVector(int fd, const std::vector<T>& v) {
  const uint64_t n = v.size();
  WriteAll(fd, &n, sizeof n);
  if (n) WriteAll(fd, v.data(), n * sizeof(T));
}

struct Reader {
  const std::string& bytes;
  size_t at = 0;
  template <typename T>
  std::vector<T> Vector() {
    uint64_t n = 0;
    Take(&n, sizeof n);
    std::vector<T> v(n);
    if (n) Take(v.data(), n * sizeof(T));
    return v;
  }
  void Take(void* out, size_t size) {
    if (at + size > bytes.size()) throw std::runtime_error("TetGen child: truncated result");
    std::memcpy(out, bytes.data() + at, size);
    at += size;
  }
};

// Runs TetGen in a child; fills *mesh and returns kOk, or returns kCrashed
// (with *crash saying why) when the child died of a signal (TetGen's assert)
// or the mesh lost an input surface vertex (MissingInputVertex). Errors TetGen
// reports itself (bad surface, out of memory) are rethrown with their message.
ChildStatus RunTetGenIsolated(const TriangleSurface& surface, const std::vector<int>& order,
                              const std::string& switches, TetGenMesh* mesh, std::string* crash) {
  int fds[2];
  if (::pipe(fds) != 0) throw std::runtime_error(std::string("pipe: ") + std::strerror(errno));
  const pid_t pid = ::fork();
  if (pid < 0) throw std::runtime_error(std::string("fork: ") + std::strerror(errno));
  if (pid == 0) {
    ::close(fds[0]);
    // kind 0: mesh follows; 1: std::invalid_argument; 2: other error; then the message.
    auto send_error = [&](char kind, const std::string& message) {
      WriteAll(fds[1], &kind, 1);
      WriteVector(fds[1], std::vector<char>(message.begin(), message.end()));
    };
    try {
      const TetGenMesh m = RunTetGen(surface, order, switches);
      const char kind = 0;
      WriteAll(fds[1], &kind, 1);
      std::vector<double> nodes;
      nodes.reserve(3 * m.nodes.size());
      for (const Eigen::Vector3d& p : m.nodes) nodes.insert(nodes.end(), {p.x(), p.y(), p.z()});
      WriteVector(fds[1], nodes);
      WriteVector(fds[1], m.tets);
      std::vector<std::array<int, 4>> faces;
      faces.reserve(m.face_region.size());
      for (const auto& [key, region] : m.face_region)
        faces.push_back({key[0], key[1], key[2], static_cast<int>(region)});
      WriteVector(fds[1], faces);
      WriteVector(fds[1], m.input_node);
    } catch (const std::invalid_argument& e) {
      send_error(1, e.what());
    } catch (const std::exception& e) {
      send_error(2, e.what());
    }
    ::close(fds[1]);
    ::_exit(0);
  }
  ::close(fds[1]);
  std::string bytes;
  char buffer[1 << 16];
  while (true) {
    const ssize_t n = ::read(fds[0], buffer, sizeof buffer);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    bytes.append(buffer, static_cast<size_t>(n));
  }
  ::close(fds[0]);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL)  // the kernel's OOM killer, or a user
    throw std::runtime_error("TetGen (" + switches + ") was killed (out of memory? try fewer --tets)");
  if (WIFSIGNALED(status) || !WIFEXITED(status) || WEXITSTATUS(status) != 0 || bytes.empty()) {
    std::ostringstream why;
    if (WIFSIGNALED(status))
      why << "TetGen (" << switches << ") stopped with signal " << WTERMSIG(status) << " ("
          << ::strsignal(WTERMSIG(status)) << ")";
    else
      why << "TetGen (" << switches << ") child exited with status " << WEXITSTATUS(status);
    *crash = why.str();
    return ChildStatus::kCrashed;
  }
  Reader reader{bytes};
  char kind = 0;
  reader.Take(&kind, 1);
  if (kind != 0) {
    const std::vector<char> text = reader.Vector<char>();
    const std::string message(text.begin(), text.end());
    if (kind == 1) throw std::invalid_argument(message);
    throw std::runtime_error(message);
  }
  const std::vector<double> nodes = reader.Vector<double>();
  mesh->nodes.resize(nodes.size() / 3);
  for (size_t i = 0; i < mesh->nodes.size(); ++i)
    mesh->nodes[i] = Eigen::Vector3d(nodes[3 * i], nodes[3 * i + 1], nodes[3 * i + 2]);
  mesh->tets = reader.Vector<std::array<int, 4>>();
  mesh->face_region.clear();
  for (const auto& f : reader.Vector<std::array<int, 4>>())
    mesh->face_region[{f[0], f[1], f[2]}] = static_cast<Region>(f[3]);
  mesh->input_node = reader.Vector<int>();
  if (mesh->input_node.size() != static_cast<size_t>(surface.vertices.rows()))
    throw std::runtime_error("TetGen child: truncated result");
  const std::string missing = MissingInputVertex(surface, *mesh);
  if (!missing.empty()) {
    *crash = "TetGen (" + switches + ") lost a surface vertex: " + missing;
    return ChildStatus::kCrashed;
  }
  return ChildStatus::kOk;
}

// One TetGen run at (quality, max_volume): tries the facet merge angle of the
// options first and, where TetGen crashes, the next larger of
// kFallbackMergeAngles (up to TetGen's own default, which merges only
// coplanar facets). Returns the switches used.
constexpr double kFallbackMergeAngles[] = {170, 175, 178, 179.9};

std::string RunTetGenWithFallback(const TriangleSurface& surface, const std::vector<int>& order,
                                  const BuildOptions& options, double max_volume, TetGenMesh* mesh,
                                  std::vector<std::string>* crashes) {
  std::vector<double> angles = {options.facet_merge_angle_deg};
  for (double a : kFallbackMergeAngles)
    if (a > angles.back()) angles.push_back(a);
  std::string crash;
  for (double angle : angles) {
    const std::string switches = TetGenSwitches(angle, options.quality, max_volume);
    if (RunTetGenIsolated(surface, order, switches, mesh, &crash) == ChildStatus::kOk)
      return switches;
    crashes->push_back(crash);
  }
  throw std::runtime_error(crash + "; no facet merge angle up to 179.9 worked");
}

struct Segment {
  Eigen::Vector3d a, tangent;  // unit tangent
  double length;
};

// Distance from p to segment s.
double Distance(const Segment& s, const Eigen::Vector3d& p) {
  const double t = std::clamp((p - s.a).dot(s.tangent), 0.0, s.length);
  return (s.a + t * s.tangent - p).norm();
}

struct MuscleGeometry {
  std::vector<Segment> segments;
  Eigen::Vector3d lo, hi;  // bounding box of the muscle's volume (tube or surface)
  double radius = 0;
  const TriangleSurface* surface = nullptr;
};

std::vector<MuscleGeometry> MuscleGeometries(const AnatomySpec& spec) {
  std::vector<MuscleGeometry> out;
  for (const MuscleSpec& m : spec.muscles) {
    MuscleGeometry g;
    g.radius = m.radius_mm;
    g.lo = Eigen::Vector3d::Constant(1e300);
    g.hi = Eigen::Vector3d::Constant(-1e300);
    for (const auto& polyline : m.fibers)
      for (size_t k = 0; k + 1 < polyline.size(); ++k) {
        Segment s;
        s.a = polyline[k];
        Eigen::Vector3d d = polyline[k + 1] - polyline[k];
        s.length = d.norm();
        s.tangent = d / s.length;
        g.segments.push_back(s);
        g.lo = g.lo.cwiseMin(polyline[k]).cwiseMin(polyline[k + 1]);
        g.hi = g.hi.cwiseMax(polyline[k]).cwiseMax(polyline[k + 1]);
      }
    if (m.surface) {
      g.surface = &*m.surface;
      g.lo = m.surface->vertices.colwise().minCoeff().transpose();
      g.hi = m.surface->vertices.colwise().maxCoeff().transpose();
    } else {
      g.lo.array() -= g.radius;
      g.hi.array() += g.radius;
    }
    out.push_back(std::move(g));
  }
  return out;
}

// Blends the tangents of the 3 nearest segments (see builder.h).
Eigen::Vector3d FiberDirection(const MuscleGeometry& g, const Eigen::Vector3d& p) {
  std::array<std::pair<double, int>, 3> nearest;
  nearest.fill({1e300, -1});
  for (int s = 0; s < static_cast<int>(g.segments.size()); ++s) {
    std::pair<double, int> candidate{Distance(g.segments[s], p), s};
    for (auto& slot : nearest)
      if (candidate < slot) std::swap(candidate, slot);
  }
  const Eigen::Vector3d reference = g.segments[nearest[0].second].tangent;
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (const auto& [d, s] : nearest) {
    if (s < 0) continue;
    Eigen::Vector3d t = g.segments[s].tangent;
    if (t.dot(reference) < 0) t = -t;
    const double r = d + 1e-2;  // mm; keeps the weight finite on the fiber itself
    sum += t / (r * r);
  }
  return sum.normalized();
}

std::vector<int> InputOrder(int n, uint64_t seed) {
  std::vector<int> order(n);
  for (int i = 0; i < n; ++i) order[i] = i;
  if (seed == 0) return order;
  // Fisher–Yates with the standard-specified mt19937_64 (std::shuffle's
  // algorithm differs between standard libraries).
  std::mt19937_64 rng(seed);
  for (int i = n - 1; i > 0; --i) std::swap(order[i], order[rng() % static_cast<uint64_t>(i + 1)]);
  return order;
}

void SetPoint(const Eigen::Vector3d& p, google::protobuf::RepeatedField<double>* out) {
  out->Clear();
  for (int c = 0; c < 3; ++c) out->Add(p[c]);
}

v1::Muscle::Side ToProto(Side side) {
  switch (side) {
    case Side::kLeft: return v1::Muscle::SIDE_LEFT;
    case Side::kRight: return v1::Muscle::SIDE_RIGHT;
    case Side::kCenter: return v1::Muscle::SIDE_CENTER;
  }
  return v1::Muscle::SIDE_UNSPECIFIED;
}

}  // namespace

Eigen::Matrix3d FitShapeTensor(const std::vector<Eigen::Vector3d>& points,
                               const std::vector<Eigen::Vector3d>& normals, int n,
                               const Eigen::Vector3d& normal, double radius_mm) {
  const Eigen::Vector3d p = points[n];
  const Eigen::Vector3d helper =
      std::abs(normal.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
  const Eigen::Vector3d t1 = normal.cross(helper).normalized(), t2 = normal.cross(t1);
  Eigen::Matrix3d normal_matrix = Eigen::Matrix3d::Zero();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  int count = 0;
  for (size_t q = 0; q < points.size(); ++q) {
    const Eigen::Vector3d& m = normals[q];
    if (static_cast<int>(q) == n || m.squaredNorm() == 0.0) continue;
    const Eigen::Vector3d d = points[q] - p;
    const double r = d.norm();
    if (r > radius_mm || m.normalized().dot(normal) < 0.7) continue;
    const double u1 = t1.dot(d), u2 = t2.dot(d), h = normal.dot(d);
    const Eigen::Vector3d row(0.5 * u1 * u1, u1 * u2, 0.5 * u2 * u2);  // · (a, b, c) = −h.
    const double w = 1.0 - (r / radius_mm) * (r / radius_mm);
    normal_matrix += w * row * row.transpose();
    rhs -= w * h * row;
    ++count;
  }
  if (count < 5) return Eigen::Matrix3d::Zero();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> spread(normal_matrix);
  if (spread.eigenvalues()(0) < 1e-3 * spread.eigenvalues()(2) || spread.eigenvalues()(2) <= 0)
    return Eigen::Matrix3d::Zero();
  const Eigen::Vector3d abc = normal_matrix.ldlt().solve(rhs);
  Eigen::Matrix2d s2;
  s2 << abc(0), abc(1), abc(1), abc(2);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> principal(s2);
  const Eigen::Vector2d kappa = principal.eigenvalues().cwiseMax(-1.0 / radius_mm).cwiseMin(1.0 / radius_mm);
  const Eigen::Matrix2d clamped =
      principal.eigenvectors() * kappa.asDiagonal() * principal.eigenvectors().transpose();
  Eigen::Matrix<double, 3, 2> basis;
  basis << t1, t2;
  const Eigen::Matrix3d shape = basis * clamped * basis.transpose();
  return 0.5 * (shape + shape.transpose());
}

bool BuildOptions::IsValid(std::string* why) const {
  auto fail = [why](const char* message) {
    if (why) *why = message;
    return false;
  };
  if (target_tets < 100) return fail("target_tets must be ≥ 100");
  if (!(quality >= 1.1) || !std::isfinite(quality))
    return fail("quality (radius-edge ratio bound) must be ≥ 1.1");
  if (!(max_marker_distance_mm > 0)) return fail("max_marker_distance_mm must be > 0");
  if (!(facet_merge_angle_deg >= 90 && facet_merge_angle_deg <= 180))
    return fail("facet_merge_angle_deg must be in [90, 180]");
  if (!(slide_curvature_fit_mm >= 0) || !std::isfinite(slide_curvature_fit_mm))
    return fail("slide_curvature_fit_mm must be ≥ 0 (0: flat supports)");
  return true;
}

v1::ModelBundle BuildModel(const AnatomySpec& spec, const BuildOptions& options,
                           BuildSummary* summary) {
  const auto started = std::chrono::steady_clock::now();
  std::string why;
  if (!options.IsValid(&why)) Fail("build options: " + why);
  BuildSummary local;
  BuildSummary& info = summary ? *summary : local;
  info = BuildSummary{};

  // --- TetGen, a few runs to hit "about N tets" ---------------------------------
  // Quality refinement makes tets several times smaller than the volume bound
  // on average, and thin regions and small features set a floor the bound
  // cannot go below, so the count is not ∝ 1/bound: after a first guess, fit
  // N = C·bound^(−p) through the last two runs (p = 1 until two exist), aim
  // again, and keep the run closest to the target; stop within ±kTolerance.
  constexpr int kMaxRuns = 4;
  constexpr double kTolerance = 0.08;
  const double volume = SignedVolume(spec.surface);
  const std::vector<int> order = InputOrder(static_cast<int>(spec.surface.vertices.rows()), options.seed);
  double max_volume = kFirstVolumeFactor * volume / options.target_tets;
  std::vector<std::string> crashes;
  TetGenMesh tg;
  std::string switches = RunTetGenWithFallback(spec.surface, order, options, max_volume, &tg, &crashes);
  double used_volume = max_volume;
  info.tetgen_runs = 1;
  auto miss = [&](double count) { return std::abs(std::log(count / options.target_tets)); };
  double previous_volume = 0.0, previous_count = 0.0;
  double count = static_cast<double>(tg.tets.size());
  for (int run = 2; run <= kMaxRuns && miss(count) > std::log1p(kTolerance); ++run) {
    double exponent = 1.0;
    if (previous_count > 0.0 && previous_count != count && previous_volume != max_volume)
      exponent = std::clamp(std::log(previous_count / count) / std::log(max_volume / previous_volume),
                            0.2, 1.5);
    previous_volume = max_volume;
    previous_count = count;
    max_volume *= std::pow(count / options.target_tets, 1.0 / exponent);
    TetGenMesh next;
    const std::string next_switches =
        RunTetGenWithFallback(spec.surface, order, options, max_volume, &next, &crashes);
    info.tetgen_runs = run;
    const double next_count = static_cast<double>(next.tets.size());
    if (miss(next_count) < miss(static_cast<double>(tg.tets.size()))) {
      tg = std::move(next);
      switches = next_switches;
      used_volume = max_volume;
    }
    count = next_count;
  }
  max_volume = used_volume;
  const int num_nodes = static_cast<int>(tg.nodes.size());
  const int num_tets = static_cast<int>(tg.tets.size());

  v1::ModelBundle bundle;
  bundle.set_format_version(kBundleFormatVersion);
  bundle.mutable_nodes()->Reserve(3 * num_nodes);
  for (const Eigen::Vector3d& p : tg.nodes)
    for (int c = 0; c < 3; ++c) bundle.add_nodes(p[c] * kMetresPerMm);
  bundle.mutable_tets()->Reserve(4 * num_tets);
  for (const auto& tet : tg.tets)
    for (int c : tet) bundle.add_tets(c);

  // --- Boundary faces, outward, with their regions ----------------------------
  static constexpr int kFaces[4][3] = {{1, 2, 3}, {0, 3, 2}, {0, 1, 3}, {0, 2, 1}};
  std::map<std::array<int, 3>, std::pair<std::array<int, 3>, int>> open;  // sorted → (oriented, uses)
  for (const auto& tet : tg.tets)
    for (const auto& face : kFaces) {
      std::array<int, 3> oriented = {tet[face[0]], tet[face[1]], tet[face[2]]};
      std::array<int, 3> key = oriented;
      std::sort(key.begin(), key.end());
      auto [it, inserted] = open.try_emplace(key, oriented, 0);
      ++it->second.second;
    }
  std::vector<char> fixed(num_nodes, 0), jaw(num_nodes, 0);
  std::vector<int> oral_triangles;  // Node ids, 3 per triangle, outward.
  // Sliding faces: per node and bone (0 skull, 1 mandible), the area-weighted
  // normal sum and a third of the faces' area; and a third of the area of all
  // its boundary faces, which is what the node's support carries (a node on the
  // edge of a sliding zone has only a sliver of sliding area but the flesh of
  // all its faces presses on it).
  std::vector<std::array<Eigen::Vector3d, 2>> slide_normal(
      num_nodes, {Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()});
  std::vector<std::array<double, 2>> slide_area(num_nodes, {0.0, 0.0});
  std::vector<double> boundary_area(num_nodes, 0.0);
  // Per bone and node, the area-weighted normal of all the node's faces on that
  // bone (held or sliding; zero off it): the surface the sliding supports'
  // curvature is fitted to.
  std::array<std::vector<Eigen::Vector3d>, 2> bone_normals;
  for (auto& normals : bone_normals) normals.assign(num_nodes, Eigen::Vector3d::Zero());
  // `cross`: the face's (b − a) × (c − a), outward: into the bone.
  auto add_bone = [&](const std::array<int, 3>& tri, int bone, const Eigen::Vector3d& cross) {
    for (int n : tri) bone_normals[bone][n] += cross;
  };
  auto add_sliding = [&](const std::array<int, 3>& tri, int bone, const Eigen::Vector3d& cross) {
    add_bone(tri, bone, cross);
    for (int n : tri) {
      slide_normal[n][bone] += cross;
      slide_area[n][bone] += cross.norm() / 6.0;
    }
  };
  for (const auto& [key, value] : open) {
    if (value.second != 1) continue;
    const auto& tri = value.first;
    const Eigen::Vector3d cross =
        (tg.nodes[tri[1]] - tg.nodes[tri[0]]).cross(tg.nodes[tri[2]] - tg.nodes[tri[0]]);
    for (int n : tri) boundary_area[n] += cross.norm() / 6.0;
    auto region = tg.face_region.find(key);
    if (region == tg.face_region.end())
      throw std::runtime_error("TetGen left a boundary face without its region marker");
    switch (region->second) {
      case Region::kSkin:
        for (int c : tri) bundle.add_skin_triangles(c);
        break;
      case Region::kCavity:
        for (int c : tri) bundle.add_cavity_triangles(c);
        break;
      case Region::kOral:
        for (int c : tri) bundle.add_cavity_triangles(c);
        oral_triangles.insert(oral_triangles.end(), tri.begin(), tri.end());
        break;
      case Region::kBoneFixed:
        for (int c : tri) fixed[c] = 1;
        add_bone(tri, 0, cross);
        break;
      case Region::kBoneJaw:
        for (int c : tri) jaw[c] = 1;
        add_bone(tri, 1, cross);
        break;
      case Region::kSlideFixed:
        add_sliding(tri, 0, cross);
        break;
      case Region::kSlideJaw:
        add_sliding(tri, 1, cross);
        break;
    }
  }
  for (int n = 0; n < num_nodes; ++n) {
    if (fixed[n]) bundle.add_fixed_nodes(n);
    else if (jaw[n]) bundle.add_jaw_nodes(n);
  }
  // A node on both bones' sliding faces slides on the one with more of its area;
  // held nodes (fixed or jaw) do not slide.
  for (int n = 0; n < num_nodes; ++n) {
    if (fixed[n] || jaw[n] || slide_area[n][0] + slide_area[n][1] <= 0.0) continue;
    const int bone = slide_area[n][1] > slide_area[n][0] ? 1 : 0;
    const Eigen::Vector3d normal = slide_normal[n][bone].normalized();
    bundle.add_slide_nodes(n);
    for (int c = 0; c < 3; ++c) bundle.add_slide_normals(normal[c]);
    bundle.add_slide_areas_m2(boundary_area[n] * kMetresPerMm * kMetresPerMm);
    bundle.add_slide_on_jaw(bone == 1);
    if (spec.sliding_lift_off) bundle.add_slide_lift_off(true);
    if (options.slide_curvature_fit_mm > 0) {
      const Eigen::Matrix3d shape = FitShapeTensor(tg.nodes, bone_normals[bone], n, normal,
                                                   options.slide_curvature_fit_mm);
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) bundle.add_slide_curvatures(shape(r, c) / kMetresPerMm);
    }
  }

  // --- Materials and muscles -------------------------------------------------
  for (const MaterialSpec& m : spec.materials) {
    v1::Material* material = bundle.add_materials();
    material->set_name(m.name);
    material->set_mu10_pa(m.mu10_pa);
    material->set_mu01_pa(m.mu01_pa);
    material->set_kappa_pa(m.kappa_pa);
    material->set_density_kg_m3(m.density_kg_m3);
  }
  const std::vector<MuscleGeometry> geometry = MuscleGeometries(spec);
  const int num_muscles = static_cast<int>(geometry.size());
  std::vector<Eigen::Vector3d> centroids(num_tets);
  for (int t = 0; t < num_tets; ++t) {
    const auto& tet = tg.tets[t];
    centroids[t] = (tg.nodes[tet[0]] + tg.nodes[tet[1]] + tg.nodes[tet[2]] + tg.nodes[tet[3]]) / 4;
  }
  // The distance from the centroid to the muscle's fibres when the centroid lies in
  // the muscle's volume, else infinity.
  auto distance_inside = [&](int m, const Eigen::Vector3d& centroid) {
    constexpr double kOutside = std::numeric_limits<double>::infinity();
    const MuscleGeometry& g = geometry[m];
    if ((centroid.array() < g.lo.array()).any() || (centroid.array() > g.hi.array()).any())
      return kOutside;
    double nearest = kOutside;
    for (const Segment& s : g.segments) nearest = std::min(nearest, Distance(s, centroid));
    const bool member = g.surface ? Inside(*g.surface, centroid) : nearest <= g.radius;
    return member ? nearest : kOutside;
  };
  std::vector<int> tet_muscle(num_tets, -1);
  tbb::parallel_for(0, num_tets, [&](int t) {
    double best = std::numeric_limits<double>::infinity();
    for (int m = 0; m < num_muscles; ++m) {
      const double d = distance_inside(m, centroids[t]);
      if (d < best) {
        best = d;
        tet_muscle[t] = m;
      }
    }
  });
  std::vector<int> tets_per_muscle(spec.muscles.size(), 0);
  for (int t = 0; t < num_tets; ++t)
    if (tet_muscle[t] >= 0) ++tets_per_muscle[tet_muscle[t]];
  // A muscle whose volume holds centroids that all lie nearer other muscles' fibres
  // (a narrow fascicle between its neighbours on a coarse mesh) takes the one nearest
  // its own fibres from a muscle that keeps others: every muscle the mesh resolves at
  // all can be driven. A volume that holds no centroid stays an error below.
  for (int m = 0; m < num_muscles; ++m) {
    if (tets_per_muscle[m] > 0) continue;
    int taken = -1;
    double best = std::numeric_limits<double>::infinity();
    for (int t = 0; t < num_tets; ++t) {
      if (tet_muscle[t] < 0 || tets_per_muscle[tet_muscle[t]] < 2) continue;
      const double d = distance_inside(m, centroids[t]);
      if (d < best) {
        best = d;
        taken = t;
      }
    }
    if (taken < 0) continue;
    --tets_per_muscle[tet_muscle[taken]];
    tet_muscle[taken] = m;
    ++tets_per_muscle[m];
  }
  std::vector<Eigen::Vector3d> tet_fiber(num_tets, Eigen::Vector3d::Zero());
  tbb::parallel_for(0, num_tets, [&](int t) {
    if (tet_muscle[t] >= 0) tet_fiber[t] = FiberDirection(geometry[tet_muscle[t]], centroids[t]);
  });
  for (int t = 0; t < num_tets; ++t) {
    const int m = tet_muscle[t];
    bundle.add_tet_muscle(m);
    bundle.add_tet_material(m >= 0 ? spec.muscles[m].material : spec.default_material);
    for (int c = 0; c < 3; ++c) bundle.add_tet_fiber(tet_fiber[t][c]);
  }
  for (size_t m = 0; m < spec.muscles.size(); ++m) {
    const MuscleSpec& ms = spec.muscles[m];
    if (tets_per_muscle[m] == 0)
      Fail("anatomy.json: muscles[" + std::to_string(m) + "] (" + ms.name +
           ") contains no tet centroid; make radius_mm larger or the mesh finer (--tets)");
    v1::Muscle* muscle = bundle.add_muscles();
    muscle->set_name(ms.name);
    muscle->set_side(ToProto(ms.side));
    muscle->set_sigma_max_pa(ms.sigma_max_pa);
    muscle->set_material_id(ms.material);
    muscle->set_tet_count(tets_per_muscle[m]);
    muscle->set_radius_m(ms.radius_mm * kMetresPerMm);
    muscle->set_fiber_count(static_cast<int>(ms.fibers.size()));
    muscle->set_rest_tone(ms.rest_tone);
    muscle->set_passive_stress_pa(ms.passive_stress_pa);
  }
  if (!spec.pressures.empty() && oral_triangles.empty())
    Fail("anatomy.json: pressures push on the oral group of the surface, which is empty");
  for (const PressureSpec& ps : spec.pressures) {
    v1::Muscle* muscle = bundle.add_muscles();
    muscle->set_name(ps.name);
    muscle->set_side(ToProto(ps.side));
    muscle->set_sigma_max_pa(ps.max_pressure_pa);
    muscle->set_material_id(spec.default_material);
    for (size_t t = 0; t < oral_triangles.size(); t += 3) {
      const double x = (tg.nodes[oral_triangles[t]].x() + tg.nodes[oral_triangles[t + 1]].x() +
                        tg.nodes[oral_triangles[t + 2]].x()) / 3.0;
      if ((ps.side == Side::kLeft && x <= 0.0) || (ps.side == Side::kRight && x >= 0.0)) continue;
      for (int k = 0; k < 3; ++k) muscle->add_pressure_triangles(oral_triangles[t + k]);
    }
    if (muscle->pressure_triangles_size() == 0)
      Fail("anatomy.json: pressure " + ps.name + " has no oral triangles on its side");
  }

  // --- Markers on the skin -----------------------------------------------------
  const int num_skin = bundle.skin_triangles_size() / 3;
  if (!spec.markers.empty() && num_skin == 0) Fail("surface: markers need a skin group, which is empty");
  double max_distance = 0;
  for (size_t i = 0; i < spec.markers.size(); ++i) {
    const MarkerSpec& ms = spec.markers[i];
    double best = 1e300;
    int best_triangle = -1;
    Eigen::Vector3d best_bary = Eigen::Vector3d::Zero(), best_point = Eigen::Vector3d::Zero();
    for (int f = 0; f < num_skin; ++f) {
      Eigen::Vector3d bary;
      const Eigen::Vector3d q = ClosestPointOnTriangle(
          ms.position, tg.nodes[bundle.skin_triangles(3 * f)], tg.nodes[bundle.skin_triangles(3 * f + 1)],
          tg.nodes[bundle.skin_triangles(3 * f + 2)], &bary);
      const double d = (q - ms.position).norm();
      if (d < best) {
        best = d;
        best_triangle = f;
        best_bary = bary;
        best_point = q;
      }
    }
    if (best > options.max_marker_distance_mm) {
      std::ostringstream message;
      message << "anatomy.json: markers[" << i << "] (" << ms.name << ") is " << best
              << " mm from the skin (more than max_marker_distance_mm = "
              << options.max_marker_distance_mm << ")";
      Fail(message.str());
    }
    max_distance = std::max(max_distance, best);
    const Eigen::Vector3d& a = tg.nodes[bundle.skin_triangles(3 * best_triangle)];
    const Eigen::Vector3d& b = tg.nodes[bundle.skin_triangles(3 * best_triangle + 1)];
    const Eigen::Vector3d& c = tg.nodes[bundle.skin_triangles(3 * best_triangle + 2)];
    const Eigen::Vector3d normal = (b - a).cross(c - a).normalized();
    v1::Marker* marker = bundle.add_markers();
    marker->set_name(ms.name);
    marker->set_triangle(best_triangle);
    for (int k = 0; k < 3; ++k) marker->add_barycentric(best_bary[k]);
    marker->set_offset_m((ms.position - best_point).dot(normal) * kMetresPerMm);
    marker->set_rigid(ms.rigid);
  }

  // --- Landmarks, jaw, extra bones -------------------------------------------------
  for (const auto& [name, p] : spec.landmarks) {
    v1::Landmark* landmark = bundle.add_landmarks();
    landmark->set_name(name);
    SetPoint(p * kMetresPerMm, landmark->mutable_position());
  }
  v1::JawFrame* jaw_frame = bundle.mutable_jaw();
  SetPoint(spec.jaw.tmj_axis_point * kMetresPerMm, jaw_frame->mutable_tmj_axis_point());
  SetPoint(spec.jaw.tmj_axis_direction, jaw_frame->mutable_tmj_axis_direction());
  SetPoint(spec.jaw.slide_direction, jaw_frame->mutable_slide_direction());
  SetPoint(spec.jaw.condyle_left * kMetresPerMm, jaw_frame->mutable_condyle_left());
  SetPoint(spec.jaw.condyle_right * kMetresPerMm, jaw_frame->mutable_condyle_right());
  jaw_frame->set_opening_min_deg(spec.jaw.opening_min_deg);
  jaw_frame->set_opening_max_deg(spec.jaw.opening_max_deg);
  jaw_frame->set_slide_min_m(spec.jaw.slide_min_mm * kMetresPerMm);
  jaw_frame->set_slide_max_m(spec.jaw.slide_max_mm * kMetresPerMm);
  for (const auto& [name, surface] : spec.extra_bones) {
    v1::Surface* bone = bundle.add_extra_bones();
    bone->set_name(name);
    for (Eigen::Index v = 0; v < surface.vertices.rows(); ++v)
      for (int c = 0; c < 3; ++c) bone->add_vertices(surface.vertices(v, c) * kMetresPerMm);
    for (Eigen::Index f = 0; f < surface.triangles.rows(); ++f)
      for (int c = 0; c < 3; ++c) bone->add_triangles(surface.triangles(f, c));
  }

  v1::BuildInfo* build = bundle.mutable_build();
  build->set_physeme_version(PhysemeVersion());
  build->set_tetgen_switches(switches);
  build->set_quality(options.quality);
  build->set_requested_tets(options.target_tets);
  build->set_actual_tets(num_tets);
  build->set_seed(options.seed);
  build->set_spec_sha256(spec.sha256);
  build->set_max_volume_mm3(max_volume);
  build->set_max_marker_distance_m(max_distance * kMetresPerMm);

  ValidateBundle(bundle);  // a builder bug must not reach the disk
  const double final_ratio = static_cast<double>(num_tets) / options.target_tets;
  if (final_ratio > 1.5 || final_ratio < 0.67) {
    std::ostringstream note;
    note << "TetGen made " << num_tets << " tets for a target of " << options.target_tets;
    if (final_ratio > 1.5)
      note << ": the surface's triangles are smaller than tets of that size allow; use a coarser "
              "surface.obj for fewer tets";
    info.note = note.str();
  }
  if (!crashes.empty()) {
    std::ostringstream note;
    note << (info.note.empty() ? "" : "; ") << crashes.size()
         << " TetGen run(s) failed on merged facets and were repeated with a larger facet "
            "merge angle (first: "
         << crashes.front() << "); the mesh is from -" << switches;
    info.note += note.str();
  }
  info.max_volume_mm3 = max_volume;
  info.tetgen_switches = switches;
  info.tets = num_tets;
  info.nodes = num_nodes;
  info.max_marker_distance_mm = max_distance;
  info.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return bundle;
}

BuildSummary BuildModelDirectory(const std::string& spec_dir, const std::string& out_dir,
                                 const BuildOptions& options, bool overwrite) {
  const auto started = std::chrono::steady_clock::now();
  CheckBundleDestination(out_dir, overwrite);  // before minutes of meshing
  const AnatomySpec spec = ReadAnatomySpec(spec_dir);
  BuildSummary summary;
  const v1::ModelBundle bundle = BuildModel(spec, options, &summary);
  summary.bundle_sha256 = WriteBundle(bundle, out_dir, overwrite);
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return summary;
}

}  // namespace physeme::model
