#include "physeme/model/builder.h"

#include <tetgen.h>
#include <oneapi/tbb/parallel_for.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <iomanip>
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

// The raw TetGen result, millimetres.
struct TetGenMesh {
  std::vector<Eigen::Vector3d> nodes;
  std::vector<std::array<int, 4>> tets;            // positively oriented
  std::map<std::array<int, 3>, Region> face_region;  // sorted boundary face → region
};

std::string TetGenSwitches(double quality, double max_volume) {
  std::ostringstream s;
  s << std::setprecision(8) << "pzq" << quality << "a" << max_volume << "Q";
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
  return mesh;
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

bool BuildOptions::IsValid(std::string* why) const {
  auto fail = [why](const char* message) {
    if (why) *why = message;
    return false;
  };
  if (target_tets < 100) return fail("target_tets must be ≥ 100");
  if (!(quality >= 1.1) || !std::isfinite(quality))
    return fail("quality (radius-edge ratio bound) must be ≥ 1.1");
  if (!(max_marker_distance_mm > 0)) return fail("max_marker_distance_mm must be > 0");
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

  // --- TetGen, up to three runs to hit "about N tets" -------------------------
  // Quality refinement makes tets ~4× smaller than the volume bound on
  // average, and thin regions set a floor the bound cannot go below, so the
  // count is not ∝ 1/bound: after a first guess, fit N = C·bound^(−p) through
  // the runs made (p = 1 until two runs exist) and aim again; stop within ±15%.
  const double volume = SignedVolume(spec.surface);
  const std::vector<int> order = InputOrder(static_cast<int>(spec.surface.vertices.rows()), options.seed);
  double max_volume = 4.0 * volume / options.target_tets;
  std::string switches = TetGenSwitches(options.quality, max_volume);
  TetGenMesh tg = RunTetGen(spec.surface, order, switches);
  info.tetgen_runs = 1;
  double previous_volume = 0.0;
  double previous_count = 0.0;
  for (int run = 2; run <= 3; ++run) {
    const double count = static_cast<double>(tg.tets.size());
    const double ratio = count / options.target_tets;
    if (ratio >= 0.85 && ratio <= 1.15) break;
    double exponent = 1.0;
    if (previous_count > 0.0 && previous_count != count && previous_volume != max_volume)
      exponent = std::clamp(std::log(previous_count / count) / std::log(max_volume / previous_volume),
                            0.2, 1.5);
    previous_volume = max_volume;
    previous_count = count;
    max_volume *= std::pow(ratio, 1.0 / exponent);
    switches = TetGenSwitches(options.quality, max_volume);
    tg = RunTetGen(spec.surface, order, switches);
    info.tetgen_runs = run;
  }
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
  for (const auto& [key, value] : open) {
    if (value.second != 1) continue;
    auto region = tg.face_region.find(key);
    if (region == tg.face_region.end())
      throw std::runtime_error("TetGen left a boundary face without its region marker");
    const auto& tri = value.first;
    switch (region->second) {
      case Region::kSkin:
        for (int c : tri) bundle.add_skin_triangles(c);
        break;
      case Region::kCavity:
        for (int c : tri) bundle.add_cavity_triangles(c);
        break;
      case Region::kBoneFixed:
        for (int c : tri) fixed[c] = 1;
        break;
      case Region::kBoneJaw:
        for (int c : tri) jaw[c] = 1;
        break;
    }
  }
  for (int n = 0; n < num_nodes; ++n) {
    if (fixed[n]) bundle.add_fixed_nodes(n);
    else if (jaw[n]) bundle.add_jaw_nodes(n);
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
  std::vector<int> tet_muscle(num_tets, -1);
  std::vector<Eigen::Vector3d> tet_fiber(num_tets, Eigen::Vector3d::Zero());
  tbb::parallel_for(0, num_tets, [&](int t) {
    const auto& tet = tg.tets[t];
    const Eigen::Vector3d centroid =
        (tg.nodes[tet[0]] + tg.nodes[tet[1]] + tg.nodes[tet[2]] + tg.nodes[tet[3]]) / 4;
    double best = 1e300;
    for (int m = 0; m < static_cast<int>(geometry.size()); ++m) {
      const MuscleGeometry& g = geometry[m];
      if ((centroid.array() < g.lo.array()).any() || (centroid.array() > g.hi.array()).any()) continue;
      double nearest = 1e300;
      for (const Segment& s : g.segments) nearest = std::min(nearest, Distance(s, centroid));
      const bool member = g.surface ? Inside(*g.surface, centroid) : nearest <= g.radius;
      if (member && nearest < best) {
        best = nearest;
        tet_muscle[t] = m;
      }
    }
    if (tet_muscle[t] >= 0) tet_fiber[t] = FiberDirection(geometry[tet_muscle[t]], centroid);
  });
  std::vector<int> tets_per_muscle(spec.muscles.size(), 0);
  for (int t = 0; t < num_tets; ++t) {
    const int m = tet_muscle[t];
    bundle.add_tet_muscle(m);
    bundle.add_tet_material(m >= 0 ? spec.muscles[m].material : spec.default_material);
    for (int c = 0; c < 3; ++c) bundle.add_tet_fiber(tet_fiber[t][c]);
    if (m >= 0) ++tets_per_muscle[m];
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
