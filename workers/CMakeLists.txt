# Physeme workers: the C++ library `physeme` (libphyseme) and its binaries.
cmake_minimum_required(VERSION 3.25)

# The release number is written once, in the Python package's pyproject.toml.
file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/../orchestrator/pyproject.toml" _version_line
     REGEX "^version = \"[0-9.]+\"" LIMIT_COUNT 1)
string(REGEX REPLACE "^version = \"([0-9.]+)\"" "\\1" PHYSEME_VERSION "${_version_line}")
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ../orchestrator/pyproject.toml)
# Debian's PCL config needs the C language enabled (VTK's MPI target).
project(physeme VERSION ${PHYSEME_VERSION} LANGUAGES C CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(PHYSEME_BUILD_TESTS "Build the GoogleTest unit tests" ON)

include(cmake/Dependencies.cmake)
include(cmake/Proto.cmake)

# --- tests helper (used by each module's CMakeLists) -------------------------
if(PHYSEME_BUILD_TESTS)
  enable_testing()
  include(GoogleTest)
endif()
# physeme_test(name source...): one GoogleTest executable beside the code it tests.
function(physeme_test name)
  if(PHYSEME_BUILD_TESTS)
    add_executable(${name} ${ARGN})
    target_link_libraries(${name} PRIVATE physeme::physeme physeme::deps GTest::gtest_main)
    target_compile_options(${name} PRIVATE -Wall -Wextra)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
  endif()
endfunction()

# --- libphyseme: one subdirectory per module adds its sources and tests -----
add_library(physeme)
add_library(physeme::physeme ALIAS physeme)
target_include_directories(physeme PUBLIC
  ${CMAKE_CURRENT_SOURCE_DIR}/include
  ${PHYSEME_PROTO_INCLUDE_DIR})
target_compile_definitions(physeme PRIVATE PHYSEME_VERSION="${PHYSEME_VERSION}")
target_compile_options(physeme PRIVATE -Wall -Wextra)
target_link_libraries(physeme
  PUBLIC physeme_proto Eigen3::Eigen TBB::tbb
  PRIVATE physeme::deps ${CMAKE_DL_LIBS})

foreach(module base io worker mesh material fem solve model markers inverse contact dynamics)
  add_subdirectory(src/${module})
endforeach()

# --- binaries ---------------------------------------------------------------
add_executable(physeme-worker tools/physeme_worker_main.cc)
target_link_libraries(physeme-worker PRIVATE physeme::physeme)
target_compile_options(physeme-worker PRIVATE -Wall -Wextra)

add_executable(physeme-model tools/physeme_model_main.cc)
target_link_libraries(physeme-model PRIVATE physeme::physeme)
target_compile_options(physeme-model PRIVATE -Wall -Wextra)

add_executable(physeme-bench-fem tools/physeme_bench_fem_main.cc)
target_link_libraries(physeme-bench-fem PRIVATE physeme::physeme)
target_compile_options(physeme-bench-fem PRIVATE -Wall -Wextra)

add_executable(physeme-bench-invert tools/physeme_bench_invert_main.cc)
target_link_libraries(physeme-bench-invert PRIVATE physeme::physeme)
target_compile_options(physeme-bench-invert PRIVATE -Wall -Wextra)
