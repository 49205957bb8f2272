// Geometry parity probe: reads lines from a file written by Python, prints results at full
// precision for tests/test_cpp_parity.py to compare with asgpose.geometry.
//   "M m00 ... m22"  -> "R <nearest_rotation 9> E <matrix_to_euler 3> Q <to_camera 9> C <conf>"
//   "E pitch yaw roll" (radians) -> "R <euler_to_matrix 9>"
//   "F m00 ... m22 n00 ... n22"   -> "X <mirror_x(M) 9> A <flip_average(M, N) 9>"
#include <cstdio>
#include <sstream>
#include <string>

#include "asgpose/asgpose.hpp"
#include "line_probe.hpp"

namespace g = asgpose::geometry;

static void put(const char* tag, const double* v, int n) {
  std::printf(" %s", tag);
  for (int i = 0; i < n; ++i) std::printf(" %.17g", v[i]);
}

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: geometry_io FILE\n");
    return 2;
  }
  return run_line_probe(argv[1], [](const std::string& kind, std::istringstream& ss) {
    if (kind == "M") {
      cv::Matx33d M;
      for (double& v : M.val) ss >> v;
      const cv::Matx33d R = g::nearest_rotation(M);
      const cv::Vec3d e = g::matrix_to_euler(M);  // on the input itself (exact rotations)
      const cv::Matx33d Q = g::to_camera_orientation(M);
      const double c = g::confidence(M);
      put("R", R.val, 9);
      put("E", e.val, 3);
      put("Q", Q.val, 9);
      put("C", &c, 1);
      return true;
    }
    if (kind == "E") {
      cv::Vec3d a;
      ss >> a[0] >> a[1] >> a[2];
      const cv::Matx33d R = g::euler_to_matrix(a);
      put("R", R.val, 9);
      return true;
    }
    if (kind == "F") {
      cv::Matx33d M, N;
      for (double& v : M.val) ss >> v;
      for (double& v : N.val) ss >> v;
      const cv::Matx33d X = g::mirror_x(M);
      const cv::Matx33d A = g::flip_average(M, N);
      put("X", X.val, 9);
      put("A", A.val, 9);
      return true;
    }
    return false;
  });
}
