// Confidence parity probe: a model's asgpose.confidence_quantiles as the C++ client reads
// them, applied to lines from a file written by Python (tests/test_cpp_parity.py compares
// with app/estimator.py), printed at full precision:
//   "X x"                     -> "N <empirical_cdf(x, one_minus_norm)> Y <empirical_cdf(x, abs_yaw)>"
//   "M m00 ... m22 yaw_deg"   -> "C <confidence_of(M, yaw_deg, tables)>"
//   "M3 m00 ... m22 yaw_deg r" -> "C <confidence_of(M, yaw_deg, tables, r)>"
//   "P x0 y0 ... x_K-1 y_K-1" -> "P <geometry::points_residual(points, the model's template)>"
// A model error (bad metadata) prints its one line on stderr and exits 7.
#include <cmath>
#include <cstdio>
#include <sstream>
#include <string>
#include <vector>

#include "asgpose/asgpose.hpp"
#include "line_probe.hpp"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: confidence_io MODEL.onnx FILE\n");
    return 2;
  }
  asgpose::ConfidenceQuantiles q;
  std::vector<cv::Vec3d> X;
  try {
    const auto meta = asgpose::read_onnx_metadata(argv[1]);
    q = asgpose::confidence_quantiles_from_metadata(meta);
    X = asgpose::points_template_from_metadata(meta);
  } catch (const asgpose::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return static_cast<int>(e.code());
  }
  return run_line_probe(argv[2], [&](const std::string& kind, std::istringstream& ss) {
    if (kind == "X") {
      double x = 0;
      ss >> x;
      if (q.present())
        std::printf("N %.17g Y %.17g", asgpose::empirical_cdf(x, q.one_minus_norm),
                    asgpose::empirical_cdf(x, q.abs_yaw));
      else
        std::printf("none");
      return true;
    }
    if (kind == "M" || kind == "M3") {
      cv::Matx33d M;
      double yaw = 0, r = std::nan("");
      for (double& v : M.val) ss >> v;
      ss >> yaw;
      if (kind == "M3") ss >> r;
      std::printf("C %.17g", asgpose::confidence_of(M, yaw, q, r));
      return true;
    }
    if (kind == "P") {
      std::vector<cv::Vec2d> u(X.size());
      for (auto& p : u) ss >> p[0] >> p[1];
      std::printf("P %.17g", asgpose::geometry::points_residual(u, X));
      return true;
    }
    return false;
  });
}
