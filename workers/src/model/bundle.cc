#include "physeme/model/bundle.h"

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>
#include <unistd.h>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "physeme/model/sha256.h"

namespace physeme::model {
namespace {

namespace fs = std::filesystem;

class Checker {
 public:
  explicit Checker(std::string what) : what_(std::move(what)) {}
  [[noreturn]] void Fail(const std::string& field, const std::string& message) const {
    throw std::invalid_argument(what_ + ": " + field + ": " + message);
  }
  template <typename Field>
  void Multiple(const Field& values, int k, const std::string& field) const {
    if (values.size() % k != 0)
      Fail(field, "has " + std::to_string(values.size()) + " values, not a multiple of " +
                      std::to_string(k));
  }
  template <typename Field>
  void Size(const Field& values, int expected, const std::string& field) const {
    if (values.size() != expected)
      Fail(field, "has " + std::to_string(values.size()) + " values, expected " +
                      std::to_string(expected));
  }
  template <typename Field>
  void Finite(const Field& values, const std::string& field) const {
    for (int i = 0; i < values.size(); ++i)
      if (!std::isfinite(values.Get(i)))
        Fail(field + "[" + std::to_string(i) + "]", "is not finite");
  }
  template <typename Field>
  void Indices(const Field& values, int lo, int hi, const std::string& field,
               const char* range) const {
    for (int i = 0; i < values.size(); ++i)
      if (values.Get(i) < lo || values.Get(i) >= hi)
        throw std::invalid_argument(what_ + ": " + field + "[" + std::to_string(i) + "] = " +
                                    std::to_string(values.Get(i)) + " is out of range (" +
                                    std::to_string(hi) + " " + range + ")");
  }
  template <typename Field>
  void SortedUnique(const Field& values, const std::string& field) const {
    for (int i = 1; i < values.size(); ++i)
      if (values.Get(i) <= values.Get(i - 1))
        Fail(field + "[" + std::to_string(i) + "]", "is not sorted and unique");
  }
  void Positive(double value, const std::string& field) const {
    if (!(value > 0) || !std::isfinite(value)) Fail(field, "must be a finite number > 0");
  }

 private:
  std::string what_;
};

std::string ReadAll(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::invalid_argument(path.string() + ": cannot open (missing file?)");
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void WriteAll(const fs::path& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) throw std::runtime_error(path.string() + ": write failed");
}

// Skin vertices (sorted node ids) and triangles renumbered into them.
void SkinSurface(const v1::ModelBundle& bundle, std::vector<int>* vertices,
                 std::vector<int>* triangles) {
  std::vector<int> index(bundle.nodes_size() / 3, -1);
  for (int c : bundle.skin_triangles()) index[c] = 0;
  for (size_t n = 0; n < index.size(); ++n)
    if (index[n] == 0) {
      index[n] = static_cast<int>(vertices->size());
      vertices->push_back(static_cast<int>(n));
    }
  for (int c : bundle.skin_triangles()) triangles->push_back(index[c]);
}

std::string SkinObj(const v1::ModelBundle& bundle) {
  std::vector<int> vertices, triangles;
  SkinSurface(bundle, &vertices, &triangles);
  std::string out = "# physeme skin surface (model bundle), millimetres\n";
  char line[128];
  for (int n : vertices) {
    std::snprintf(line, sizeof line, "v %.10g %.10g %.10g\n", bundle.nodes(3 * n) * 1e3,
                  bundle.nodes(3 * n + 1) * 1e3, bundle.nodes(3 * n + 2) * 1e3);
    out += line;
  }
  out += "g skin\n";
  for (size_t f = 0; f < triangles.size(); f += 3) {
    std::snprintf(line, sizeof line, "f %d %d %d\n", triangles[f] + 1, triangles[f + 1] + 1,
                  triangles[f + 2] + 1);
    out += line;
  }
  return out;
}

std::string SkinPly(const v1::ModelBundle& bundle) {
  std::vector<int> vertices, triangles;
  SkinSurface(bundle, &vertices, &triangles);
  std::string out = "ply\nformat ascii 1.0\ncomment physeme skin surface, millimetres\n";
  out += "element vertex " + std::to_string(vertices.size()) +
         "\nproperty double x\nproperty double y\nproperty double z\n";
  out += "element face " + std::to_string(triangles.size() / 3) +
         "\nproperty list uchar int vertex_indices\nend_header\n";
  char line[128];
  for (int n : vertices) {
    std::snprintf(line, sizeof line, "%.10g %.10g %.10g\n", bundle.nodes(3 * n) * 1e3,
                  bundle.nodes(3 * n + 1) * 1e3, bundle.nodes(3 * n + 2) * 1e3);
    out += line;
  }
  for (size_t f = 0; f < triangles.size(); f += 3) {
    std::snprintf(line, sizeof line, "3 %d %d %d\n", triangles[f], triangles[f + 1],
                  triangles[f + 2]);
    out += line;
  }
  return out;
}

}  // namespace

void ValidateBundle(const v1::ModelBundle& b) {
  const Checker c("model.pb");
  if (b.format_version() != kBundleFormatVersion)
    c.Fail("format_version", std::to_string(b.format_version()) + " is not supported (this reader: " +
                                 std::to_string(kBundleFormatVersion) + ")");
  c.Multiple(b.nodes(), 3, "nodes");
  c.Multiple(b.tets(), 4, "tets");
  const int num_nodes = b.nodes_size() / 3, num_tets = b.tets_size() / 4;
  if (num_nodes < 4) c.Fail("nodes", "fewer than 4 nodes");
  if (num_tets < 1) c.Fail("tets", "no tets");
  c.Finite(b.nodes(), "nodes");
  c.Indices(b.tets(), 0, num_nodes, "tets", "nodes");
  if (b.materials_size() == 0) c.Fail("materials", "empty");
  for (int m = 0; m < b.materials_size(); ++m) {
    const std::string field = "materials[" + std::to_string(m) + "]";
    c.Positive(b.materials(m).mu10_pa(), field + ".mu10_pa");
    c.Positive(b.materials(m).kappa_pa(), field + ".kappa_pa");
    c.Positive(b.materials(m).density_kg_m3(), field + ".density_kg_m3");
    if (!(b.materials(m).mu01_pa() >= 0)) c.Fail(field + ".mu01_pa", "must be ≥ 0");
  }
  c.Size(b.tet_material(), num_tets, "tet_material");
  c.Indices(b.tet_material(), 0, b.materials_size(), "tet_material", "materials");
  c.Size(b.tet_muscle(), num_tets, "tet_muscle");
  c.Indices(b.tet_muscle(), -1, b.muscles_size(), "tet_muscle", "muscles");
  c.Size(b.tet_fiber(), 3 * num_tets, "tet_fiber");
  c.Finite(b.tet_fiber(), "tet_fiber");
  std::vector<int> counts(b.muscles_size(), 0);
  for (int t = 0; t < num_tets; ++t) {
    if (b.tet_muscle(t) < 0) continue;
    ++counts[b.tet_muscle(t)];
    const double norm = std::sqrt(b.tet_fiber(3 * t) * b.tet_fiber(3 * t) +
                                  b.tet_fiber(3 * t + 1) * b.tet_fiber(3 * t + 1) +
                                  b.tet_fiber(3 * t + 2) * b.tet_fiber(3 * t + 2));
    if (std::abs(norm - 1) > 1e-6)
      c.Fail("tet_fiber[" + std::to_string(t) + "]", "muscle tet's fiber is not a unit vector");
  }
  for (int m = 0; m < b.muscles_size(); ++m) {
    const v1::Muscle& muscle = b.muscles(m);
    const std::string field = "muscles[" + std::to_string(m) + "]";
    if (muscle.name().empty()) c.Fail(field + ".name", "empty");
    c.Positive(muscle.sigma_max_pa(), field + ".sigma_max_pa");
    if (muscle.material_id() < 0 || muscle.material_id() >= b.materials_size())
      c.Fail(field + ".material_id", "out of range");
    const bool pressure = muscle.pressure_triangles_size() > 0;
    if (!(muscle.rest_tone() >= 0.0 && muscle.rest_tone() < 1.0))
      c.Fail(field + ".rest_tone", std::to_string(muscle.rest_tone()) + " is not in [0, 1)");
    if (pressure && muscle.rest_tone() != 0.0)
      c.Fail(field + ".rest_tone", "a pressure actuator has no resting tone");
    if (!(muscle.passive_stress_pa() >= 0.0 && std::isfinite(muscle.passive_stress_pa())))
      c.Fail(field + ".passive_stress_pa", "must be finite and ≥ 0");
    if (pressure && muscle.passive_stress_pa() != 0.0)
      c.Fail(field + ".passive_stress_pa", "a pressure actuator has no fibres");
    if (pressure) {
      c.Multiple(muscle.pressure_triangles(), 3, field + ".pressure_triangles");
      c.Indices(muscle.pressure_triangles(), 0, num_nodes, field + ".pressure_triangles", "nodes");
      if (muscle.tet_count() != 0 || counts[m] != 0)
        c.Fail(field + ".tet_count", "a pressure actuator has no tets");
    } else if (m > 0 && b.muscles(m - 1).pressure_triangles_size() > 0) {
      c.Fail(field, "a muscle of fibres after a pressure actuator (they come last)");
    }
    if (muscle.tet_count() != counts[m])
      c.Fail(field + ".tet_count", std::to_string(muscle.tet_count()) + " but " +
                                       std::to_string(counts[m]) + " tets name this muscle");
  }
  c.SortedUnique(b.fixed_nodes(), "fixed_nodes");
  c.Indices(b.fixed_nodes(), 0, num_nodes, "fixed_nodes", "nodes");
  c.SortedUnique(b.jaw_nodes(), "jaw_nodes");
  c.Indices(b.jaw_nodes(), 0, num_nodes, "jaw_nodes", "nodes");
  {
    int i = 0, j = 0;
    while (i < b.fixed_nodes_size() && j < b.jaw_nodes_size()) {
      if (b.fixed_nodes(i) == b.jaw_nodes(j))
        c.Fail("jaw_nodes[" + std::to_string(j) + "]",
               "node " + std::to_string(b.jaw_nodes(j)) + " is also in fixed_nodes");
      if (b.fixed_nodes(i) < b.jaw_nodes(j)) ++i; else ++j;
    }
  }
  c.SortedUnique(b.slide_nodes(), "slide_nodes");
  c.Indices(b.slide_nodes(), 0, num_nodes, "slide_nodes", "nodes");
  c.Size(b.slide_normals(), 3 * b.slide_nodes_size(), "slide_normals");
  c.Finite(b.slide_normals(), "slide_normals");
  c.Size(b.slide_areas_m2(), b.slide_nodes_size(), "slide_areas_m2");
  c.Size(b.slide_on_jaw(), b.slide_nodes_size(), "slide_on_jaw");
  if (b.slide_lift_off_size() != 0) c.Size(b.slide_lift_off(), b.slide_nodes_size(), "slide_lift_off");
  if (b.slide_curvatures_size() != 0) {
    c.Size(b.slide_curvatures(), 9 * b.slide_nodes_size(), "slide_curvatures");
    c.Finite(b.slide_curvatures(), "slide_curvatures");
  }
  {
    // fixed_nodes and jaw_nodes were checked sorted above.
    auto in = [](const google::protobuf::RepeatedField<int32_t>& sorted, int node) {
      return std::binary_search(sorted.begin(), sorted.end(), node);
    };
    for (int i = 0; i < b.slide_nodes_size(); ++i) {
      const std::string field = "slide_nodes[" + std::to_string(i) + "]";
      if (in(b.fixed_nodes(), b.slide_nodes(i)) || in(b.jaw_nodes(), b.slide_nodes(i)))
        c.Fail(field, "node " + std::to_string(b.slide_nodes(i)) +
                          " is also fixed or jaw-driven (a sliding node is free)");
      const double nx = b.slide_normals(3 * i), ny = b.slide_normals(3 * i + 1),
                   nz = b.slide_normals(3 * i + 2);
      if (std::abs(std::sqrt(nx * nx + ny * ny + nz * nz) - 1.0) > 1e-6)
        c.Fail("slide_normals[" + std::to_string(i) + "]", "is not a unit vector");
      c.Positive(b.slide_areas_m2(i), "slide_areas_m2[" + std::to_string(i) + "]");
      if (b.slide_curvatures_size() == 9 * b.slide_nodes_size()) {
        Eigen::Matrix3d s;
        for (int r = 0; r < 3; ++r)
          for (int k = 0; k < 3; ++k) s(r, k) = b.slide_curvatures(9 * i + 3 * r + k);
        const double scale = 1.0 + s.norm();
        const Eigen::Vector3d n(nx, ny, nz);
        if ((s - s.transpose()).norm() > 1e-9 * scale)
          c.Fail("slide_curvatures[" + std::to_string(i) + "]", "is not symmetric");
        else if ((s * n).norm() > 1e-6 * scale)
          c.Fail("slide_curvatures[" + std::to_string(i) + "]",
                 "bends along the normal (S n must be 0)");
      }
    }
  }
  c.Multiple(b.skin_triangles(), 3, "skin_triangles");
  c.Indices(b.skin_triangles(), 0, num_nodes, "skin_triangles", "nodes");
  c.Multiple(b.cavity_triangles(), 3, "cavity_triangles");
  c.Indices(b.cavity_triangles(), 0, num_nodes, "cavity_triangles", "nodes");
  const int num_skin = b.skin_triangles_size() / 3;
  for (int i = 0; i < b.markers_size(); ++i) {
    const v1::Marker& marker = b.markers(i);
    const std::string field = "markers[" + std::to_string(i) + "]";
    if (marker.triangle() < 0 || marker.triangle() >= num_skin)
      c.Fail(field + ".triangle", "= " + std::to_string(marker.triangle()) + " is out of range (" +
                                      std::to_string(num_skin) + " skin triangles)");
    c.Size(marker.barycentric(), 3, field + ".barycentric");
    c.Finite(marker.barycentric(), field + ".barycentric");
    double sum = 0;
    for (double w : marker.barycentric()) {
      if (w < -1e-9) c.Fail(field + ".barycentric", "has a negative weight");
      sum += w;
    }
    if (std::abs(sum - 1) > 1e-9) c.Fail(field + ".barycentric", "does not sum to 1");
    if (!std::isfinite(marker.offset_m())) c.Fail(field + ".offset_m", "is not finite");
  }
  for (int i = 0; i < b.landmarks_size(); ++i) {
    c.Size(b.landmarks(i).position(), 3, "landmarks[" + std::to_string(i) + "].position");
    c.Finite(b.landmarks(i).position(), "landmarks[" + std::to_string(i) + "].position");
  }
  if (!b.has_jaw()) c.Fail("jaw", "missing");
  c.Size(b.jaw().tmj_axis_point(), 3, "jaw.tmj_axis_point");
  c.Size(b.jaw().tmj_axis_direction(), 3, "jaw.tmj_axis_direction");
  c.Size(b.jaw().slide_direction(), 3, "jaw.slide_direction");
  c.Size(b.jaw().condyle_left(), 3, "jaw.condyle_left");
  c.Size(b.jaw().condyle_right(), 3, "jaw.condyle_right");
  for (int i = 0; i < b.extra_bones_size(); ++i) {
    const v1::Surface& bone = b.extra_bones(i);
    const std::string field = "extra_bones[" + std::to_string(i) + "]";
    c.Multiple(bone.vertices(), 3, (field + ".vertices").c_str());
    c.Multiple(bone.triangles(), 3, (field + ".triangles").c_str());
    c.Indices(bone.triangles(), 0, bone.vertices_size() / 3, field + ".triangles", "vertices");
  }
}

v1::ModelBundle ParseBundle(std::string_view bytes, const std::string& what) {
  v1::ModelBundle bundle;
  if (!bundle.ParseFromArray(bytes.data(), static_cast<int>(bytes.size())))
    throw std::invalid_argument(what + ": not a valid ModelBundle protobuf (" +
                                std::to_string(bytes.size()) + " bytes; corrupt or truncated?)");
  try {
    ValidateBundle(bundle);
  } catch (const std::invalid_argument& e) {
    std::string message = e.what();
    if (what != "model.pb" && message.rfind("model.pb", 0) == 0) message = what + message.substr(8);
    throw std::invalid_argument(message);
  }
  return bundle;
}

LoadedBundle ReadBundle(const std::string& path) {
  fs::path file(path);
  const bool directory = fs::is_directory(file);
  if (directory) file /= "model.pb";
  const std::string bytes = ReadAll(file);
  LoadedBundle loaded;
  loaded.bundle = ParseBundle(bytes, file.string());
  loaded.sha256 = Sha256Hex(bytes);
  // A bundle directory's manifest must describe these bytes.
  const fs::path manifest_path = fs::path(path) / "manifest.json";
  if (directory && fs::exists(manifest_path)) {
    nlohmann::json manifest;
    try {
      manifest = nlohmann::json::parse(ReadAll(manifest_path));
    } catch (const nlohmann::json::exception& e) {
      throw std::invalid_argument(manifest_path.string() + ": malformed JSON: " + e.what());
    }
    const auto it = manifest.find("model_pb_sha256");
    if (it == manifest.end() || !it->is_string() || it->get<std::string>() != loaded.sha256)
      throw std::invalid_argument(file.string() + ": does not match manifest.json's "
                                  "model_pb_sha256 (edited or corrupt bundle)");
  }
  return loaded;
}

std::string SerializeBundle(const v1::ModelBundle& bundle) {
  std::string bytes;
  {
    google::protobuf::io::StringOutputStream stream(&bytes);
    google::protobuf::io::CodedOutputStream coded(&stream);
    coded.SetSerializationDeterministic(true);
    bundle.SerializeToCodedStream(&coded);
  }
  return bytes;
}

mesh::TetMesh ToTetMesh(const v1::ModelBundle& b) {
  ValidateBundle(b);
  const int num_nodes = b.nodes_size() / 3, num_tets = b.tets_size() / 4;
  mesh::TetMeshInput input;
  input.rest_positions = Eigen::Map<const mesh::NodeMatrix>(b.nodes().data(), num_nodes, 3);
  input.tets = Eigen::Map<const mesh::TetMatrix>(b.tets().data(), num_tets, 4);
  input.material_ids.assign(b.tet_material().begin(), b.tet_material().end());
  input.muscle_ids.assign(b.tet_muscle().begin(), b.tet_muscle().end());
  input.fibers = Eigen::Map<const mesh::NodeMatrix>(b.tet_fiber().data(), num_tets, 3);
  input.fixed_nodes.assign(b.fixed_nodes().begin(), b.fixed_nodes().end());
  input.jaw_nodes.assign(b.jaw_nodes().begin(), b.jaw_nodes().end());
  mesh::TetMeshOptions options;
  options.reorient_inverted = false;  // the builder writes positive tets; anything else is corrupt
  return mesh::TetMesh::Create(std::move(input), options);
}

void CheckBundleDestination(const std::string& out_dir, bool overwrite) {
  fs::path out = fs::absolute(fs::path(out_dir)).lexically_normal();
  if (out.filename().empty()) out = out.parent_path();  // "out/" → "out"
  if (out.filename().empty()) throw std::invalid_argument(out_dir + ": not a directory name");
  if (!fs::is_directory(out.parent_path()))
    throw std::invalid_argument(out_dir + ": parent directory " + out.parent_path().string() +
                                " does not exist");
  if (fs::exists(out)) {
    if (!overwrite)
      throw std::invalid_argument(out_dir + ": already exists (pass --force to replace a bundle)");
    if (!fs::exists(out / "manifest.json"))
      throw std::invalid_argument(out_dir + ": exists and is not a model bundle; not replacing it");
  }
}

std::string WriteBundle(const v1::ModelBundle& bundle, const std::string& out_dir,
                        bool overwrite) {
  ValidateBundle(bundle);
  CheckBundleDestination(out_dir, overwrite);
  fs::path out = fs::absolute(fs::path(out_dir)).lexically_normal();
  if (out.filename().empty()) out = out.parent_path();
  const fs::path parent = out.parent_path();
  const bool replacing = fs::exists(out);
  static std::atomic<int> counter{0};
  const std::string suffix = std::to_string(::getpid()) + "-" + std::to_string(counter++);
  const fs::path temp = parent / ("." + out.filename().string() + ".tmp-" + suffix);
  const fs::path old = parent / ("." + out.filename().string() + ".old-" + suffix);
  fs::create_directory(temp);
  try {
    const std::string model = SerializeBundle(bundle);
    const std::string obj = SkinObj(bundle), ply = SkinPly(bundle);
    WriteAll(temp / "model.pb", model);
    WriteAll(temp / "skin.obj", obj);
    WriteAll(temp / "skin.ply", ply);
    const std::string sha = Sha256Hex(model);
    int rigid = 0;
    for (const auto& marker : bundle.markers()) rigid += marker.rigid();
    nlohmann::json manifest = {
        {"format", "physeme-model-bundle"},
        {"format_version", bundle.format_version()},
        {"model_pb_sha256", sha},
        {"spec_sha256", bundle.build().spec_sha256()},
        {"physeme_version", bundle.build().physeme_version()},
        {"files", {{"model.pb", sha}, {"skin.obj", Sha256Hex(obj)}, {"skin.ply", Sha256Hex(ply)}}},
        {"counts",
         {{"nodes", bundle.nodes_size() / 3},
          {"tets", bundle.tets_size() / 4},
          {"muscles", bundle.muscles_size()},
          {"materials", bundle.materials_size()},
          {"markers", bundle.markers_size()},
          {"rigid_markers", rigid},
          {"landmarks", bundle.landmarks_size()},
          {"skin_triangles", bundle.skin_triangles_size() / 3},
          {"cavity_triangles", bundle.cavity_triangles_size() / 3},
          {"fixed_nodes", bundle.fixed_nodes_size()},
          {"jaw_nodes", bundle.jaw_nodes_size()},
          {"slide_nodes", bundle.slide_nodes_size()}}}};
    WriteAll(temp / "manifest.json", manifest.dump(2) + "\n");
    if (replacing) fs::rename(out, old);
    fs::rename(temp, out);
    if (replacing) fs::remove_all(old);
    return sha;
  } catch (...) {
    std::error_code ignored;
    fs::remove_all(temp, ignored);
    if (replacing && !fs::exists(out) && fs::exists(old)) fs::rename(old, out, ignored);
    throw;
  }
}

}  // namespace physeme::model
