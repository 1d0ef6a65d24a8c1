#include "physeme/model/anatomy_spec.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>
#include <sstream>
#include <stdexcept>

#include "physeme/model/sha256.h"
#include "surface.h"

namespace physeme::model {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

[[noreturn]] void Fail(const std::string& message) { throw std::invalid_argument(message); }

// Field access with messages naming the JSON path ("anatomy.json: muscles[0].radius_mm").
class Reader {
 public:
  explicit Reader(std::string file) : file_(std::move(file)) {}

  [[noreturn]] void Error(const std::string& path, const std::string& what) const {
    Fail(file_ + ": " + path + ": " + what);
  }
  const json& Get(const json& object, const std::string& path, const char* key) const {
    if (!object.is_object()) Error(path, "expected an object");
    auto it = object.find(key);
    if (it == object.end()) Error(Join(path, key), "missing");
    return *it;
  }
  static std::string Join(const std::string& path, const std::string& key) {
    return path.empty() ? key : path + "." + key;
  }
  double Number(const json& value, const std::string& path) const {
    if (!value.is_number()) Error(path, "expected a number");
    double x = value.get<double>();
    if (!std::isfinite(x)) Error(path, "not finite");
    return x;
  }
  double Positive(const json& value, const std::string& path) const {
    double x = Number(value, path);
    if (!(x > 0)) Error(path, "must be > 0 (got " + value.dump() + ")");
    return x;
  }
  std::string String(const json& value, const std::string& path) const {
    if (!value.is_string() || value.get<std::string>().empty())
      Error(path, "expected a non-empty string");
    return value.get<std::string>();
  }
  Eigen::Vector3d Point(const json& value, const std::string& path, double scale) const {
    if (!value.is_array() || value.size() != 3) Error(path, "expected [x, y, z]");
    return Eigen::Vector3d(Number(value[0], path + "[0]"), Number(value[1], path + "[1]"),
                           Number(value[2], path + "[2]")) *
           scale;
  }
  Eigen::Vector3d Direction(const json& value, const std::string& path) const {
    Eigen::Vector3d d = Point(value, path, 1.0);
    if (!(d.norm() > 1e-12)) Error(path, "direction must not be zero");
    return d.normalized();
  }
  std::pair<double, double> Range(const json& value, const std::string& path) const {
    if (!value.is_array() || value.size() != 2) Error(path, "expected [min, max]");
    double lo = Number(value[0], path + "[0]"), hi = Number(value[1], path + "[1]");
    if (!(lo <= hi)) Error(path, "min must not exceed max");
    return {lo, hi};
  }

 private:
  std::string file_;
};

std::string ReadFile(const fs::path& path, const std::string& name) {
  std::ifstream in(path, std::ios::binary);
  if (!in) Fail(name + ": cannot open " + path.string() + " (missing file?)");
  return std::string(std::istreambuf_iterator<char>(in), {});
}

std::string Format(const Eigen::Vector3d& p) {
  std::ostringstream out;
  out << "(" << p.x() << ", " << p.y() << ", " << p.z() << ")";
  return out.str();
}

}  // namespace

AnatomySpec ReadAnatomySpec(const std::string& directory) {
  const fs::path dir(directory);
  if (!fs::is_directory(dir)) Fail(directory + ": not a spec directory");
  const std::string text = ReadFile(dir / "anatomy.json", "anatomy.json");
  Sha256 hash;
  hash.Update(text);
  json root;
  try {
    root = json::parse(text);
  } catch (const json::parse_error& e) {
    Fail(std::string("anatomy.json: malformed JSON: ") + e.what());
  }
  const Reader r("anatomy.json");
  if (!root.is_object()) r.Error("(top level)", "expected an object");
  if (r.String(r.Get(root, "", "format"), "format") != "physeme-anatomy")
    r.Error("format", "must be \"physeme-anatomy\"");
  const json& version = r.Get(root, "", "version");
  if (!version.is_number_integer() || version.get<int>() != 1)
    r.Error("version", "only version 1 is supported (got " + version.dump() + ")");
  double scale = 1.0;  // to millimetres
  if (root.contains("units")) {
    const std::string units = r.String(root["units"], "units");
    if (units == "mm") scale = 1.0;
    else if (units == "cm") scale = 10.0;
    else if (units == "m") scale = 1000.0;
    else r.Error("units", "expected \"mm\", \"cm\" or \"m\" (got \"" + units + "\")");
  }

  AnatomySpec spec;
  spec.directory = directory;
  auto read_obj = [&](const std::string& file, bool regions) {
    // Hash the bytes we mesh, and name the file as the user wrote it.
    hash.Update(file);
    hash.Update(ReadFile(dir / file, file));
    return ReadObj((dir / file).string(), file, regions, scale);
  };

  const std::string surface_file = r.String(r.Get(root, "", "surface"), "surface");
  spec.surface = read_obj(surface_file, true);
  CheckAndOrientClosedSurface(&spec.surface, surface_file);

  // Materials, sorted by name (nlohmann's object is ordered by key).
  const json& materials = r.Get(root, "", "materials");
  if (!materials.is_object() || materials.empty())
    r.Error("materials", "expected a non-empty object of materials");
  for (const auto& [name, m] : materials.items()) {
    const std::string path = "materials." + name;
    MaterialSpec material;
    material.name = name;
    material.mu10_pa = r.Positive(r.Get(m, path, "mu10_pa"), path + ".mu10_pa");
    material.mu01_pa = r.Number(r.Get(m, path, "mu01_pa"), path + ".mu01_pa");
    if (material.mu01_pa < 0) r.Error(path + ".mu01_pa", "must be ≥ 0");
    material.kappa_pa = r.Positive(r.Get(m, path, "kappa_pa"), path + ".kappa_pa");
    material.density_kg_m3 = r.Positive(r.Get(m, path, "density_kg_m3"), path + ".density_kg_m3");
    spec.materials.push_back(material);
  }
  auto material_index = [&](const json& value, const std::string& path) {
    const std::string name = r.String(value, path);
    for (size_t i = 0; i < spec.materials.size(); ++i)
      if (spec.materials[i].name == name) return static_cast<int>(i);
    r.Error(path, "unknown material \"" + name + "\"");
  };
  spec.default_material = material_index(r.Get(root, "", "default_material"), "default_material");

  auto side_of = [&r](const json& value, const std::string& path) {
    const std::string side = r.String(value, path);
    if (side == "left") return Side::kLeft;
    if (side == "right") return Side::kRight;
    if (side != "center") r.Error(path, "expected \"left\", \"right\" or \"center\"");
    return Side::kCenter;
  };

  // Muscles.
  const json& muscles = r.Get(root, "", "muscles");
  if (!muscles.is_array()) r.Error("muscles", "expected an array");
  std::set<std::string> muscle_names;
  for (size_t i = 0; i < muscles.size(); ++i) {
    const json& m = muscles[i];
    const std::string path = "muscles[" + std::to_string(i) + "]";
    MuscleSpec muscle;
    muscle.name = r.String(r.Get(m, path, "name"), path + ".name");
    if (!muscle_names.insert(muscle.name).second)
      r.Error(path + ".name", "duplicate muscle name \"" + muscle.name + "\"");
    muscle.side = side_of(r.Get(m, path, "side"), path + ".side");
    muscle.material = material_index(r.Get(m, path, "material"), path + ".material");
    muscle.sigma_max_pa = r.Positive(r.Get(m, path, "sigma_max_pa"), path + ".sigma_max_pa");
    if (m.contains("rest_tone")) {
      muscle.rest_tone = r.Number(m["rest_tone"], path + ".rest_tone");
      if (!(muscle.rest_tone >= 0.0 && muscle.rest_tone < 1.0))
        r.Error(path + ".rest_tone", "a resting tone must be in [0, 1)");
    }
    if (m.contains("passive_stress_pa")) {
      muscle.passive_stress_pa = r.Number(m["passive_stress_pa"], path + ".passive_stress_pa");
      if (!(muscle.passive_stress_pa >= 0.0))
        r.Error(path + ".passive_stress_pa", "must be ≥ 0 (0: 0.05 sigma_max_pa)");
    }
    if (m.contains("surface")) {
      const std::string file = r.String(m["surface"], path + ".surface");
      TriangleSurface surface = read_obj(file, false);
      CheckAndOrientClosedSurface(&surface, file);
      muscle.surface = std::move(surface);
    } else {
      muscle.radius_mm = r.Positive(r.Get(m, path, "radius_mm"), path + ".radius_mm") * scale;
    }
    const json& fibers = r.Get(m, path, "fibers");
    if (!fibers.is_array() || fibers.empty())
      r.Error(path + ".fibers", "expected at least one polyline [[x,y,z], ...]");
    for (size_t f = 0; f < fibers.size(); ++f) {
      const std::string fpath = path + ".fibers[" + std::to_string(f) + "]";
      if (!fibers[f].is_array() || fibers[f].size() < 2)
        r.Error(fpath, "a fiber polyline needs at least 2 points");
      std::vector<Eigen::Vector3d> polyline;
      for (size_t p = 0; p < fibers[f].size(); ++p) {
        const std::string ppath = fpath + "[" + std::to_string(p) + "]";
        Eigen::Vector3d point = r.Point(fibers[f][p], ppath, scale);
        if (!polyline.empty() && (point - polyline.back()).norm() < 1e-9)
          r.Error(ppath, "repeats the previous point");
        if (!Inside(spec.surface, point))
          r.Error(ppath, "point " + Format(point) + " mm is outside the flesh volume");
        polyline.push_back(point);
      }
      muscle.fibers.push_back(std::move(polyline));
    }
    spec.muscles.push_back(std::move(muscle));
  }

  // Landmarks (optional).
  if (root.contains("landmarks")) {
    const json& landmarks = root["landmarks"];
    if (!landmarks.is_object()) r.Error("landmarks", "expected an object of name: [x, y, z]");
    for (const auto& [name, p] : landmarks.items())
      spec.landmarks.emplace_back(name, r.Point(p, "landmarks." + name, scale));
  }

  // Jaw.
  {
    const json& j = r.Get(root, "", "jaw");
    JawSpec& jaw = spec.jaw;
    jaw.tmj_axis_point = r.Point(r.Get(j, "jaw", "tmj_axis_point"), "jaw.tmj_axis_point", scale);
    jaw.tmj_axis_direction =
        r.Direction(r.Get(j, "jaw", "tmj_axis_direction"), "jaw.tmj_axis_direction");
    jaw.slide_direction = r.Direction(r.Get(j, "jaw", "slide_direction"), "jaw.slide_direction");
    jaw.condyle_left = r.Point(r.Get(j, "jaw", "condyle_left"), "jaw.condyle_left", scale);
    jaw.condyle_right = r.Point(r.Get(j, "jaw", "condyle_right"), "jaw.condyle_right", scale);
    std::tie(jaw.opening_min_deg, jaw.opening_max_deg) =
        r.Range(r.Get(j, "jaw", "opening_range_deg"), "jaw.opening_range_deg");
    std::tie(jaw.slide_min_mm, jaw.slide_max_mm) =
        r.Range(r.Get(j, "jaw", "slide_range_mm"), "jaw.slide_range_mm");
    jaw.slide_min_mm *= scale;
    jaw.slide_max_mm *= scale;
  }

  // Markers (optional).
  if (root.contains("markers")) {
    const json& markers = root["markers"];
    if (!markers.is_array()) r.Error("markers", "expected an array");
    std::set<std::string> names;
    for (size_t i = 0; i < markers.size(); ++i) {
      const std::string path = "markers[" + std::to_string(i) + "]";
      MarkerSpec marker;
      marker.name = r.String(r.Get(markers[i], path, "name"), path + ".name");
      if (!names.insert(marker.name).second)
        r.Error(path + ".name", "duplicate marker name \"" + marker.name + "\"");
      marker.position = r.Point(r.Get(markers[i], path, "position"), path + ".position", scale);
      if (markers[i].contains("rigid")) {
        if (!markers[i]["rigid"].is_boolean()) r.Error(path + ".rigid", "expected true or false");
        marker.rigid = markers[i]["rigid"].get<bool>();
      }
      spec.markers.push_back(marker);
    }
  }

  // Extra bones (optional).
  if (root.contains("extra_bones")) {
    const json& bones = root["extra_bones"];
    if (!bones.is_array()) r.Error("extra_bones", "expected an array of OBJ file names");
    for (size_t i = 0; i < bones.size(); ++i) {
      const std::string file = r.String(bones[i], "extra_bones[" + std::to_string(i) + "]");
      spec.extra_bones.emplace_back(file, read_obj(file, false));
    }
  }
  if (root.contains("sliding_lift_off")) {
    if (!root["sliding_lift_off"].is_boolean()) r.Error("sliding_lift_off", "expected true or false");
    spec.sliding_lift_off = root["sliding_lift_off"].get<bool>();
  }

  // Pressure actuators (optional).
  if (root.contains("pressures")) {
    const json& pressures = root["pressures"];
    if (!pressures.is_array()) r.Error("pressures", "expected an array");
    for (size_t i = 0; i < pressures.size(); ++i) {
      const std::string path = "pressures[" + std::to_string(i) + "]";
      PressureSpec pressure;
      pressure.name = r.String(r.Get(pressures[i], path, "name"), path + ".name");
      if (!muscle_names.insert(pressure.name).second)
        r.Error(path + ".name", "duplicate muscle name \"" + pressure.name + "\"");
      pressure.max_pressure_pa =
          r.Positive(r.Get(pressures[i], path, "max_pressure_pa"), path + ".max_pressure_pa");
      if (pressures[i].contains("side")) pressure.side = side_of(pressures[i]["side"], path + ".side");
      spec.pressures.push_back(pressure);
    }
  }
  spec.sha256 = hash.HexDigest();
  return spec;
}

}  // namespace physeme::model
