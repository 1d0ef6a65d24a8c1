# Generates C++ for proto/physeme/v1/*.proto with Debian's protoc (3.21) at
# build time into the build tree; target physeme_proto.

set(PHYSEME_PROTO_ROOT "${CMAKE_CURRENT_SOURCE_DIR}/../proto")
set(PHYSEME_PROTO_INCLUDE_DIR "${CMAKE_CURRENT_BINARY_DIR}/gen")
file(GLOB PHYSEME_PROTO_FILES CONFIGURE_DEPENDS "${PHYSEME_PROTO_ROOT}/physeme/v1/*.proto")

set(physeme_proto_sources)
foreach(proto ${PHYSEME_PROTO_FILES})
  get_filename_component(stem ${proto} NAME_WE)
  set(out_cc "${PHYSEME_PROTO_INCLUDE_DIR}/physeme/v1/${stem}.pb.cc")
  set(out_h "${PHYSEME_PROTO_INCLUDE_DIR}/physeme/v1/${stem}.pb.h")
  add_custom_command(
    OUTPUT ${out_cc} ${out_h}
    COMMAND ${CMAKE_COMMAND} -E make_directory "${PHYSEME_PROTO_INCLUDE_DIR}"
    COMMAND protobuf::protoc --cpp_out=${PHYSEME_PROTO_INCLUDE_DIR} -I ${PHYSEME_PROTO_ROOT} ${proto}
    DEPENDS ${proto} protobuf::protoc
    COMMENT "protoc ${stem}.proto"
    VERBATIM)
  list(APPEND physeme_proto_sources ${out_cc})
endforeach()

add_library(physeme_proto STATIC ${physeme_proto_sources})
target_include_directories(physeme_proto PUBLIC ${PHYSEME_PROTO_INCLUDE_DIR})
target_link_libraries(physeme_proto PUBLIC protobuf::libprotobuf)
