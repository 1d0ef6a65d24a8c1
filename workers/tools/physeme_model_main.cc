// physeme-model: builds a model bundle from an anatomy spec, and describes one.
//
//   physeme-model build SPEC_DIR OUT_DIR [--tets N] [--quality Q] [--seed S]
//                       [--max-marker-distance MM] [--facet-angle DEG]
//                       [--slide-curvature MM] [--force] [--output json]
//   physeme-model info BUNDLE [--output json]
//
// The spec format is documented in workers/include/physeme/model/anatomy_spec.h,
// the bundle in proto/physeme/v1/model.proto and model/bundle.h. Exit status:
// 0 success, 1 invalid input (the message says what and where), 2 bad usage,
// 3 internal failure.
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "physeme/base/versions.h"
#include "physeme/model/builder.h"
#include "physeme/model/bundle.h"
#include "physeme/model/info.h"

namespace {

// Results go to the original stdout; everything else printed to stdout (TetGen
// writes its warnings there) is sent to stderr, so `--output json` stays JSON.
int result_fd = STDOUT_FILENO;

void Emit(const std::string& text) {
  size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(result_fd, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return;
    done += static_cast<size_t>(n);
  }
}

constexpr int kExitInvalid = 1, kExitUsage = 2, kExitInternal = 3;

void PrintUsage(std::ostream& out) {
  out << "usage: physeme-model build SPEC_DIR OUT_DIR [--tets N] [--quality Q] [--seed S]\n"
         "                           [--max-marker-distance MM] [--facet-angle DEG]\n"
         "                           [--slide-curvature MM] [--force] [--output json]\n"
         "         --facet-angle: surface triangles of one region meeting above this dihedral\n"
         "                        angle form one TetGen facet (default 165; 179.9 = TetGen's)\n"
         "         --slide-curvature: sliding supports follow the bone's curvature, fitted\n"
         "                        over this distance (default 10 mm; 0: tangent planes)\n"
         "       physeme-model info BUNDLE [--output json]\n"
         "       physeme-model --version\n";
}

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

double ParseNumber(const std::string& flag, const char* text) {
  char* end = nullptr;
  errno = 0;
  double value = std::strtod(text, &end);
  if (errno != 0 || end == text || *end != '\0') throw UsageError(flag + ": not a number: " + text);
  return value;
}

uint64_t ParseUnsigned(const std::string& flag, const char* text) {
  char* end = nullptr;
  errno = 0;
  unsigned long long value = std::strtoull(text, &end, 10);
  if (errno != 0 || end == text || *end != '\0' || text[0] == '-')
    throw UsageError(flag + ": not a non-negative integer: " + text);
  return value;
}

int Build(const std::vector<std::string>& positional, const physeme::model::BuildOptions& options,
          bool force, bool json) {
  if (positional.size() != 2) throw UsageError("build needs SPEC_DIR and OUT_DIR");
  std::string why;
  if (!options.IsValid(&why)) throw UsageError(why);
  const physeme::model::BuildSummary summary =
      physeme::model::BuildModelDirectory(positional[0], positional[1], options, force);
  if (json) {
    nlohmann::json out = {{"out", positional[1]},
                          {"tets", summary.tets},
                          {"nodes", summary.nodes},
                          {"tetgen_runs", summary.tetgen_runs},
                          {"tetgen_switches", summary.tetgen_switches},
                          {"max_volume_mm3", summary.max_volume_mm3},
                          {"max_marker_distance_mm", summary.max_marker_distance_mm},
                          {"seconds", summary.seconds},
                          {"model_pb_sha256", summary.bundle_sha256},
                          {"note", summary.note}};
    Emit(out.dump(2) + "\n");
  } else {
    std::ostringstream text;
    text << "built " << positional[1] << ": " << summary.tets << " tets, " << summary.nodes
              << " nodes (TetGen -" << summary.tetgen_switches << ", " << summary.tetgen_runs
              << " run(s)); max marker distance " << summary.max_marker_distance_mm << " mm; "
              << summary.seconds << " s\n"
              << "model.pb sha256 " << summary.bundle_sha256 << "\n";
    Emit(text.str());
  }
  if (!summary.note.empty()) std::cerr << "physeme-model: note: " << summary.note << "\n";
  return 0;
}

int Info(const std::vector<std::string>& positional, bool json) {
  if (positional.size() != 1) throw UsageError("info needs BUNDLE");
  const physeme::model::LoadedBundle loaded = physeme::model::ReadBundle(positional[0]);
  const physeme::model::BundleInfo info = physeme::model::ComputeBundleInfo(loaded.bundle);
  if (json) {
    Emit(physeme::model::BundleInfoJson(info, loaded.sha256) + "\n");
    return 0;
  }
  std::ostringstream text;
  text << positional[0] << " (sha256 " << loaded.sha256 << ")\n"
            << "  nodes " << info.nodes << " (fixed " << info.fixed_nodes << ", jaw "
            << info.jaw_nodes << ", free " << info.free_nodes << ", of them sliding on bone "
            << info.slide_nodes << ")\n"
            << "  tets " << info.tets << ", volume " << info.volume_cm3 << " cm³, non-positive "
            << info.nonpositive_tets << "\n"
            << "  dihedral angles " << info.min_dihedral_deg << "–" << info.max_dihedral_deg
            << "°, radius-edge ratio max " << info.max_radius_edge_ratio << " mean "
            << info.mean_radius_edge_ratio << "\n"
            << "  skin triangles " << info.skin_triangles << ", cavity triangles "
            << info.cavity_triangles << "\n"
            << "  markers " << info.markers << " (rigid " << info.rigid_markers
            << "), max distance to skin " << info.max_marker_distance_mm << " mm; landmarks "
            << info.landmarks << "\n"
            << "  muscles " << info.muscles << ":\n";
  for (const auto& [name, count] : info.tets_per_muscle) {
    text << "    " << name << ": " << count << " tets";
    if (const auto tone = info.rest_tones.find(name); tone != info.rest_tones.end())
      text << ", resting tone " << tone->second;
    text << "\n";
  }
  for (const auto& [name, count] : info.triangles_per_pressure)
    text << "    " << name << ": pressure actuator on " << count << " triangles\n";
  Emit(text.str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  std::cout.flush();
  result_fd = ::dup(STDOUT_FILENO);
  if (result_fd < 0 || ::dup2(STDERR_FILENO, STDOUT_FILENO) < 0) {
    std::cerr << "physeme-model: cannot set up descriptors: " << std::strerror(errno) << "\n";
    return kExitInternal;
  }
  try {
    if (args.empty()) throw UsageError("missing command");
    if (args[0] == "--help" || args[0] == "-h") {
      std::ostringstream usage;
      PrintUsage(usage);
      Emit(usage.str());
      return 0;
    }
    if (args[0] == "--version") {
      Emit(std::string("physeme-model ") + physeme::PhysemeVersion() + "\n");
      return 0;
    }
    const std::string command = args[0];
    if (command != "build" && command != "info") throw UsageError("unknown command '" + command + "'");
    physeme::model::BuildOptions options;
    bool force = false, json = false;
    std::vector<std::string> positional;
    for (size_t i = 1; i < args.size(); ++i) {
      const std::string& arg = args[i];
      auto value = [&]() -> const char* {
        if (i + 1 >= args.size()) throw UsageError(arg + " needs a value");
        return args[++i].c_str();
      };
      if (arg == "--output") {
        const std::string format = value();
        if (format != "json" && format != "text") throw UsageError("--output: json or text");
        json = format == "json";
      } else if (command == "build" && arg == "--tets") {
        const uint64_t n = ParseUnsigned(arg, value());
        if (n > 100000000) throw UsageError("--tets: too large");
        options.target_tets = static_cast<int>(n);
      } else if (command == "build" && arg == "--quality") {
        options.quality = ParseNumber(arg, value());
      } else if (command == "build" && arg == "--seed") {
        options.seed = ParseUnsigned(arg, value());
      } else if (command == "build" && arg == "--max-marker-distance") {
        options.max_marker_distance_mm = ParseNumber(arg, value());
      } else if (command == "build" && arg == "--facet-angle") {
        options.facet_merge_angle_deg = ParseNumber(arg, value());
      } else if (command == "build" && arg == "--slide-curvature") {
        options.slide_curvature_fit_mm = ParseNumber(arg, value());
      } else if (command == "build" && arg == "--force") {
        force = true;
      } else if (!arg.empty() && arg[0] == '-') {
        throw UsageError("unknown option '" + arg + "'");
      } else {
        positional.push_back(arg);
      }
    }
    return command == "build" ? Build(positional, options, force, json) : Info(positional, json);
  } catch (const UsageError& e) {
    std::cerr << "physeme-model: " << e.what() << "\n";
    PrintUsage(std::cerr);
    return kExitUsage;
  } catch (const std::invalid_argument& e) {
    std::cerr << "physeme-model: error: " << e.what() << "\n";
    return kExitInvalid;
  } catch (const std::exception& e) {
    std::cerr << "physeme-model: internal error: " << e.what() << "\n";
    return kExitInternal;
  }
}
