// The anatomy spec: the hand-writable input of `physeme-model build`.
//
// A spec is a directory holding `anatomy.json` and the OBJ files it names:
//
//   anatomy.json
//   {
//     "format": "physeme-anatomy", "version": 1,
//     "units": "mm",                  // "mm" (default), "cm" or "m": every coordinate
//                                     // in this file and in the OBJ files.
//     "surface": "surface.obj",       // the flesh volume's boundary (below)
//     "materials": {                  // Mooney–Rivlin parameters per region
//       "fat":    {"mu10_pa": 2500, "mu01_pa": 1175, "kappa_pa": 25000, "density_kg_m3": 1040},
//       "muscle": {...}, ...},
//     "default_material": "fat",      // material of every tet outside the muscles
//     "muscles": [
//       {"name": "zygomaticus_major_l",        // unique
//        "side": "left" | "right" | "center",
//        "material": "muscle",                 // a key of "materials"
//        "radius_mm": 4.0,                     // tube radius around the fibres (in `units`
//                                              // despite the name), > 0 unless "surface"
//        "sigma_max_pa": 3e5,                  // peak isometric stress, > 0
//        "rest_tone": 0.1,                     // optional resting tone in [0, 1)
//                                              // (default 0; inverse/face_model.h)
//        "passive_stress_pa": 1.5e4,           // optional scale of the passive
//                                              // fibre curve, ≥ 0 (0, the default:
//                                              // 0.05 sigma_max_pa; material/fiber.h)
//        "fibers": [[[x,y,z], [x,y,z], ...], ...],  // ≥ 1 polyline of ≥ 2 points, all
//                                              // points inside the flesh volume
//        "surface": "zyg_l.obj"}],             // optional closed surface of the muscle
//                                              // volume instead of the tube
//     "landmarks": {"stomion": [x,y,z], ...},  // optional, named points
//     "jaw": {"tmj_axis_point": [x,y,z], "tmj_axis_direction": [x,y,z],
//             "slide_direction": [x,y,z],
//             "condyle_left": [x,y,z], "condyle_right": [x,y,z],
//             "opening_range_deg": [-2, 28], "slide_range_mm": [-1, 6]},
//     "markers": [{"name": "m001", "position": [x,y,z], "rigid": false}],  // optional
//     "extra_bones": ["teeth.obj"],            // optional closed surfaces carried along
//     "pressures": [{"name": "intraoral_pressure",  // optional pressure actuators on the
//                    "max_pressure_pa": 3000,       // oral group (unique among the muscles),
//                    "side": "left"}],              // its x > 0 half ("right": x < 0;
//                                                   // "center", the default: all of it)
//     "sliding_lift_off": false               // optional: the slide_* faces' flesh may
//                                             // leave the bone (one-sided supports)
//   }
//
//   surface.obj: a closed, 2-manifold, consistently oriented, non-self-
//   intersecting triangle surface (`v x y z` and `f a b c` lines; polygons are
//   fanned; `a/b/c` texture/normal indices and negative indices are accepted).
//   Every face lies in an OBJ group naming its region:
//     g skin        outer skin (markers are embedded on it)
//     g bone_fixed  cranium/maxilla interface: its nodes are fixed
//     g bone_jaw    mandible interface: its nodes move with the jaw
//     g cavity      mouth / inner lip surface: free
//     g oral        free surface facing the air in the mouth (the inner cheek
//                   and lips): the spec's pressures push on it
//   A face before any `g` line or in another group is an error.
//
// ReadAnatomySpec parses and validates all of it and throws
// std::invalid_argument naming the file and the problem ("surface.obj: edge
// (12, 40) is shared by 3 faces (non-manifold)", "anatomy.json:
// muscles[1].fibers[0][3]: point (1, 2, 3) mm is outside the flesh volume").
// The returned spec holds every length in millimetres (converted from
// `units`); the builder converts to metres when it writes the bundle.
//
// Pure functions of the files; thread-safe.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace physeme::model {

// Region of a boundary face of the flesh surface (stable codes: TetGen facet
// marker = code + 1).
// bone_*: the flesh is held by the skull (fixed) or the mandible (jaw);
// slide_*: it slides on that bone (sliding nodes, fem/sliding.h); cavity: free;
// oral: free, and pushed by the pressure actuators (fem/pressure.h).
enum class Region : int {
  kSkin = 0,
  kBoneFixed = 1,
  kBoneJaw = 2,
  kCavity = 3,
  kSlideFixed = 4,
  kSlideJaw = 5,
  kOral = 6
};
inline constexpr int kNumRegions = 7;
// "skin", "bone_fixed", "bone_jaw", "cavity", "slide_fixed", "slide_jaw", "oral".
const char* RegionName(Region region);

// A triangle surface read from OBJ, millimetres.
struct TriangleSurface {
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> vertices;  // #vertices × 3, mm.
  Eigen::Matrix<int, Eigen::Dynamic, 3, Eigen::RowMajor> triangles;    // #triangles × 3.
  std::vector<Region> regions;  // #triangles (flesh surface only; empty otherwise).
};

struct MaterialSpec {
  std::string name;
  double mu10_pa = 0, mu01_pa = 0, kappa_pa = 0, density_kg_m3 = 0;
};

enum class Side { kLeft, kRight, kCenter };

struct MuscleSpec {
  std::string name;
  Side side = Side::kCenter;
  int material = 0;          // Index into AnatomySpec::materials.
  double radius_mm = 0;      // 0 when `surface` is given.
  double sigma_max_pa = 0;
  double rest_tone = 0;      // In [0, 1): the drive carried at rest.
  double passive_stress_pa = 0;  // Passive fibre curve's scale; 0: 0.05 sigma_max_pa.
  std::vector<std::vector<Eigen::Vector3d>> fibers;  // Polylines, mm.
  std::optional<TriangleSurface> surface;            // Closed muscle volume, mm.
};

// A pressure actuator: the air in the mouth pushing on the oral surface, up to
// max_pressure_pa at activation 1 (fem/pressure.h): on the triangles whose
// centroid has x > 0 (left), x < 0 (right) or on all of them (center), as air
// in one buccal vestibule or in the whole mouth.
struct PressureSpec {
  std::string name;
  double max_pressure_pa = 0;
  Side side = Side::kCenter;
};

struct JawSpec {
  Eigen::Vector3d tmj_axis_point = Eigen::Vector3d::Zero();      // mm
  Eigen::Vector3d tmj_axis_direction = Eigen::Vector3d::UnitY(); // unit
  Eigen::Vector3d slide_direction = Eigen::Vector3d::UnitX();    // unit
  Eigen::Vector3d condyle_left = Eigen::Vector3d::Zero();        // mm
  Eigen::Vector3d condyle_right = Eigen::Vector3d::Zero();       // mm
  double opening_min_deg = 0, opening_max_deg = 0;
  double slide_min_mm = 0, slide_max_mm = 0;
};

struct MarkerSpec {
  std::string name;
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // mm
  bool rigid = false;
};

struct AnatomySpec {
  std::string directory;
  TriangleSurface surface;
  std::vector<MaterialSpec> materials;  // Sorted by name; index = material id.
  int default_material = 0;
  std::vector<MuscleSpec> muscles;      // Spec order; index = muscle id.
  std::vector<std::pair<std::string, Eigen::Vector3d>> landmarks;  // Sorted by name, mm.
  JawSpec jaw;
  std::vector<MarkerSpec> markers;
  std::vector<std::pair<std::string, TriangleSurface>> extra_bones;  // (file name, surface)
  std::vector<PressureSpec> pressures;  // Spec order; after the muscles in the activations.
  bool sliding_lift_off = false;        // Sliding supports are one-sided (fem/sliding.h).
  // SHA-256 over anatomy.json and each file it names, in the order read.
  std::string sha256;
};

// Reads and validates the spec directory (see top). Throws
// std::invalid_argument on any problem a user can cause.
AnatomySpec ReadAnatomySpec(const std::string& directory);

}  // namespace physeme::model
