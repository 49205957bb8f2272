// Embedding asgpose in a capture loop: camera (or a video file) in, head poses out.
//
//   capture_loop MODEL.onnx DETECTOR.onnx [SOURCE]     SOURCE: camera index (default 0) or file
//
// Built in-tree and, in CI, as a consumer of the installed package (find_package(asgpose)).
#include <asgpose/asgpose.hpp>
#include <opencv2/videoio.hpp>

#include <cctype>
#include <cstdio>
#include <string>
#include <vector>

int main(int argc, char** argv) {
  if (argc < 3 || argc > 4) {
    std::fprintf(stderr, "usage: %s MODEL.onnx DETECTOR.onnx [CAMERA_INDEX | VIDEO]\n", argv[0]);
    return 2;
  }
  const std::string source = argc == 4 ? argv[3] : "0";
  try {
    asgpose::PipelineOptions opt;
    opt.pose_model = argv[1];
    opt.detector_model = argv[2];
    opt.smooth = true;
    asgpose::Pipeline pipeline(opt);  // loads both networks once

    cv::VideoCapture cap;
    if (!source.empty() && std::isdigit(static_cast<unsigned char>(source[0])))
      cap.open(std::stoi(source));
    else
      cap.open(source);
    if (!cap.isOpened()) {
      std::fprintf(stderr, "cannot open %s\n", source.c_str());
      return 3;
    }
    cv::Mat frame;                     // reused: the decoder writes into the same buffer
    std::vector<asgpose::FacePose> poses;  // reused: no allocation per frame
    for (int i = 0; cap.read(frame); ++i) {
      pipeline.process(frame, poses);
      for (const auto& p : poses)
        std::printf("frame %d face %d yaw %.1f pitch %.1f roll %.1f conf %.2f\n", i, p.face_id,
                    p.yaw, p.pitch, p.roll, p.confidence);
    }
  } catch (const asgpose::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return static_cast<int>(e.code());
  }
  return 0;
}
