cmake_minimum_required(VERSION 3.16)
project(asgpose VERSION 0.1.0 LANGUAGES CXX)

# Debian packages only: libopencv-dev (4.6) and libeigen3-dev (3.4).
option(ASGPOSE_BUILD_TESTS "Build the CTest suite" ON)
option(ASGPOSE_BUILD_EXAMPLES "Build examples/capture_loop" ON)
option(ASGPOSE_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc dnn videoio imgcodecs)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)  # asgpose-cli decodes ahead in a thread
include(GNUInstallDirs)

if(ASGPOSE_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

# The YuNet detector ships with the Python runtime (app/models); the C++ install carries a copy.
set(ASGPOSE_YUNET_SOURCE "${CMAKE_CURRENT_SOURCE_DIR}/../app/models/face_detection_yunet_2023mar.onnx")
# The default pose model (app/models/asgpose_default.onnx) is installed too.
set(ASGPOSE_MODEL_SOURCE "${CMAKE_CURRENT_SOURCE_DIR}/../app/models/asgpose_default.onnx")
set(ASGPOSE_DATADIR "${CMAKE_INSTALL_DATADIR}/asgpose")

# The crop framing constants live in asgpose/crop.py (calibrated there) and nowhere else: they
# are read from it, with no copy here that could drift. tests/test_cpp_parity.py checks the
# compiled values as well. A build outside the repository names the file with ASGPOSE_CROP_PY.
set(ASGPOSE_CROP_PY "${CMAKE_CURRENT_SOURCE_DIR}/../asgpose/crop.py" CACHE FILEPATH
    "asgpose/crop.py, the source of the crop constants")
if(NOT EXISTS "${ASGPOSE_CROP_PY}")
  message(FATAL_ERROR "asgpose: the crop constants come from asgpose/crop.py, not found at "
                      "'${ASGPOSE_CROP_PY}' (build from the repository or set ASGPOSE_CROP_PY)")
endif()
file(STRINGS "${ASGPOSE_CROP_PY}" _scale REGEX "^DETECTION_SCALE *=")
file(STRINGS "${ASGPOSE_CROP_PY}" _shift REGEX "^DETECTION_SHIFT *=")
set(_num "[-+]?[0-9]*\\.?[0-9]+([eE][-+]?[0-9]+)?")
if(_scale MATCHES "= *(${_num}) *(#.*)?$")
  set(ASGPOSE_DETECTION_SCALE ${CMAKE_MATCH_1})
else()
  message(FATAL_ERROR "cannot read DETECTION_SCALE from ${ASGPOSE_CROP_PY}: '${_scale}'")
endif()
if(_shift MATCHES "= *\\( *(${_num}) *, *(${_num}) *\\)")
  set(ASGPOSE_DETECTION_SHIFT_X ${CMAKE_MATCH_1})
  set(ASGPOSE_DETECTION_SHIFT_Y ${CMAKE_MATCH_3})
else()
  message(FATAL_ERROR "cannot read DETECTION_SHIFT from ${ASGPOSE_CROP_PY}: '${_shift}'")
endif()
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${ASGPOSE_CROP_PY}")
message(STATUS "asgpose: crop scale ${ASGPOSE_DETECTION_SCALE}, shift (${ASGPOSE_DETECTION_SHIFT_X}, ${ASGPOSE_DETECTION_SHIFT_Y})")
configure_file(cmake/crop_constants.hpp.in "${CMAKE_CURRENT_BINARY_DIR}/include/asgpose/crop_constants.hpp" @ONLY)

add_library(asgpose
  src/geometry.cpp src/crop.cpp src/onnx_metadata.cpp src/detector.cpp src/estimator.cpp
  src/tracker.cpp src/pipeline.cpp)
add_library(asgpose::asgpose ALIAS asgpose)
target_include_directories(asgpose PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(asgpose PUBLIC opencv_core PRIVATE opencv_imgproc opencv_dnn Eigen3::Eigen)
target_compile_definitions(asgpose PRIVATE ASGPOSE_VERSION="${PROJECT_VERSION}")
target_compile_options(asgpose PRIVATE -Wall -Wextra)
set_target_properties(asgpose PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_executable(asgpose-cli tools/asgpose_cli.cpp)
target_link_libraries(asgpose-cli PRIVATE asgpose opencv_videoio opencv_imgproc opencv_imgcodecs
                      Threads::Threads)
target_compile_options(asgpose-cli PRIVATE -Wall -Wextra)
target_compile_definitions(asgpose-cli PRIVATE
  ASGPOSE_YUNET_BUILD="${ASGPOSE_YUNET_SOURCE}"
  ASGPOSE_YUNET_INSTALL="${CMAKE_INSTALL_PREFIX}/${ASGPOSE_DATADIR}/face_detection_yunet_2023mar.onnx"
  ASGPOSE_MODEL_BUILD="${ASGPOSE_MODEL_SOURCE}"
  ASGPOSE_MODEL_INSTALL="${CMAKE_INSTALL_PREFIX}/${ASGPOSE_DATADIR}/asgpose_default.onnx")

if(ASGPOSE_BUILD_EXAMPLES)
  add_executable(capture_loop examples/capture_loop.cpp)
  target_link_libraries(capture_loop PRIVATE asgpose opencv_videoio)
endif()

# ---- install + package config (find_package(asgpose))
include(CMakePackageConfigHelpers)
install(TARGETS asgpose EXPORT asgposeTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(TARGETS asgpose-cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(DIRECTORY include/asgpose DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/include/asgpose/crop_constants.hpp"
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/asgpose)
if(EXISTS "${ASGPOSE_YUNET_SOURCE}")
  install(FILES "${ASGPOSE_YUNET_SOURCE}" DESTINATION ${ASGPOSE_DATADIR})
  install(FILES "${CMAKE_CURRENT_SOURCE_DIR}/../app/models/LICENSE"
          DESTINATION ${ASGPOSE_DATADIR} RENAME LICENSE.yunet)
endif()
if(EXISTS "${ASGPOSE_MODEL_SOURCE}")
  install(FILES "${ASGPOSE_MODEL_SOURCE}" DESTINATION ${ASGPOSE_DATADIR})
endif()
install(EXPORT asgposeTargets NAMESPACE asgpose:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/asgpose)
configure_package_config_file(cmake/asgposeConfig.cmake.in
  "${CMAKE_CURRENT_BINARY_DIR}/asgposeConfig.cmake"
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/asgpose
  PATH_VARS ASGPOSE_DATADIR)
write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/asgposeConfigVersion.cmake"
  COMPATIBILITY SameMinorVersion)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/asgposeConfig.cmake"
              "${CMAKE_CURRENT_BINARY_DIR}/asgposeConfigVersion.cmake"
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/asgpose)

if(ASGPOSE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
