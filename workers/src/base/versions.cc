#include "physeme/base/versions.h"

#include <OpenEXR/OpenEXRConfig.h>
#include <OpenEXR/openexr_base.h>
#include <OpenMesh/Core/System/config.h>
#include <ceres/version.h>
#include <google/protobuf/stubs/common.h>
#include <oneapi/tbb/version.h>
#include <pcl/pcl_config.h>
#include <suitesparse/cholmod.h>

#include <Eigen/Core>

#ifndef PHYSEME_VERSION
#error "PHYSEME_VERSION must be defined by the build"
#endif

namespace physeme {

const char* PhysemeVersion() { return PHYSEME_VERSION; }

std::vector<std::pair<std::string, std::string>> LinkedLibraryVersions() {
  auto dotted = [](int a, int b, int c) {
    return std::to_string(a) + "." + std::to_string(b) + "." + std::to_string(c);
  };
  std::vector<std::pair<std::string, std::string>> out;
  out.emplace_back("eigen", dotted(EIGEN_WORLD_VERSION, EIGEN_MAJOR_VERSION, EIGEN_MINOR_VERSION));
  out.emplace_back("ceres", CERES_VERSION_STRING);

  int cholmod_loaded[3] = {0, 0, 0};
  cholmod_version(cholmod_loaded);  // run-time call: proves the library is linked
  out.emplace_back("cholmod", dotted(CHOLMOD_MAIN_VERSION, CHOLMOD_SUB_VERSION,
                                     CHOLMOD_SUBSUB_VERSION) +
                                  " / " + dotted(cholmod_loaded[0], cholmod_loaded[1],
                                                 cholmod_loaded[2]));

  // tetgen.h carries no version macro; its banner and Debian's libtet1.5 say 1.5.
  out.emplace_back("tetgen", "1.5");

  out.emplace_back("openmesh", dotted(OM_GET_VER, OM_GET_MAJ, OM_GET_MIN));
  out.emplace_back("pcl", PCL_VERSION_PRETTY);

  int exr_major = 0, exr_minor = 0, exr_patch = 0;
  const char* exr_extra = nullptr;
  exr_get_library_version(&exr_major, &exr_minor, &exr_patch, &exr_extra);
  out.emplace_back("openexr", std::string(OPENEXR_VERSION_STRING) + " / " +
                                  dotted(exr_major, exr_minor, exr_patch));

  out.emplace_back("protobuf",
                   google::protobuf::internal::VersionString(GOOGLE_PROTOBUF_VERSION));
  out.emplace_back("tbb", std::string(TBB_VERSION_STRING) + " / " + TBB_runtime_version());
  return out;
}

}  // namespace physeme
