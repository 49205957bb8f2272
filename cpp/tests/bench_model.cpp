// Pose-network latency through cv::dnn, for scripts/bench_cpp.py.
//   asgpose_bench_model MODEL [--runs N] [--threads N] [--backend B] [--target T]
//                       [--flip -1|0|1] [--flip-batch 0|1] | --list
// prints "median_ms=<x> min_ms=<y> runs=<n> input=<S> flip=<0|1> flip_batched=<0|1>": one
// estimate_crop (with --flip 1: the crop and its mirror, one batch of 2 unless --flip-batch 0
// or the model failed the load-time check).
#include <opencv2/dnn.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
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
  if (argc >= 3 && std::strcmp(argv[2], "--profile") == 0) {
    // Per-layer-type time of one forward (cv::dnn's own profile), after warm-up.
    cv::dnn::Net net = cv::dnn::readNetFromONNX(argv[1]);
    const int s = asgpose::preprocessing_from_metadata(asgpose::read_onnx_metadata(argv[1])).input_size;
    const int shape[4] = {1, 3, s, s};
    cv::Mat x(4, shape, CV_32F);
    cv::randn(x, 0, 1);
    std::map<std::string, double> by_type;
    double total = 0;
    for (int r = 0; r < 8; ++r) {
      net.setInput(x);
      net.forward("matrix");
      if (r < 3) continue;
      std::vector<double> t;
      total += net.getPerfProfile(t) * 1000.0 / cv::getTickFrequency();
      const auto names = net.getLayerNames();
      for (size_t i = 0; i < t.size() && i < names.size(); ++i)
        by_type[net.getLayer(net.getLayerId(names[i]))->type] += t[i] * 1000.0 / cv::getTickFrequency();
    }
    std::printf("forward_ms=%.2f\n", total / 5);
    for (const auto& kv : by_type) std::printf("%s_ms=%.2f\n", kv.first.c_str(), kv.second / 5);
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
    else if (k == "--flip") opt.flip_average = v;
    else if (k == "--flip-batch") opt.flip_batch = v != 0;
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
    // EstimatorOptions::flip_average: -1 is the model's own asgpose.flip_average.
    const bool flip =
        opt.flip_average < 0 ? est.preprocessing().flip_average : opt.flip_average != 0;
    std::printf("median_ms=%.3f min_ms=%.3f runs=%d input=%d flip=%d flip_batched=%d\n",
                ms[ms.size() / 2], ms[0], runs, s, flip ? 1 : 0, est.flip_batched() ? 1 : 0);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
