// Pose network through cv::dnn: crop -> input blob -> "matrix" -> nearest rotation -> Euler.
#include <opencv2/core.hpp>
#include <opencv2/dnn.hpp>

#include <fstream>

#include "asgpose/asgpose.hpp"

namespace asgpose {
namespace {

// app/estimator.py input_size_from: asgpose.input_size, else the declared input's fixed S.
// cv::dnn does not enforce declared shapes: a size they contradict would run the network on
// the wrong crops and give wrong poses without an error (onnxruntime refuses such a run).
int input_size_from(const Preprocessing& pp, const std::vector<int64_t>& shape,
                    const std::string& path) {
  const int64_t h = shape[2] > 0 ? shape[2] : -1, w = shape[3] > 0 ? shape[3] : -1;
  if (!pp.from_metadata) {
    if (h < kMinInputSize || h > kMaxInputSize)
      throw Error(ExitCode::kModelInvalid,
                  "pose model has no asgpose.input_size metadata and no fixed input size: " +
                      path);
    return static_cast<int>(h);
  }
  if ((h > 0 && h != pp.input_size) || (w > 0 && w != pp.input_size)) {
    auto dim = [](int64_t d) { return d > 0 ? std::to_string(d) : std::string("?"); };
    throw Error(ExitCode::kModelInvalid,
                path + ": asgpose.input_size=" + std::to_string(pp.input_size) +
                    " contradicts the declared input size " + dim(h) + "x" + dim(w));
  }
  return pp.input_size;
}

}  // namespace

struct Estimator::Impl {
  Preprocessing pp;
  bool flip_average = false;
  cv::dnn::Net net;
  std::vector<std::string> out_names{"matrix"};
  cv::Mat crop, mirrored, blob;
  std::vector<cv::Mat> outs;

  // One forward pass of a crop: the raw "matrix" output.
  cv::Matx33d infer(const cv::Mat& crop_bgr) {
    to_input(crop_bgr, pp, blob);
    net.setInput(blob);
    net.forward(outs, out_names);
    const cv::Mat& m = outs[0];
    if (m.total() != 9 || m.depth() != CV_32F)
      throw Error(ExitCode::kModelInvalid, "pose model output 'matrix' is not (1, 3, 3) float32");
    const float* p = m.ptr<float>();
    cv::Matx33d raw;
    for (int i = 0; i < 9; ++i) raw.val[i] = p[i];
    return raw;
  }
};

Estimator::Estimator(const std::string& onnx_path, EstimatorOptions opt)
    : impl_(std::make_unique<Impl>()) {
  if (!std::ifstream(onnx_path, std::ios::binary))
    throw Error(ExitCode::kModelInvalid, "pose model not found: " + onnx_path);
  impl_->pp = preprocessing_from_metadata(read_onnx_metadata(onnx_path));
  const auto shape = read_onnx_input_shape(onnx_path, "input");
  if (shape.size() != 4)
    throw Error(ExitCode::kModelInvalid,
                "expected one input 'input' (B, 3, S, S) in pose model " + onnx_path);
  impl_->pp.input_size = input_size_from(impl_->pp, shape, onnx_path);
  if (opt.input_size_override > 0) impl_->pp.input_size = opt.input_size_override;
  impl_->flip_average = opt.flip_average < 0 ? impl_->pp.flip_average : opt.flip_average != 0;
  try {
    impl_->net = cv::dnn::readNetFromONNX(onnx_path);
  } catch (const cv::Exception&) {
    throw Error(ExitCode::kModelInvalid, "cannot load pose model (cv::dnn rejected it): " + onnx_path);
  }
  if (impl_->net.empty()) throw Error(ExitCode::kModelInvalid, "cannot load pose model: " + onnx_path);
  if (opt.backend >= 0) impl_->net.setPreferableBackend(opt.backend);
  if (opt.target >= 0) impl_->net.setPreferableTarget(opt.target);
  if (impl_->net.getLayerId("matrix") < 0) {
    // The output may be named after a layer with another name; accept an unconnected output
    // whose name is "matrix".
    bool found = false;
    for (const auto& n : impl_->net.getUnconnectedOutLayersNames()) found = found || n == "matrix";
    if (!found) throw Error(ExitCode::kModelInvalid, "pose model has no output 'matrix': " + onnx_path);
  }
  // One dry run: shape errors surface here as a model error instead of on the first face.
  try {
    const int s = impl_->pp.input_size;
    impl_->crop = cv::Mat::zeros(s, s, CV_8UC3);
    PoseOutput tmp;
    estimate_crop(impl_->crop, tmp);
  } catch (const cv::Exception&) {
    throw Error(ExitCode::kModelInvalid, "pose model does not run on a (1, 3, " +
                                      std::to_string(impl_->pp.input_size) + ", " +
                                      std::to_string(impl_->pp.input_size) +
                                      ") input: " + onnx_path);
  }
}

Estimator::~Estimator() = default;

const Preprocessing& Estimator::preprocessing() const { return impl_->pp; }

void Estimator::estimate(const cv::Mat& frame, const cv::Vec4d& crop_box, PoseOutput& out) {
  crop::crop(frame, crop_box, impl_->pp.input_size, impl_->crop);
  estimate_crop(impl_->crop, out);
}

void Estimator::estimate_crop(const cv::Mat& crop_bgr, PoseOutput& out) {
  Impl& d = *impl_;
  out.raw = d.infer(crop_bgr);
  if (d.flip_average) {
    // Batch 1 twice, not one batch of 2: OpenCV 4.6 DNN's batched runs are not trusted here
    // (cpp/README.md); the mirrored crop is the same pixels, columns reversed.
    cv::flip(crop_bgr, d.mirrored, 1);
    out.raw = geometry::flip_average(out.raw, d.infer(d.mirrored));
  }
  out.R = geometry::nearest_rotation(out.raw);
  out.pyr_deg = geometry::matrix_to_euler_deg(out.R);
  out.confidence = geometry::confidence(out.raw);
}

}  // namespace asgpose
