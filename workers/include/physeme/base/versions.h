// Versions of the worker itself and of every library it links.
//
// Used in the protocol's HelloReply so that a result can always be traced to
// the exact build that produced it. Compile-time versions come from the
// libraries' headers; where a library can report the version loaded at run
// time (CHOLMOD, TBB) that is reported too, as "built / loaded".
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace physeme {

// The Physeme release this binary was built from (the repository's VERSION).
const char* PhysemeVersion();

// (library name, version) for Eigen, Ceres, SuiteSparse/CHOLMOD, TetGen,
// OpenMesh, PCL, OpenEXR, protobuf, TBB, in that order.
std::vector<std::pair<std::string, std::string>> LinkedLibraryVersions();

}  // namespace physeme
