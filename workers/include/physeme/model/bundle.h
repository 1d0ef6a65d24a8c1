// The model bundle on disk, and its conversion to a simulation mesh.
//
// A bundle is a directory written by `physeme-model build`:
//   model.pb       a serialized physeme.v1.ModelBundle (proto/physeme/v1/model.proto),
//                  written with deterministic serialization
//   skin.obj/.ply  the skin surface in millimetres (for viewers)
//   manifest.json  {"format": "physeme-model-bundle", "format_version": 1,
//                   "model_pb_sha256": ..., "files": {name: sha256}, "counts": {...}}
//
// ValidateBundle checks everything a corrupt or hand-edited file can get
// wrong before any index is used — array sizes, index ranges, unit fibers of
// muscle tets, sorted disjoint node sets, marker barycentrics — and throws
// std::invalid_argument naming the field ("model.pb: tets[17] = 9000 is out of
// range (4321 nodes)"). ToTetMesh then builds a mesh::TetMesh, whose Create
// validates the geometry (degenerate or inverted tets).
//
// WriteBundle writes every file into a temporary directory beside `out_dir`
// and renames it into place at the end, so `out_dir` is either the complete
// new bundle or untouched. Pure functions otherwise; thread-safe.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>

#include "physeme/mesh/tet_mesh.h"
#include "physeme/v1/model.pb.h"

namespace physeme::model {

inline constexpr uint32_t kBundleFormatVersion = 1;

// Throws std::invalid_argument naming the first inconsistent field.
void ValidateBundle(const v1::ModelBundle& bundle);

// Parses and validates serialized bundle bytes; `what` names them in errors.
v1::ModelBundle ParseBundle(std::string_view bytes, const std::string& what = "model.pb");

struct LoadedBundle {
  v1::ModelBundle bundle;
  std::string sha256;  // Of the serialized bytes (hex).
};

// Reads `path` (a bundle directory holding model.pb, or a model.pb file),
// parses and validates it; in a directory with a manifest.json, the bytes
// must match its model_pb_sha256. Throws std::invalid_argument.
LoadedBundle ReadBundle(const std::string& path);

// Deterministic serialization (the bytes model.pb holds and its hash covers).
std::string SerializeBundle(const v1::ModelBundle& bundle);

// Builds the rest mesh: nodes, tets, material/muscle ids, fibers, fixed and
// jaw node sets. Validates the bundle first; throws std::invalid_argument.
mesh::TetMesh ToTetMesh(const v1::ModelBundle& bundle);

// Writes model.pb, skin.obj, skin.ply and manifest.json to `out_dir`
// atomically (see top). An existing `out_dir` is replaced only with
// `overwrite` and only when it holds a manifest.json (a bundle); otherwise
// std::invalid_argument. Returns the SHA-256 of model.pb.
std::string WriteBundle(const v1::ModelBundle& bundle, const std::string& out_dir,
                        bool overwrite = false);

// The checks WriteBundle makes on `out_dir` before writing, for callers that
// want to fail before a long build. Throws std::invalid_argument.
void CheckBundleDestination(const std::string& out_dir, bool overwrite);

}  // namespace physeme::model
