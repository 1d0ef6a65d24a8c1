// A small hand-made anatomy spec for the model tests (header-only, tests only).
//
// The flesh is a thick box, 80 × 20 × 60 mm (x left→right, y front→back,
// z down→up), with a 30 × 4 mm slot through it from front to back: the
// "mouth". Faces: the slot's walls are `cavity`; the back above the slot's
// bottom is `bone_fixed`, below it `bone_jaw` (so the nodes on the line
// z = 28 between them are on both and end up fixed); everything else is
// `skin`. Three muscles: two lip tubes (one bent, one curved) and a vertical
// one that crosses the upper lip tube. Markers float just in front of the
// skin and above the top (the rigid ones).
#pragma once

#include <unistd.h>

#include <nlohmann/json.hpp>

#include <array>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>

namespace physeme::model::testing {

inline std::string TestSurfaceObj() {
  const double xs[] = {0, 25, 55, 80}, ys[] = {0, 20}, zs[] = {0, 28, 32, 60};
  auto solid = [](int i, int j, int k) {
    if (i < 0 || i > 2 || j != 0 || k < 0 || k > 2) return false;
    return !(i == 1 && k == 1);
  };
  std::map<std::array<int, 3>, int> index;
  std::ostringstream vertices;
  std::map<std::string, std::ostringstream> groups;
  auto vertex = [&](int i, int j, int k) {
    auto [it, inserted] = index.try_emplace({i, j, k}, static_cast<int>(index.size()) + 1);
    if (inserted) vertices << "v " << xs[i] << " " << ys[j] << " " << zs[k] << "\n";
    return it->second;
  };
  for (int k = 0; k < 3; ++k)
    for (int i = 0; i < 3; ++i) {
      const int j = 0;
      if (!solid(i, j, k)) continue;
      for (int axis = 0; axis < 3; ++axis)
        for (int side = 0; side < 2; ++side) {
          int n[3] = {i, j, k};
          n[axis] += side ? 1 : -1;
          if (solid(n[0], n[1], n[2])) continue;
          // The quad on the cell face (axis, side), counter-clockwise seen
          // from outside (the right-hand rule gives the outward normal).
          const int u = (axis + 1) % 3, v = (axis + 2) % 3;
          int c[4][3];
          const int du[4] = {0, 1, 1, 0}, dv[4] = {0, 0, 1, 1};
          for (int q = 0; q < 4; ++q) {
            c[q][0] = i, c[q][1] = j, c[q][2] = k;
            c[q][axis] += side;
            c[q][u] += du[q];
            c[q][v] += dv[q];
          }
          int ids[4];
          for (int q = 0; q < 4; ++q) ids[q] = vertex(c[q][0], c[q][1], c[q][2]);
          const bool into_slot = n[0] == 1 && n[1] == 0 && n[2] == 1;
          std::string region = "skin";
          if (into_slot) region = "cavity";
          else if (axis == 1 && side == 1) region = k >= 1 ? "bone_fixed" : "bone_jaw";
          std::ostringstream& out = groups[region];
          if (side == 1) out << "f " << ids[0] << " " << ids[1] << " " << ids[2] << " " << ids[3] << "\n";
          else out << "f " << ids[0] << " " << ids[3] << " " << ids[2] << " " << ids[1] << "\n";
        }
    }
  std::string obj = "# test flesh: box with a mouth slot, mm\n" + vertices.str();
  for (auto& [name, faces] : groups) obj += "g " + name + "\n" + faces.str();
  return obj;
}

inline nlohmann::json TestAnatomyJson() {
  using nlohmann::json;
  json spec = {
      {"format", "physeme-anatomy"},
      {"version", 1},
      {"units", "mm"},
      {"surface", "surface.obj"},
      {"materials",
       {{"fat", {{"mu10_pa", 2500}, {"mu01_pa", 1175}, {"kappa_pa", 25000}, {"density_kg_m3", 1040}}},
        {"muscle", {{"mu10_pa", 3000}, {"mu01_pa", 1000}, {"kappa_pa", 30000}, {"density_kg_m3", 1060}}}}},
      {"default_material", "fat"},
      {"muscles",
       json::array({
           {{"name", "orbicularis_upper"}, {"side", "center"}, {"material", "muscle"},
            {"radius_mm", 4.0}, {"sigma_max_pa", 3e5},
            {"fibers", json::array({json::array({{5, 10, 45}, {40, 8, 46}, {75, 10, 45}})})}},
           {{"name", "orbicularis_lower"}, {"side", "center"}, {"material", "muscle"},
            {"radius_mm", 3.5}, {"sigma_max_pa", 3e5},
            {"fibers", json::array({json::array({{10, 10, 8}, {25, 10, 16}, {40, 10, 20},
                                                 {55, 10, 16}, {70, 10, 8}}),
                                    json::array({{10, 14, 6}, {40, 14, 18}, {70, 14, 6}})})}},
           {{"name", "levator_l"}, {"side", "left"}, {"material", "muscle"},
            {"radius_mm", 3.0}, {"sigma_max_pa", 2.5e5},
            {"fibers", json::array({json::array({{45, 12, 36}, {45, 12, 56}})})}},
       })},
      {"landmarks", {{"stomion", {40, 0, 30}}, {"menton", {40, 0, 0}}}},
      {"jaw",
       {{"tmj_axis_point", {40, 40, 45}},
        {"tmj_axis_direction", {1, 0, 0}},
        {"slide_direction", {0, -1, 0}},
        {"condyle_left", {80, 40, 45}},
        {"condyle_right", {0, 40, 45}},
        {"opening_range_deg", {-2, 28}},
        {"slide_range_mm", {-1, 6}}}},
      {"markers",
       json::array({
           {{"name", "m_upper"}, {"position", {40, -0.5, 45}}},
           {{"name", "m_lower"}, {"position", {30, -1.0, 15}}},
           {{"name", "m_corner"}, {"position", {70, -0.3, 50}}},
           {{"name", "m_edge"}, {"position", {-0.5, -0.5, 45}}},
           {{"name", "m_chin"}, {"position", {10, -0.2, 10}}},
           {{"name", "r_top_left"}, {"position", {10, 10, 60.5}}, {"rigid", true}},
           {{"name", "r_top_right"}, {"position", {70, 10, 60.2}}, {"rigid", true}},
       })}};
  return spec;
}

// Writes anatomy.json and surface.obj into `dir` (created).
inline void WriteTestSpec(const std::filesystem::path& dir, const nlohmann::json& anatomy,
                          const std::string& surface_obj) {
  std::filesystem::create_directories(dir);
  std::ofstream(dir / "anatomy.json") << anatomy.dump(2);
  std::ofstream(dir / "surface.obj") << surface_obj;
}

inline void WriteTestSpec(const std::filesystem::path& dir) {
  WriteTestSpec(dir, TestAnatomyJson(), TestSurfaceObj());
}

// A fresh, empty temporary directory (removed by the caller or left for
// inspection on failure).
inline std::filesystem::path TempDir(const std::string& name) {
  std::filesystem::path dir = std::filesystem::temp_directory_path() /
                              ("physeme-model-test-" + name + "-" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

}  // namespace physeme::model::testing
