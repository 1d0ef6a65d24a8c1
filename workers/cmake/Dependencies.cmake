# Finds every library the workers link and gathers them in physeme::deps.
# All come from Debian 12 packages (see deploy/setup.sh).

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(Ceres 2.1 REQUIRED)
find_package(TBB REQUIRED)
find_package(OpenMesh REQUIRED)
find_package(OpenEXR 3 REQUIRED)
find_package(Protobuf 3.21 REQUIRED)
find_package(GTest REQUIRED)

# Debian's PCL config refers to VTK's MPI target: find MPI (C) first.
find_package(MPI COMPONENTS C REQUIRED)
find_package(PCL 1.13 REQUIRED COMPONENTS common kdtree search registration)

# SuiteSparse 5.12 ships no CMake config.
find_path(CHOLMOD_INCLUDE_DIR cholmod.h PATH_SUFFIXES suitesparse REQUIRED)
find_library(CHOLMOD_LIBRARY cholmod REQUIRED)
find_library(SUITESPARSECONFIG_LIBRARY suitesparseconfig REQUIRED)

# TetGen (Debian libtet1.5-dev): tetgen.h + libtet, built with TETLIBRARY.
find_path(TETGEN_INCLUDE_DIR tetgen.h REQUIRED)
find_library(TETGEN_LIBRARY tet REQUIRED)

add_library(physeme_deps INTERFACE)
add_library(physeme::deps ALIAS physeme_deps)
target_include_directories(physeme_deps INTERFACE
  ${CHOLMOD_INCLUDE_DIR} ${TETGEN_INCLUDE_DIR} ${PCL_INCLUDE_DIRS})
target_compile_definitions(physeme_deps INTERFACE TETLIBRARY ${PCL_DEFINITIONS})
target_link_libraries(physeme_deps INTERFACE
  Ceres::ceres
  OpenMeshCore OpenMeshTools
  OpenEXR::OpenEXR OpenEXR::OpenEXRCore
  # Only the PCL modules we use; ${PCL_LIBRARIES} would drag VTK and Qt in.
  pcl_registration pcl_search pcl_kdtree pcl_common FLANN::FLANN
  ${CHOLMOD_LIBRARY} ${SUITESPARSECONFIG_LIBRARY}
  ${TETGEN_LIBRARY}
  protobuf::libprotobuf
  TBB::tbb)
