// Pose-network latency through cv::dnn, for scripts/bench_cpp.py.
//   asgpose_bench_model MODEL [--runs N] [--threads N] [--backend B] [--target T] [--list]
// prints "median_ms=<x> min_ms=<y> runs=<n> input=<S>".
#include <opencv2/dnn.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "asgpose/asgpose.hpp"

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: asgpose_bench_model MODEL [--runs N] [--threads N] "
                         "[--backend B] [--target T] | --list\n");
    return 2;
  }
  if (std::strcmp(argv[1], "--list") == 0) {
    for (const auto& bt : cv::dnn::getAvailableBackends())
      std::printf("backend=%d target=%d\n", bt.first, bt.second);
    std::printf("threads=%d\n", cv::getNumThreads());
    return 0;
  }
  int runs = 30;
  asgpose::EstimatorOptions opt;
  for (int i = 2; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    const int v = std::atoi(argv[i + 1]);
    if (k == "--runs") runs = v;
    else if (k == "--threads") cv::setNumThreads(v);
    else if (k == "--backend") opt.backend = v;
    else if (k == "--target") opt.target = v;
  }
  try {
    asgpose::Estimator est(argv[1], opt);
    const int s = est.preprocessing().input_size;
    cv::Mat crop(s, s, CV_8UC3);
    cv::randu(crop, 0, 255);
    asgpose::PoseOutput out;
    for (int i = 0; i < 3; ++i) est.estimate_crop(crop, out);  // warm-up
    std::vector<double> ms;
    for (int i = 0; i < runs; ++i) {
      const auto t0 = std::chrono::steady_clock::now();
      est.estimate_crop(crop, out);
      ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(ms.begin(), ms.end());
    std::printf("median_ms=%.3f min_ms=%.3f runs=%d input=%d\n", ms[ms.size() / 2], ms[0], runs, s);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
