# A project that uses an installed asgpose:
#   cmake -S cpp/examples -B build-example -DCMAKE_PREFIX_PATH=<asgpose install prefix>
cmake_minimum_required(VERSION 3.16)
project(asgpose_capture_loop LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(asgpose 0.1 REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS videoio)
add_executable(capture_loop capture_loop.cpp)
target_link_libraries(capture_loop PRIVATE asgpose::asgpose opencv_videoio)
message(STATUS "asgpose detector model: ${asgpose_DETECTOR_MODEL}")
