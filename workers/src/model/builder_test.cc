#include "physeme/model/builder.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "physeme/inverse/face_model.h"
#include "physeme/model/bundle.h"
#include "physeme/model/info.h"
#include "physeme/model/sha256.h"
#include "physeme/solve/newton.h"
#include "surface.h"
#include "test_spec.h"

namespace physeme::model {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

Eigen::Vector3d Node(const v1::ModelBundle& b, int n) {
  return Eigen::Vector3d(b.nodes(3 * n), b.nodes(3 * n + 1), b.nodes(3 * n + 2));
}

std::string ReadText(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// One build of the test spec, shared by the read-only tests.
class BuiltModel : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(testing::TempDir("built"));
    testing::WriteTestSpec(*dir_ / "spec");
    BuildOptions options;
    options.target_tets = 6000;
    spec_ = new AnatomySpec(ReadAnatomySpec((*dir_ / "spec").string()));
    bundle_ = new v1::ModelBundle(BuildModel(*spec_, options, &summary_));
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete dir_;
    delete spec_;
    delete bundle_;
  }
  static const v1::ModelBundle& bundle() { return *bundle_; }

  static fs::path* dir_;
  static AnatomySpec* spec_;
  static v1::ModelBundle* bundle_;
  static BuildSummary summary_;
};
fs::path* BuiltModel::dir_ = nullptr;
AnatomySpec* BuiltModel::spec_ = nullptr;
v1::ModelBundle* BuiltModel::bundle_ = nullptr;
BuildSummary BuiltModel::summary_;

TEST_F(BuiltModel, WritesBundleThatReadsBackEqualAndIsDeterministic) {
  const fs::path out = *dir_ / "out";
  const std::string sha = WriteBundle(bundle(), out.string());
  for (const char* file : {"model.pb", "skin.obj", "skin.ply", "manifest.json"})
    EXPECT_TRUE(fs::is_regular_file(out / file)) << file;
  const LoadedBundle loaded = ReadBundle(out.string());
  EXPECT_EQ(SerializeBundle(loaded.bundle), SerializeBundle(bundle()));
  EXPECT_EQ(loaded.sha256, sha);
  EXPECT_EQ(Sha256Hex(ReadText(out / "model.pb")), sha);
  const json manifest = json::parse(ReadText(out / "manifest.json"));
  EXPECT_EQ(manifest["model_pb_sha256"], sha);
  EXPECT_EQ(manifest["format_version"], 1);
  EXPECT_EQ(manifest["counts"]["tets"], bundle().tets_size() / 4);
  EXPECT_EQ(manifest["files"]["skin.obj"], Sha256Hex(ReadText(out / "skin.obj")));

  // Same spec and options → the same bytes.
  BuildOptions options;
  options.target_tets = 6000;
  EXPECT_EQ(SerializeBundle(BuildModel(*spec_, options)), SerializeBundle(bundle()));
  // Another seed permutes TetGen's input: a different, equally valid mesh.
  options.seed = 7;
  const v1::ModelBundle seeded = BuildModel(*spec_, options);
  EXPECT_EQ(seeded.build().seed(), 7u);
  EXPECT_NE(SerializeBundle(seeded), SerializeBundle(bundle()));
  EXPECT_EQ(ComputeBundleInfo(seeded).nonpositive_tets, 0);

  // An existing bundle is replaced only on request; a foreign directory never.
  EXPECT_THROW(WriteBundle(bundle(), out.string()), std::invalid_argument);
  EXPECT_NO_THROW(WriteBundle(seeded, out.string(), /*overwrite=*/true));
  EXPECT_EQ(ReadBundle(out.string()).bundle.build().seed(), 7u);
  // The manifest guards model.pb: a bundle whose bytes changed is refused.
  fs::copy(out, *dir_ / "edited", fs::copy_options::recursive);
  {
    std::ofstream pb(*dir_ / "edited" / "model.pb", std::ios::binary | std::ios::trunc);
    pb << SerializeBundle(bundle());  // valid, but not the bytes of `seeded`
  }
  EXPECT_THROW(ReadBundle((*dir_ / "edited").string()), std::invalid_argument);
  EXPECT_NO_THROW(ReadBundle((*dir_ / "edited" / "model.pb").string()));  // a bare file has no manifest
  fs::remove_all(*dir_ / "edited");
  // "dir/" names the same bundle as "dir".
  EXPECT_NO_THROW(WriteBundle(bundle(), (*dir_ / "slash").string() + "/"));
  EXPECT_TRUE(fs::is_regular_file(*dir_ / "slash" / "model.pb"));
  fs::create_directories(*dir_ / "foreign");
  EXPECT_THROW(WriteBundle(bundle(), (*dir_ / "foreign").string(), true), std::invalid_argument);
  for (const auto& entry : fs::directory_iterator(*dir_))
    EXPECT_NE(entry.path().filename().string()[0], '.') << "left behind: " << entry.path();
}

TEST_F(BuiltModel, TetsArePositiveAndTheMeshIsValid) {
  const BundleInfo info = ComputeBundleInfo(bundle());
  EXPECT_EQ(info.nonpositive_tets, 0);
  EXPECT_GT(info.min_dihedral_deg, 0);
  EXPECT_NEAR(info.volume_cm3, (80.0 * 20 * 60 - 30.0 * 20 * 4) / 1000, 1e-9);
  EXPECT_EQ(info.tets, summary_.tets);
  const mesh::TetMesh mesh = ToTetMesh(bundle());
  EXPECT_EQ(mesh.num_tets(), info.tets);
  EXPECT_EQ(mesh.num_nodes(), info.nodes);
  EXPECT_EQ(static_cast<int>(mesh.fixed_nodes().size()), info.fixed_nodes);
  // TetMesh's own boundary = skin + cavity + bone faces.
  EXPECT_GT(mesh.surface_triangles().rows(), info.skin_triangles + info.cavity_triangles);
  // Every node belongs to a tet (TetGen's unused points are dropped).
  std::vector<char> used(info.nodes, 0);
  for (int c : bundle().tets()) used[c] = 1;
  EXPECT_EQ(std::count(used.begin(), used.end(), 1), info.nodes);
}

TEST_F(BuiltModel, MusclesHaveTetsUnitFibersAndTheirMaterial) {
  const v1::ModelBundle& b = bundle();
  ASSERT_EQ(b.muscles_size(), 3);
  int muscle_material = -1, fat = -1;
  for (int m = 0; m < b.materials_size(); ++m) {
    if (b.materials(m).name() == "muscle") muscle_material = m;
    if (b.materials(m).name() == "fat") fat = m;
  }
  const BundleInfo info = ComputeBundleInfo(b);
  for (const auto& muscle : b.muscles()) {
    EXPECT_GT(muscle.tet_count(), 10) << muscle.name();
    EXPECT_EQ(info.tets_per_muscle.at(muscle.name()), muscle.tet_count());
  }
  EXPECT_EQ(b.muscles(2).side(), v1::Muscle::SIDE_LEFT);
  EXPECT_DOUBLE_EQ(b.muscles(0).radius_m(), 0.004);
  EXPECT_EQ(b.muscles(1).fiber_count(), 2);
  for (int t = 0; t < b.tets_size() / 4; ++t) {
    const Eigen::Vector3d d(b.tet_fiber(3 * t), b.tet_fiber(3 * t + 1), b.tet_fiber(3 * t + 2));
    Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
    for (int c = 0; c < 4; ++c) centroid += Node(b, b.tets(4 * t + c)) / 4;
    const int m = b.tet_muscle(t);
    if (m < 0) {
      EXPECT_EQ(d.norm(), 0.0);
      EXPECT_EQ(b.tet_material(t), fat);
      continue;
    }
    EXPECT_NEAR(d.norm(), 1.0, 1e-12);
    EXPECT_EQ(b.tet_material(t), muscle_material);
    // The vertical levator well away from the lip tube runs along z.
    if (m == 2 && centroid.z() > 0.051) {
      EXPECT_GT(std::abs(d.z()), 0.99) << t;
    }
    // The upper lip tube runs mostly along x.
    if (m == 0) {
      EXPECT_GT(std::abs(d.x()), 0.95) << t;
    }
  }
  // Where the levator crosses the upper lip tube, the nearer fibre wins: a
  // tet whose centroid lies inside both tubes belongs to the muscle whose
  // fibre is nearer (lip: (5, 10, 45)–(40, 8, 46)–(75, 10, 45) mm, radius 4;
  // levator: (45, 12, 36)–(45, 12, 56) mm, radius 3).
  auto distance = [](const Eigen::Vector3d& p, const Eigen::Vector3d& a, const Eigen::Vector3d& e) {
    const double t = std::clamp((p - a).dot(e - a) / (e - a).squaredNorm(), 0.0, 1.0);
    return (a + t * (e - a) - p).norm();
  };
  int in_both = 0;
  for (int t = 0; t < b.tets_size() / 4; ++t) {
    Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
    for (int c = 0; c < 4; ++c) centroid += Node(b, b.tets(4 * t + c)) * 1e3 / 4;  // mm
    const double lip = std::min(distance(centroid, {5, 10, 45}, {40, 8, 46}),
                                distance(centroid, {40, 8, 46}, {75, 10, 45}));
    const double levator = distance(centroid, {45, 12, 36}, {45, 12, 56});
    if (lip >= 4.0 || levator >= 3.0 || std::abs(lip - levator) < 1e-6) continue;
    ++in_both;
    EXPECT_EQ(b.tet_muscle(t), lip < levator ? 0 : 2) << t << ": lip " << lip << " mm, levator "
                                                      << levator << " mm";
  }
  EXPECT_GT(in_both, 0);
}

TEST_F(BuiltModel, NodeSetsAreDisjointNonEmptyAndOnTheirBones) {
  const v1::ModelBundle& b = bundle();
  ASSERT_GT(b.fixed_nodes_size(), 0);
  ASSERT_GT(b.jaw_nodes_size(), 0);
  std::set<int> fixed(b.fixed_nodes().begin(), b.fixed_nodes().end());
  bool boundary_line_fixed = false;
  for (int n : b.fixed_nodes()) {
    const Eigen::Vector3d x = Node(b, n);
    EXPECT_NEAR(x.y(), 0.020, 1e-12);
    EXPECT_GE(x.z(), 0.028 - 1e-12);
    boundary_line_fixed |= std::abs(x.z() - 0.028) < 1e-12;
  }
  EXPECT_TRUE(boundary_line_fixed) << "nodes on both bones must be fixed";
  for (int n : b.jaw_nodes()) {
    EXPECT_FALSE(fixed.count(n));
    const Eigen::Vector3d x = Node(b, n);
    EXPECT_NEAR(x.y(), 0.020, 1e-12);
    EXPECT_LE(x.z(), 0.028 + 1e-12);
    // On z = 28 mm only the mouth slot's floor edge (bone_jaw + cavity) is jaw.
    if (x.z() > 0.028 - 1e-12) {
      EXPECT_GE(x.x(), 0.025 - 1e-12);
      EXPECT_LE(x.x(), 0.055 + 1e-12);
    }
  }
}

TEST_F(BuiltModel, MarkersLieOnTheSkin) {
  const v1::ModelBundle& b = bundle();
  ASSERT_EQ(b.markers_size(), 7);
  const int num_skin = b.skin_triangles_size() / 3;
  std::set<std::string> rigid;
  for (const v1::Marker& marker : b.markers()) {
    if (marker.rigid()) rigid.insert(marker.name());
    const int f = marker.triangle();
    Eigen::Vector3d q = Eigen::Vector3d::Zero();
    for (int k = 0; k < 3; ++k) q += marker.barycentric(k) * Node(b, b.skin_triangles(3 * f + k));
    // Brute-force closest skin point to the spec's marker position (m).
    Eigen::Vector3d p = Eigen::Vector3d::Zero();
    for (const auto& ms : spec_->markers)
      if (ms.name == marker.name()) p = ms.position * 1e-3;
    double best = 1e300;
    Eigen::Vector3d closest = Eigen::Vector3d::Zero();
    for (int g = 0; g < num_skin; ++g) {
      Eigen::Vector3d bary;
      const Eigen::Vector3d c = ClosestPointOnTriangle(p, Node(b, b.skin_triangles(3 * g)),
                                                       Node(b, b.skin_triangles(3 * g + 1)),
                                                       Node(b, b.skin_triangles(3 * g + 2)), &bary);
      if ((c - p).norm() < best) best = (c - p).norm(), closest = c;
    }
    EXPECT_LT((q - closest).norm(), 1e-9) << marker.name();
    EXPECT_LE((p - q).norm(), b.build().max_marker_distance_m() + 1e-12);
    // Markers off a face's interior are reconstructed exactly by the offset.
    const Eigen::Vector3d a = Node(b, b.skin_triangles(3 * f)), bb = Node(b, b.skin_triangles(3 * f + 1)),
                          c = Node(b, b.skin_triangles(3 * f + 2));
    const Eigen::Vector3d normal = (bb - a).cross(c - a).normalized();
    if (marker.name() != "m_edge") {
      EXPECT_LT((q + marker.offset_m() * normal - p).norm(), 1e-9) << marker.name();
      EXPECT_GT(marker.offset_m(), 0) << marker.name() << " is outside the skin";
    }
  }
  EXPECT_EQ(rigid, (std::set<std::string>{"r_top_left", "r_top_right"}));
  EXPECT_NEAR(b.build().max_marker_distance_m(), 1e-3, 1e-9);  // m_lower
  ASSERT_EQ(b.landmarks_size(), 2);
  EXPECT_EQ(b.landmarks(1).name(), "stomion");  // sorted
  EXPECT_DOUBLE_EQ(b.landmarks(1).position(2), 0.030);
  EXPECT_DOUBLE_EQ(b.jaw().slide_max_m(), 0.006);
  EXPECT_DOUBLE_EQ(b.jaw().tmj_axis_point(1), 0.040);
}

TEST_F(BuiltModel, SkinFilesHoldTheSkinInMillimetres) {
  const fs::path out = *dir_ / "files";
  WriteBundle(bundle(), out.string());
  std::istringstream obj(ReadText(out / "skin.obj"));
  std::string line;
  int faces = 0;
  double max_coordinate = 0;
  while (std::getline(obj, line)) {
    if (line.rfind("f ", 0) == 0) ++faces;
    if (line.rfind("v ", 0) == 0) {
      std::istringstream words(line.substr(2));
      double x, y, z;
      words >> x >> y >> z;
      max_coordinate = std::max({max_coordinate, x, y, z});
    }
  }
  EXPECT_EQ(faces, bundle().skin_triangles_size() / 3);
  EXPECT_NEAR(max_coordinate, 80.0, 1e-9);
  EXPECT_NE(ReadText(out / "skin.ply").find("element face " + std::to_string(faces)),
            std::string::npos);
}

TEST(ModelBuilder, ResolutionKnobIsMonotoneAndQualityBoundHolds) {
  const fs::path dir = testing::TempDir("resolution");
  testing::WriteTestSpec(dir / "spec");
  const AnatomySpec spec = ReadAnatomySpec((dir / "spec").string());
  int previous = 0;
  for (int target : {2000, 8000}) {
    for (double quality : {1.5, 1.3, 2.0}) {
      BuildOptions options;
      options.target_tets = target;
      options.quality = quality;
      const v1::ModelBundle b = BuildModel(spec, options);
      const BundleInfo info = ComputeBundleInfo(b);
      const std::string where = std::to_string(target) + " tets, q " + std::to_string(quality);
      EXPECT_GT(info.tets, 0.7 * target) << where;
      EXPECT_LT(info.tets, 1.4 * target) << where;
      EXPECT_EQ(info.nonpositive_tets, 0) << where;
      // TetGen 1.5 keeps a bad tet when the Steiner point at its circumcentre
      // is rejected: inside a vertex's protecting ball, nearly on an existing
      // vertex, or encroaching a boundary face it cannot split
      // (splittetrahedron: ENCVERTEX / NEARVERTEX / BADELEMENT). Only for
      // bounds ≥ 2 is the bound a theorem (Shewchuk). So: below 2, a handful
      // of tets (≤ 0.1%) may exceed it, by at most 15%; at 2 it holds.
      EXPECT_LE(info.tets_above_quality_bound, 0.001 * info.tets) << where;
      EXPECT_LE(info.max_radius_edge_ratio, 1.15 * quality) << where;
      if (quality >= 2.0) {
        EXPECT_LE(info.max_radius_edge_ratio, quality + 1e-9) << where;
      }
      if (quality == 1.5) {
        EXPECT_GT(info.tets, previous) << where;
        previous = info.tets;
      }
    }
  }
  fs::remove_all(dir);
}

// A fascicle whose tube holds only centroids nearer a neighbour's fibre (here a
// second levator slip on the levator's own fibre: every tie goes to the first) takes
// the one centroid nearest its fibre from the neighbour, which keeps the rest; a tube
// holding no centroid at all is still refused (BadSpecsAreRejectedAndWriteNothing).
TEST(ModelBuilder, AShadowedFascicleTakesTheTetNearestItsFibre) {
  const fs::path dir = testing::TempDir("shadowed");
  json spec = testing::TestAnatomyJson();
  BuildOptions options;
  options.target_tets = 2000;
  testing::WriteTestSpec(dir / "alone", spec, testing::TestSurfaceObj());
  const v1::ModelBundle alone = BuildModel(ReadAnatomySpec((dir / "alone").string()), options);
  json slip = spec["muscles"][2];
  slip["name"] = "levator_slip_l";
  spec["muscles"].push_back(slip);
  testing::WriteTestSpec(dir / "slip", spec, testing::TestSurfaceObj());
  const v1::ModelBundle b = BuildModel(ReadAnatomySpec((dir / "slip").string()), options);
  ASSERT_EQ(b.muscles_size(), 4);
  EXPECT_EQ(b.muscles(3).tet_count(), 1);
  EXPECT_EQ(b.muscles(2).tet_count(), alone.muscles(2).tet_count() - 1);
  EXPECT_EQ(b.muscles(0).tet_count(), alone.muscles(0).tet_count());
  auto to_fibre = [&](int t) {  // mm from the levator's fibre, (45, 12, 36)-(45, 12, 56)
    Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
    for (int c = 0; c < 4; ++c) centroid += Node(b, b.tets(4 * t + c)) * 1e3 / 4;
    const double z = std::clamp(centroid.z(), 36.0, 56.0);
    return (centroid - Eigen::Vector3d(45, 12, z)).norm();
  };
  int taken = -1;
  double nearest_kept = 1e300;
  for (int t = 0; t < b.tets_size() / 4; ++t) {
    if (b.tet_muscle(t) == 3) taken = t;
    if (b.tet_muscle(t) == 2) nearest_kept = std::min(nearest_kept, to_fibre(t));
    EXPECT_EQ(b.tet_muscle(t) == 2 || b.tet_muscle(t) == 3, alone.tet_muscle(t) == 2) << t;
  }
  ASSERT_GE(taken, 0);
  EXPECT_LE(to_fibre(taken), nearest_kept);
  const Eigen::Vector3d d(b.tet_fiber(3 * taken), b.tet_fiber(3 * taken + 1),
                          b.tet_fiber(3 * taken + 2));
  EXPECT_NEAR(d.norm(), 1.0, 1e-12);
}

TEST(ModelBuilder, MuscleGivenAsClosedSurfaceAndExtraBones) {
  const fs::path dir = testing::TempDir("surface_muscle");
  json spec = testing::TestAnatomyJson();
  spec["muscles"][2].erase("radius_mm");
  spec["muscles"][2]["surface"] = "levator.obj";
  spec["extra_bones"] = {"teeth.obj"};
  testing::WriteTestSpec(dir / "spec", spec, testing::TestSurfaceObj());
  // A closed box x 40..50, y 8..16, z 36..56 mm (quads, outward).
  const std::string box =
      "v 40 8 36\nv 50 8 36\nv 50 16 36\nv 40 16 36\nv 40 8 56\nv 50 8 56\nv 50 16 56\nv 40 16 56\n"
      "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n";
  std::ofstream(dir / "spec" / "levator.obj") << box;
  std::ofstream(dir / "spec" / "teeth.obj") << box;
  BuildOptions options;
  options.target_tets = 4000;
  const v1::ModelBundle b = BuildModel(ReadAnatomySpec((dir / "spec").string()), options);
  EXPECT_DOUBLE_EQ(b.muscles(2).radius_m(), 0.0);
  int inside = 0;
  for (int t = 0; t < b.tets_size() / 4; ++t) {
    Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
    for (int c = 0; c < 4; ++c) centroid += Node(b, b.tets(4 * t + c)) / 4;
    const bool in_box = (centroid.array() > Eigen::Array3d(0.040, 0.008, 0.036)).all() &&
                        (centroid.array() < Eigen::Array3d(0.050, 0.016, 0.056)).all();
    if (b.tet_muscle(t) == 2) {
      EXPECT_TRUE(in_box) << t;
      ++inside;
    } else if (in_box) {
      EXPECT_EQ(b.tet_muscle(t), 0) << "only the (nearer) lip tube may take a box tet";
    }
  }
  EXPECT_EQ(inside, b.muscles(2).tet_count());
  EXPECT_GT(inside, 20);
  ASSERT_EQ(b.extra_bones_size(), 1);
  EXPECT_EQ(b.extra_bones(0).name(), "teeth.obj");
  EXPECT_EQ(b.extra_bones(0).vertices_size(), 24);
  EXPECT_EQ(b.extra_bones(0).triangles_size(), 36);
  EXPECT_DOUBLE_EQ(b.extra_bones(0).vertices(3 * 6 + 2), 0.056);
  fs::remove_all(dir);
}

// --- bad specs ---------------------------------------------------------------

struct BadSpec {
  const char* name;
  std::function<void(json*, std::string*)> edit;  // edits anatomy.json / surface.obj
  const char* message;                            // expected in the error
};

std::string FirstFaceEdge(const std::string& obj, int* a, int* b) {
  std::istringstream in(obj);
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("f ", 0) == 0) {
      std::istringstream words(line.substr(2));
      words >> *a >> *b;
      break;
    }
  return obj;
}

int CountVertices(const std::string& obj) {
  std::istringstream in(obj);
  std::string line;
  int n = 0;
  while (std::getline(in, line)) n += line.rfind("v ", 0) == 0;
  return n;
}

TEST(ModelBuilder, BadSpecsAreRejectedAndWriteNothing) {
  const std::vector<BadSpec> cases = {
      {"non_manifold",
       [](json*, std::string* obj) {
         int a = 0, b = 0;
         FirstFaceEdge(*obj, &a, &b);
         const int n = CountVertices(*obj) + 1;
         *obj += "v 40 -5 10\ng skin\nf " + std::to_string(a) + " " + std::to_string(b) + " " +
                 std::to_string(n) + "\n";
       },
       "faces (non-manifold)"},
      {"open",
       [](json*, std::string* obj) { obj->erase(obj->rfind("f "), std::string::npos); },
       "the surface is open"},
      {"self_intersecting",
       [](json*, std::string* obj) {
         const int n = CountVertices(*obj);
         auto id = [n](int k) { return std::to_string(n + k); };
         *obj += "v 40 -5 10\nv 44 -5 10\nv 42 -5 14\nv 42 5 12\ng skin\n";
         *obj += "f " + id(1) + " " + id(3) + " " + id(2) + "\n";
         *obj += "f " + id(1) + " " + id(2) + " " + id(4) + "\n";
         *obj += "f " + id(2) + " " + id(3) + " " + id(4) + "\n";
         *obj += "f " + id(3) + " " + id(1) + " " + id(4) + "\n";
       },
       "intersect (self-intersecting surface)"},
      {"flipped_face",
       [](json*, std::string* obj) {
         const size_t at = obj->find("\nf ") + 3, end = obj->find('\n', at);
         std::istringstream words(obj->substr(at, end - at));
         std::string a, b, c, d;
         words >> a >> b >> c >> d;
         obj->replace(at, end - at, d + " " + c + " " + b + " " + a);
       },
       "(inconsistent orientation)"},
      {"fiber_outside",
       [](json* spec, std::string*) { (*spec)["muscles"][0]["fibers"][0][1] = {40, -10, 46}; },
       "muscles[0].fibers[0][1]: point (40, -10, 46) mm is outside the flesh volume"},
      {"no_group",
       [](json*, std::string* obj) { obj->insert(obj->find("g "), "f 1 2 3\n"); },
       "face outside any region group"},
      {"unknown_group",
       [](json*, std::string* obj) { obj->replace(obj->find("g cavity"), 8, "g lips"); },
       "unknown region group 'lips'"},
      {"missing_surface",
       [](json* spec, std::string*) { (*spec)["surface"] = "nowhere.obj"; },
       "nowhere.obj: cannot open"},
      {"unknown_material",
       [](json* spec, std::string*) { (*spec)["muscles"][1]["material"] = "bone"; },
       "muscles[1].material: unknown material \"bone\""},
      {"missing_jaw", [](json* spec, std::string*) { spec->erase("jaw"); }, "jaw: missing"},
      {"thin_muscle",
       [](json* spec, std::string*) { (*spec)["muscles"][2]["radius_mm"] = 0.01; },
       "(levator_l) contains no tet centroid"},
      {"far_marker",
       [](json* spec, std::string*) { (*spec)["markers"][0]["position"] = {40, -30, 45}; },
       "markers[0] (m_upper) is 30 mm from the skin"},
  };
  const fs::path dir = testing::TempDir("bad");
  BuildOptions options;
  options.target_tets = 1000;
  for (const BadSpec& bad : cases) {
    json spec = testing::TestAnatomyJson();
    std::string obj = testing::TestSurfaceObj();
    bad.edit(&spec, &obj);
    const fs::path spec_dir = dir / bad.name, out = dir / (std::string(bad.name) + "_out");
    testing::WriteTestSpec(spec_dir, spec, obj);
    try {
      BuildModelDirectory(spec_dir.string(), out.string(), options);
      ADD_FAILURE() << bad.name << ": no error";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(bad.message), std::string::npos)
          << bad.name << ": " << e.what();
    }
    EXPECT_FALSE(fs::exists(out)) << bad.name;
  }
  // A missing anatomy.json, and a malformed one.
  fs::create_directories(dir / "empty");
  try {
    BuildModelDirectory((dir / "empty").string(), (dir / "empty_out").string(), options);
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("anatomy.json: cannot open"), std::string::npos) << e.what();
  }
  testing::WriteTestSpec(dir / "malformed");
  {
    std::string text = ReadText(dir / "malformed" / "anatomy.json");
    std::ofstream(dir / "malformed" / "anatomy.json") << text.substr(0, text.size() / 2);
  }
  try {
    BuildModelDirectory((dir / "malformed").string(), (dir / "malformed_out").string(), options);
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("anatomy.json: malformed JSON"), std::string::npos)
        << e.what();
  }
  EXPECT_FALSE(fs::exists(dir / "malformed_out"));
  EXPECT_FALSE(fs::exists(dir / "empty_out"));
  for (const auto& entry : fs::directory_iterator(dir))
    EXPECT_NE(entry.path().filename().string()[0], '.') << "left behind: " << entry.path();
  fs::remove_all(dir);
}

// The back above the slot slides on the skull instead of being held by it: its
// nodes become sliding nodes (free) on the back's plane with the outward normal,
// and in a solve they move along the back but not off it, while the nodes of the
// mandible's back (held) do not move at all.
TEST(ModelBuilder, SlidingRegionsGiveFreeNodesThatStayOnTheBone) {
  const fs::path dir = testing::TempDir("sliding");
  std::string obj = testing::TestSurfaceObj();
  obj.replace(obj.find("g bone_fixed"), 12, "g slide_fixed");
  testing::WriteTestSpec(dir / "spec", testing::TestAnatomyJson(), obj);
  BuildOptions options;
  options.target_tets = 3000;
  const v1::ModelBundle b = BuildModel(ReadAnatomySpec((dir / "spec").string()), options);
  ASSERT_GT(b.slide_nodes_size(), 10);
  EXPECT_EQ(b.slide_lift_off_size(), 0);  // Two-sided unless the spec says "sliding_lift_off".
  {
    nlohmann::json lifting = testing::TestAnatomyJson();
    lifting["sliding_lift_off"] = true;
    testing::WriteTestSpec(dir / "lifting", lifting, obj);
    const v1::ModelBundle l = BuildModel(ReadAnatomySpec((dir / "lifting").string()), options);
    ASSERT_EQ(l.slide_lift_off_size(), l.slide_nodes_size());
    for (bool flag : l.slide_lift_off()) EXPECT_TRUE(flag);
    lifting["sliding_lift_off"] = "yes";
    testing::WriteTestSpec(dir / "bad_lifting", lifting, obj);
    EXPECT_THROW(ReadAnatomySpec((dir / "bad_lifting").string()), std::invalid_argument);
  }
  ASSERT_EQ(b.slide_curvatures_size(), 9 * b.slide_nodes_size());
  EXPECT_EQ(b.fixed_nodes_size(), 0);
  ASSERT_GT(b.jaw_nodes_size(), 0);
  const std::set<int> jaw(b.jaw_nodes().begin(), b.jaw_nodes().end());
  double area = 0.0;
  for (int i = 0; i < b.slide_nodes_size(); ++i) {
    const int n = b.slide_nodes(i);
    EXPECT_FALSE(jaw.count(n)) << "the line z = 28 mm is on both bones: the jaw holds it";
    const Eigen::Vector3d x = Node(b, n);
    EXPECT_NEAR(x.y(), 0.020, 1e-12);
    EXPECT_GT(x.z(), 0.028 + 1e-9);
    EXPECT_NEAR(b.slide_normals(3 * i + 1), 1.0, 1e-9);  // +y: out of the flesh, into the bone.
    EXPECT_FALSE(b.slide_on_jaw(i));
    area += b.slide_areas_m2(i);
    for (int k = 0; k < 9; ++k) EXPECT_NEAR(b.slide_curvatures(9 * i + k), 0.0, 1e-6);  // Flat.
  }
  // The back above the slot is 80 × 32 mm; the nodes on its lower edge are the
  // jaw's, and those on its other edges carry a share of the sides and the top.
  EXPECT_GT(area, 0.9 * 80e-3 * 32e-3);
  EXPECT_LT(area, 1.3 * 80e-3 * 32e-3) << area;

  const inverse::FaceModel model = inverse::FaceModel::FromBundle(b);
  solve::QuasistaticSolver solver(model.assembler());
  mesh::NodeMatrix x = model.mesh().rest_positions();
  Eigen::VectorXd a = Eigen::VectorXd::Zero(model.num_muscles());
  a(0) = a(2) = 1.0;  // The upper lip's ring and the vertical muscle.
  const solve::NewtonSummary summary = solver.Solve(a, Eigen::Vector3d::Zero(), &x);
  ASSERT_EQ(summary.status, solve::NewtonStatus::kConverged) << summary.message;
  double along = 0.0, off = 0.0;
  for (int n : b.slide_nodes()) {
    const Eigen::Vector3d d = (x.row(n) - model.mesh().rest_positions().row(n)).transpose();
    along = std::max(along, std::hypot(d.x(), d.z()));
    off = std::max(off, std::abs(d.y()));
  }
  EXPECT_GT(along, 1e-4);          // The back slides (over 0.1 mm) ...
  EXPECT_LT(off, 1e-3 * along);    // ... staying on the bone's plane.
  for (int n : b.jaw_nodes())
    EXPECT_LT((x.row(n) - model.mesh().rest_positions().row(n)).norm(), 1e-12);
  fs::remove_all(dir);
}

// The test spec with the slot's walls as the oral surface and a pressure
// actuator, "mouth_air", of up to 2 kPa on them; Build writes it and builds it
// with `options` (~3000 tets).
struct MouthAirSpec {
  std::string obj = [] {
    std::string o = testing::TestSurfaceObj();
    o.replace(o.find("g cavity"), 8, "g oral");
    return o;
  }();
  nlohmann::json anatomy = [] {
    nlohmann::json a = testing::TestAnatomyJson();
    a["pressures"] = {{{"name", "mouth_air"}, {"max_pressure_pa", 2000.0}}};
    return a;
  }();

  BuildOptions options = [] {
    BuildOptions o;
    o.target_tets = 3000;
    return o;
  }();

  v1::ModelBundle Build(const fs::path& dir) const {
    testing::WriteTestSpec(dir, anatomy, obj);
    return BuildModel(ReadAnatomySpec(dir.string()), options);
  }
};

// A muscle's resting tone travels from the spec to the bundle, its info and the
// inverse's activation range; a tone outside [0, 1) is refused in the spec and in
// the bundle, and a pressure actuator has none. So does the passive fibre curve's
// scale, to the fibre's p1.
TEST(ModelBuilder, RestingTonesAndPassiveStressesReachTheModel) {
  const fs::path dir = testing::TempDir("tone");
  MouthAirSpec spec;
  nlohmann::json& anatomy = spec.anatomy;
  const std::string& obj = spec.obj;
  anatomy["muscles"][0]["rest_tone"] = 0.15;
  anatomy["muscles"][1]["passive_stress_pa"] = 1.5e4;
  const v1::ModelBundle b = spec.Build(dir / "spec");
  const int fibre_muscles = static_cast<int>(anatomy["muscles"].size());
  EXPECT_DOUBLE_EQ(b.muscles(0).rest_tone(), 0.15);
  for (int m = 1; m <= fibre_muscles; ++m) EXPECT_EQ(b.muscles(m).rest_tone(), 0.0) << m;
  const BundleInfo info = ComputeBundleInfo(b);
  ASSERT_EQ(info.rest_tones.size(), 1u);
  EXPECT_DOUBLE_EQ(info.rest_tones.at(b.muscles(0).name()), 0.15);
  const inverse::FaceModel model = inverse::FaceModel::FromBundle(b);
  EXPECT_DOUBLE_EQ(model.activation_lower()(0), -0.15);
  EXPECT_DOUBLE_EQ(model.activation_upper()(0), 0.85);
  EXPECT_EQ(model.activation_lower()(fibre_muscles), 0.0);
  EXPECT_EQ(model.activation_upper()(fibre_muscles), 1.0);
  EXPECT_DOUBLE_EQ(b.muscles(1).passive_stress_pa(), 1.5e4);
  EXPECT_EQ(b.muscles(0).passive_stress_pa(), 0.0);
  const fem::Materials& materials = model.assembler().materials();
  EXPECT_DOUBLE_EQ(materials.muscles[1].p1, 1.5e4 / b.muscles(1).sigma_max_pa());
  EXPECT_DOUBLE_EQ(materials.muscles[0].p1, material::FiberParams{}.p1);

  v1::ModelBundle bad = b;
  bad.mutable_muscles(fibre_muscles)->set_rest_tone(0.1);
  try {
    ValidateBundle(bad);
    ADD_FAILURE() << "a pressure actuator with a tone passed";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("a pressure actuator has no resting tone"),
              std::string::npos) << e.what();
  }
  bad = b;
  bad.mutable_muscles(fibre_muscles)->set_passive_stress_pa(1e4);
  EXPECT_THROW(ValidateBundle(bad), std::invalid_argument);
  bad = b;
  bad.mutable_muscles(1)->set_passive_stress_pa(-1.0);
  EXPECT_THROW(ValidateBundle(bad), std::invalid_argument);
  {
    nlohmann::json negative = anatomy;
    negative["muscles"][1]["passive_stress_pa"] = -1.0;
    testing::WriteTestSpec(dir / "negative", negative, obj);
    try {
      ReadAnatomySpec((dir / "negative").string());
      ADD_FAILURE() << "a negative passive_stress_pa passed";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("muscles[1].passive_stress_pa"), std::string::npos)
          << e.what();
    }
  }
  for (const double tone : {1.0, -0.1}) {
    bad = b;
    bad.mutable_muscles(0)->set_rest_tone(tone);
    EXPECT_THROW(ValidateBundle(bad), std::invalid_argument) << tone;
    anatomy["muscles"][0]["rest_tone"] = tone;
    testing::WriteTestSpec(dir / "bad", anatomy, obj);
    try {
      ReadAnatomySpec((dir / "bad").string());
      ADD_FAILURE() << "a spec with rest_tone " << tone << " passed";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("muscles[0].rest_tone"), std::string::npos) << e.what();
    }
  }
}

// The slot's walls face the air in the mouth (oral) and a pressure actuator pushes
// on them: it comes after the muscles, its triangles cover the walls, and in a
// solve it widens the slot (the walls move out of it, into the flesh).
TEST(ModelBuilder, PressureActuatorsPushOnTheOralSurface) {
  const fs::path dir = testing::TempDir("pressure");
  MouthAirSpec spec;
  nlohmann::json& anatomy = spec.anatomy;
  const std::string& obj = spec.obj;
  const BuildOptions& options = spec.options;
  const v1::ModelBundle b = spec.Build(dir / "spec");
  const int fibre_muscles = static_cast<int>(anatomy["muscles"].size());
  ASSERT_EQ(b.muscles_size(), fibre_muscles + 1);
  const v1::Muscle& air = b.muscles(fibre_muscles);
  EXPECT_EQ(air.name(), "mouth_air");
  EXPECT_EQ(air.tet_count(), 0);
  EXPECT_DOUBLE_EQ(air.sigma_max_pa(), 2000.0);
  // The walls: top and bottom 30 × 20 mm, the ends 4 × 20 mm; also free.
  ASSERT_EQ(air.pressure_triangles_size(), b.cavity_triangles_size());
  Eigen::Vector3d area_vector = Eigen::Vector3d::Zero();
  double area = 0.0;
  for (int t = 0; t < air.pressure_triangles_size() / 3; ++t) {
    const Eigen::Vector3d a = Node(b, air.pressure_triangles(3 * t));
    const Eigen::Vector3d c1 = Node(b, air.pressure_triangles(3 * t + 1)) - a;
    const Eigen::Vector3d c2 = Node(b, air.pressure_triangles(3 * t + 2)) - a;
    area += 0.5 * c1.cross(c2).norm();
    area_vector += 0.5 * c1.cross(c2);
  }
  EXPECT_NEAR(area, (2 * 30 * 20 + 2 * 4 * 20) * 1e-6, 1e-9);
  EXPECT_LT(area_vector.norm(), 1e-9);  // Opposite walls: the pushes cancel.
  const BundleInfo info = ComputeBundleInfo(b);
  EXPECT_EQ(info.triangles_per_pressure.at("mouth_air"), air.pressure_triangles_size() / 3);
  EXPECT_EQ(info.tets_per_muscle.count("mouth_air"), 0u);

  const inverse::FaceModel model = inverse::FaceModel::FromBundle(b);
  ASSERT_EQ(model.num_muscles(), fibre_muscles + 1);
  solve::QuasistaticSolver solver(model.assembler());
  mesh::NodeMatrix x = model.mesh().rest_positions();
  Eigen::VectorXd a = Eigen::VectorXd::Zero(model.num_muscles());
  a(fibre_muscles) = 1.0;
  const solve::NewtonSummary summary = solver.Solve(a, Eigen::Vector3d::Zero(), &x);
  ASSERT_EQ(summary.status, solve::NewtonStatus::kConverged) << summary.message;
  // The slot (z in 28..32 mm, x in 25..55): its top wall rises, its bottom sinks.
  double top = 0.0, bottom = 0.0;
  int top_count = 0, bottom_count = 0;
  for (int k = 0; k < air.pressure_triangles_size(); ++k) {
    const int n = air.pressure_triangles(k);
    const Eigen::Vector3d rest = model.mesh().rest_positions().row(n).transpose();
    if (rest.x() < 0.026 || rest.x() > 0.054 || rest.y() > 0.018) continue;
    const double dz = x(n, 2) - rest.z();
    if (std::abs(rest.z() - 0.032) < 1e-9) top += dz, ++top_count;
    if (std::abs(rest.z() - 0.028) < 1e-9) bottom += dz, ++bottom_count;
  }
  ASSERT_GT(top_count, 0);
  ASSERT_GT(bottom_count, 0);
  EXPECT_GT(top / top_count, 1e-6);
  EXPECT_LT(bottom / bottom_count, -1e-6);

  // A side takes the triangles on its side of x = 0: the box lies at x > 0.
  {
    nlohmann::json sided = anatomy;
    sided["pressures"][0]["side"] = "left";
    testing::WriteTestSpec(dir / "left", sided, obj);
    const v1::ModelBundle l = BuildModel(ReadAnatomySpec((dir / "left").string()), options);
    EXPECT_EQ(l.muscles(fibre_muscles).pressure_triangles_size(), air.pressure_triangles_size());
    EXPECT_EQ(l.muscles(fibre_muscles).side(), v1::Muscle::SIDE_LEFT);
    sided["pressures"][0]["side"] = "right";
    testing::WriteTestSpec(dir / "right", sided, obj);
    try {
      BuildModel(ReadAnatomySpec((dir / "right").string()), options);
      ADD_FAILURE();
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("mouth_air has no oral triangles on its side"),
                std::string::npos)
          << e.what();
    }
    sided["pressures"][0]["side"] = "up";
    testing::WriteTestSpec(dir / "up", sided, obj);
    EXPECT_THROW(ReadAnatomySpec((dir / "up").string()), std::invalid_argument);
  }
  // Pressures need an oral surface, and their names are the muscles' too.
  testing::WriteTestSpec(dir / "no_oral", anatomy, testing::TestSurfaceObj());
  try {
    BuildModel(ReadAnatomySpec((dir / "no_oral").string()), options);
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("the oral group"), std::string::npos) << e.what();
  }
  anatomy["pressures"][0]["name"] = anatomy["muscles"][0]["name"];
  testing::WriteTestSpec(dir / "duplicate", anatomy, obj);
  try {
    ReadAnatomySpec((dir / "duplicate").string());
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("pressures[0].name: duplicate muscle name"), std::string::npos)
        << e.what();
  }
  // In the bundle the actuators come last and have no tets.
  v1::ModelBundle bad = b;
  bad.mutable_muscles()->SwapElements(fibre_muscles - 1, fibre_muscles);
  EXPECT_THROW(ValidateBundle(bad), std::invalid_argument);
  bad = b;
  bad.mutable_muscles(fibre_muscles)->set_tet_count(3);
  EXPECT_THROW(ValidateBundle(bad), std::invalid_argument);
  bad = b;
  bad.mutable_muscles(fibre_muscles)->add_pressure_triangles(0);
  EXPECT_THROW(ValidateBundle(bad), std::invalid_argument);
  fs::remove_all(dir);
}

// The fitted shape tensor of sampled surfaces with known curvature: a cylinder of
// radius 25 mm (the dental arch: curved around its axis, straight along it), seen
// from outside and from inside, and a plane. The fit's sign convention: a surface
// that bends toward the normal (away from the flesh on its other side) has
// negative curvature, h = −½ uᵀ S u.
TEST(ModelBuilder, ShapeTensorsFitKnownCurvatures) {
  const double r = 25.0;
  std::vector<Eigen::Vector3d> points, outward;
  for (int i = -12; i <= 12; ++i)
    for (int j = -6; j <= 6; ++j) {
      const double angle = i * 1.5 / r, y = j * 1.5;  // 1.5 mm apart.
      points.emplace_back(r * std::sin(angle), y, r * std::cos(angle));
      outward.emplace_back(std::sin(angle), 0.0, std::cos(angle));
    }
  const int centre = static_cast<int>(points.size() / 2);
  ASSERT_NEAR(points[centre].x(), 0.0, 1e-12);
  ASSERT_NEAR(points[centre].y(), 0.0, 1e-12);
  auto principal = [](const Eigen::Matrix3d& s) {
    return Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(s).eigenvalues();
  };
  // The flesh outside the cylinder (the lips over the teeth): the normal into the
  // bone is −outward, and the bone bends away from the flesh, toward the normal.
  std::vector<Eigen::Vector3d> inward;
  for (const Eigen::Vector3d& n : outward) inward.push_back(-n);
  const Eigen::Matrix3d convex = FitShapeTensor(points, inward, centre, inward[centre], 10.0);
  EXPECT_LT((convex * inward[centre]).norm(), 1e-12);
  EXPECT_LT((convex - convex.transpose()).norm(), 1e-12);
  const Eigen::Vector3d k = principal(convex);
  EXPECT_NEAR(k(0), -1.0 / r, 0.03 / r);  // Around the axis: radius 25 mm.
  EXPECT_NEAR(k(1), 0.0, 1e-9);           // Along the normal: nothing.
  EXPECT_NEAR(k(2), 0.0, 1e-2 / r);       // Along the axis: straight (radius over 2.5 m).
  EXPECT_NEAR(convex(0, 0), -1.0 / r, 0.03 / r);
  // The flesh inside (a bone around it): the same surface, the opposite sign.
  const Eigen::Matrix3d concave = FitShapeTensor(points, outward, centre, outward[centre], 10.0);
  EXPECT_LT((concave + convex).norm(), 1e-9);
  // Radii under the fit's radius are clamped to it; a plane is flat.
  std::vector<Eigen::Vector3d> tight = points;
  for (Eigen::Vector3d& p : tight) p *= 0.2;  // Radius 5 mm, points 0.3 mm apart.
  EXPECT_NEAR(principal(FitShapeTensor(tight, inward, centre, inward[centre], 10.0))(0), -0.1, 1e-9);
  std::vector<Eigen::Vector3d> plane;
  for (const Eigen::Vector3d& p : points) plane.emplace_back(p.x(), p.y(), 7.0);
  const Eigen::Vector3d up(0.0, 0.0, 1.0);
  std::vector<Eigen::Vector3d> ups(plane.size(), up);
  EXPECT_LT(FitShapeTensor(plane, ups, centre, up, 10.0).norm(), 1e-12);
  // Too few points that agree: flat.
  std::vector<Eigen::Vector3d> sideways(points.size(), Eigen::Vector3d::UnitX());
  EXPECT_EQ(FitShapeTensor(points, sideways, centre, inward[centre], 10.0), Eigen::Matrix3d::Zero());
}

// --- corrupt bundles -----------------------------------------------------------

TEST_F(BuiltModel, CorruptBundlesAreRejectedNamingTheField) {
  EXPECT_THROW(ParseBundle("\xff\xff\xff garbage"), std::invalid_argument);
  const std::string bytes = SerializeBundle(bundle());
  EXPECT_THROW(ParseBundle(std::string_view(bytes).substr(0, bytes.size() / 2)), std::invalid_argument);
  auto expect_error = [](const v1::ModelBundle& b, const std::string& field) {
    try {
      ValidateBundle(b);
      ADD_FAILURE() << field;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  v1::ModelBundle b = bundle();
  b.set_tets(17, 1 << 30);
  expect_error(b, "model.pb: tets[17] = 1073741824 is out of range");
  b = bundle();
  b.mutable_tet_muscle()->RemoveLast();
  expect_error(b, "tet_muscle: has");
  b = bundle();
  b.add_jaw_nodes(b.fixed_nodes(0));
  expect_error(b, "jaw_nodes");
  b = bundle();
  b.mutable_markers(0)->set_triangle(-1);
  expect_error(b, "markers[0].triangle");
  b = bundle();
  b.set_format_version(2);
  expect_error(b, "format_version");
  b = bundle();
  b.mutable_muscles(1)->set_tet_count(1);
  expect_error(b, "muscles[1].tet_count");
  // Sliding nodes: free ones, each with a unit normal, an area and its bone.
  auto slide = [](v1::ModelBundle* m, int node, double nx) {
    m->add_slide_nodes(node);
    m->add_slide_normals(nx);
    m->add_slide_normals(0.0);
    m->add_slide_normals(0.0);
    m->add_slide_areas_m2(1e-6);
    m->add_slide_on_jaw(false);
  };
  b = bundle();
  slide(&b, b.fixed_nodes(0), 1.0);
  expect_error(b, "slide_nodes[0]: node");
  b = bundle();
  const int free_node = b.skin_triangles(0);
  slide(&b, free_node, 0.5);
  expect_error(b, "slide_normals[0]: is not a unit vector");
  b = bundle();
  slide(&b, free_node, 1.0);
  ValidateBundle(b);  // A valid one passes ...
  b.mutable_slide_areas_m2()->RemoveLast();
  expect_error(b, "slide_areas_m2: has 0 values, expected 1");  // ... and without its area not.
  // Curvatures: none or 9 per sliding node, symmetric, flat along the normal.
  b = bundle();
  slide(&b, free_node, 1.0);
  for (int k = 0; k < 8; ++k) b.add_slide_curvatures(0.0);
  expect_error(b, "slide_curvatures: has 8 values, expected 9");
  b.add_slide_curvatures(40.0);  // S = 40 e_z e_zᵀ: the normal is e_x.
  ValidateBundle(b);
  b.set_slide_curvatures(0, 40.0);  // S e_x ≠ 0.
  expect_error(b, "slide_curvatures[0]: bends along the normal");
  b.set_slide_curvatures(0, 0.0);
  b.set_slide_curvatures(5, 3.0);  // S(1, 2) ≠ S(2, 1).
  expect_error(b, "slide_curvatures[0]: is not symmetric");
  // Lift-off flags: none or one per sliding node.
  b = bundle();
  slide(&b, free_node, 1.0);
  b.add_slide_lift_off(true);
  ValidateBundle(b);
  b.add_slide_lift_off(false);
  expect_error(b, "slide_lift_off: has 2 values, expected 1");
  // Geometry: an inverted tet passes the field checks but not TetMesh::Create.
  b = bundle();
  std::swap(*b.mutable_tets()->Mutable(1), *b.mutable_tets()->Mutable(2));
  EXPECT_THROW(ToTetMesh(b), std::invalid_argument);
}

}  // namespace
}  // namespace physeme::model
