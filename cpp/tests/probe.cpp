// Stage probe for the parity tests: first frame of a video (or an image), one box.
//   probe VIDEO MODEL x0 y0 x1 y1 OUT_PREFIX
// writes OUT_PREFIX.crop.raw (S*S*3 uint8 BGR), OUT_PREFIX.blob.raw (3*S*S float32) and
// prints "raw <9 floats>" from the pose network and "conf <confidence>" (17 digits).
// ASGPOSE_PROBE_FLIP=0|1 overrides the model's flip averaging.
#include <opencv2/videoio.hpp>

#include <cstdio>
#include <cstdlib>
#include <fstream>

#include "asgpose/asgpose.hpp"

int main(int argc, char** argv) {
  if (argc != 8) {
    std::fprintf(stderr, "usage: probe VIDEO MODEL x0 y0 x1 y1 OUT_PREFIX\n");
    return 2;
  }
  cv::VideoCapture cap(argv[1]);
  cv::Mat frame;
  if (!cap.read(frame)) {
    std::fprintf(stderr, "cannot read %s\n", argv[1]);
    return 2;
  }
  asgpose::EstimatorOptions opt;
  if (const char* flip = std::getenv("ASGPOSE_PROBE_FLIP")) opt.flip_average = std::atoi(flip);
  asgpose::Estimator est(argv[2], opt);
  const cv::Vec4d box(std::atof(argv[3]), std::atof(argv[4]), std::atof(argv[5]), std::atof(argv[6]));
  const int s = est.preprocessing().input_size;
  cv::Mat crop, blob;
  asgpose::crop::crop(frame, box, s, crop);
  asgpose::to_input(crop, est.preprocessing(), blob);
  const std::string prefix = argv[7];
  std::ofstream(prefix + ".crop.raw", std::ios::binary)
      .write(reinterpret_cast<const char*>(crop.data), static_cast<std::streamsize>(crop.total() * 3));
  std::ofstream(prefix + ".blob.raw", std::ios::binary)
      .write(reinterpret_cast<const char*>(blob.ptr<float>()),
             static_cast<std::streamsize>(blob.total() * sizeof(float)));
  asgpose::PoseOutput out;
  est.estimate_crop(crop, out);
  std::printf("raw");
  for (double v : out.raw.val) std::printf(" %.9g", v);
  std::printf("\nconf %.17g\n", out.confidence);
  return 0;
}
