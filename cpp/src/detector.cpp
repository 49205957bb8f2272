// YuNet 2023mar: cv::dnn forward + the decode of shared/models/yunet/NOTES.md (OpenCV 4.6's
// FaceDetectorYN expects the 2021 output layout and cannot load this model).
#include <opencv2/dnn.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

#include "asgpose/asgpose.hpp"
#include "internal.hpp"

namespace asgpose {

// IoU of two xyxy boxes; 0 when the union is empty (app/detector.py iou_matrix).
double box_iou(const cv::Vec4d& a, const cv::Vec4d& b) {
  const double iw = std::max(0.0, std::min(a[2], b[2]) - std::max(a[0], b[0]));
  const double ih = std::max(0.0, std::min(a[3], b[3]) - std::max(a[1], b[1]));
  const double inter = iw * ih;
  const double uni = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
  return uni > 0 ? inter / uni : 0.0;
}

struct Detector::Impl {
  DetectorOptions opt;
  cv::dnn::Net net;
  std::vector<std::string> out_names;
  // reused between frames
  cv::Mat resized, blob;
  std::vector<cv::Mat> outs;
  std::vector<cv::Vec4d> boxes;
  std::vector<float> scores;
  std::vector<Landmarks> kps;
  std::vector<size_t> order;
  std::vector<char> suppressed;
};

Detector::Detector(const std::string& onnx_path, DetectorOptions opt)
    : impl_(std::make_unique<Impl>()) {
  impl_->opt = opt;
  try {
    impl_->net = cv::dnn::readNetFromONNX(onnx_path);
  } catch (const cv::Exception&) {
    throw Error(ExitCode::kModelInvalid, "cannot load face detector model " + onnx_path);
  }
  if (impl_->net.empty()) throw Error(ExitCode::kModelInvalid, "cannot load face detector model " + onnx_path);
  for (const char* kind : {"cls", "obj", "bbox", "kps"})
    for (int s : {8, 16, 32}) impl_->out_names.push_back(std::string(kind) + "_" + std::to_string(s));
  for (const auto& name : impl_->out_names) {
    if (impl_->net.getLayerId(name) < 0)
      throw Error(ExitCode::kModelInvalid, "face detector model lacks output '" + name +
                                         "' (expects YuNet 2023mar): " + onnx_path);
  }
}

Detector::~Detector() = default;

const DetectorOptions& Detector::options() const { return impl_->opt; }

void Detector::detect(const cv::Mat& frame, std::vector<Detection>& out) {
  Impl& d = *impl_;
  out.clear();
  if (frame.empty()) return;
  CV_Assert(frame.type() == CV_8UC3);
  // app/detector.py letterbox_size: scale = min(1, det_size / long side), sizes
  // floor(x * scale + 0.5), padded right/bottom with zeros to multiples of 32.
  const double scale =
      std::min(1.0, d.opt.det_size / static_cast<double>(std::max(frame.cols, frame.rows)));
  const int rw = std::max(1, static_cast<int>(std::floor(frame.cols * scale + 0.5)));
  const int rh = std::max(1, static_cast<int>(std::floor(frame.rows * scale + 0.5)));
  const int pw = (rw + 31) / 32 * 32, ph = (rh + 31) / 32 * 32;
  const cv::Mat* src = &frame;
  if (rw != frame.cols || rh != frame.rows) {
    cv::resize(frame, d.resized, cv::Size(rw, rh), 0, 0, cv::INTER_LINEAR);
    src = &d.resized;
  }
  // NCHW float32 BGR 0..255 with zero padding (what blobFromImage gives, without its
  // temporary float image).
  const int sizes[4] = {1, 3, ph, pw};
  if (d.blob.dims != 4 || d.blob.size[2] != ph || d.blob.size[3] != pw)
    d.blob.create(4, sizes, CV_32F);
  d.blob.setTo(cv::Scalar::all(0));
  for (int c = 0; c < 3; ++c) {
    float* plane = d.blob.ptr<float>(0, c);
    for (int y = 0; y < rh; ++y) {
      const uchar* row = src->ptr<uchar>(y);
      float* out = plane + static_cast<size_t>(y) * pw;
      for (int x = 0; x < rw; ++x) out[x] = static_cast<float>(row[3 * x + c]);
    }
  }
  d.net.setInput(d.blob);
  d.net.forward(d.outs, d.out_names);

  d.boxes.clear();
  d.scores.clear();
  d.kps.clear();
  const int strides[3] = {8, 16, 32};
  for (int k = 0; k < 3; ++k) {
    const int s = strides[k], cols = pw / s, n = (ph / s) * cols;
    for (int j : {k, 3 + k, 6 + k, 9 + k}) {
      const size_t per = j < 6 ? 1 : j < 9 ? 4 : 10;
      if (d.outs[j].total() != per * n || d.outs[j].depth() != CV_32F)
        throw Error(ExitCode::kModelInvalid, "face detector output " + d.out_names[j] +
                                                 " has an unexpected shape");
    }
    const float* cls = d.outs[k].ptr<float>();
    const float* obj = d.outs[3 + k].ptr<float>();
    const float* bbox = d.outs[6 + k].ptr<float>();
    const float* kp = d.outs[9 + k].ptr<float>();
    for (int i = 0; i < n; ++i) {
      // float32 like numpy: clip, product, sqrt, compare with float32(threshold).
      const float c = std::min(std::max(cls[i], 0.f), 1.f);
      const float o = std::min(std::max(obj[i], 0.f), 1.f);
      const float score = std::sqrt(c * o);
      if (!(score >= d.opt.score_threshold)) continue;
      const double col = i % cols, row = i / cols;
      const double cx = (col + static_cast<double>(bbox[4 * i])) * s;
      const double cy = (row + static_cast<double>(bbox[4 * i + 1])) * s;
      const double w = std::exp(static_cast<double>(bbox[4 * i + 2])) * s;
      const double h = std::exp(static_cast<double>(bbox[4 * i + 3])) * s;
      const cv::Vec4d b((cx - w / 2) / scale, (cy - h / 2) / scale, (cx + w / 2) / scale,
                        (cy + h / 2) / scale);
      if (std::min(b[2] - b[0], b[3] - b[1]) < d.opt.min_face) continue;
      d.boxes.push_back(b);
      d.scores.push_back(score);
      Landmarks p;
      // ((col + k) * s) / scale, the operations of app/detector.py decode.
      for (int j = 0; j < 5; ++j)
        p[j] = cv::Point2d((col + static_cast<double>(kp[10 * i + 2 * j])) * s / scale,
                           (row + static_cast<double>(kp[10 * i + 2 * j + 1])) * s / scale);
      d.kps.push_back(p);
    }
  }
  // Greedy NMS of app/detector.py: best score first (ties: lower index first); a kept box
  // suppresses every box whose IoU with it is above the threshold.
  const size_t m = d.boxes.size();
  d.order.resize(m);
  for (size_t i = 0; i < m; ++i) d.order[i] = i;
  // (score desc, index asc) is numpy's stable argsort of -score; std::sort, unlike
  // std::stable_sort, allocates nothing.
  std::sort(d.order.begin(), d.order.end(), [&](size_t a, size_t b) {
    return d.scores[a] != d.scores[b] ? d.scores[a] > d.scores[b] : a < b;
  });
  d.suppressed.assign(m, 0);
  for (size_t i : d.order) {
    if (d.suppressed[i]) continue;
    Detection det;
    det.box = d.boxes[i];
    det.score = d.scores[i];
    det.landmarks = d.kps[i];
    out.push_back(det);
    for (size_t j = 0; j < m; ++j)
      if (box_iou(d.boxes[i], d.boxes[j]) > d.opt.nms_iou) d.suppressed[j] = 1;
  }
}

}  // namespace asgpose
