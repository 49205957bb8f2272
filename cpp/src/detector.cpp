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
  std::string path;
  cv::dnn::Net net;
  // Regions (detect_region) have their own net: cv::dnn re-plans a net's buffers whenever its
  // input shape changes, and the full frame and the regions alternate.
  cv::dnn::Net roi_net;
  std::vector<std::string> out_names;
  // reused between frames
  cv::Mat resized, blob, region, roi_blob;
  std::vector<cv::Mat> outs;
  std::vector<cv::Vec4d> boxes;
  std::vector<float> scores;
  std::vector<Landmarks> kps;
  std::vector<size_t> order;
  std::vector<char> suppressed;

  void decode(int pw, int ph, double scale, double ox, double oy, std::vector<Detection>& out);
};

namespace {
cv::dnn::Net read_yunet(const std::string& path) {
  cv::dnn::Net net;
  try {
    net = cv::dnn::readNetFromONNX(path);
  } catch (const cv::Exception&) {
    throw Error(ExitCode::kModelInvalid, "cannot load face detector model " + path);
  }
  if (net.empty()) throw Error(ExitCode::kModelInvalid, "cannot load face detector model " + path);
  return net;
}

// NCHW float32 BGR 0..255 with zero padding right and bottom (what blobFromImage gives,
// without its temporary float image).
void fill_blob(const cv::Mat& src, int rw, int rh, int pw, int ph, cv::Mat& blob) {
  const int sizes[4] = {1, 3, ph, pw};
  if (blob.dims != 4 || blob.size[2] != ph || blob.size[3] != pw) blob.create(4, sizes, CV_32F);
  if (rw != pw || rh != ph) blob.setTo(cv::Scalar::all(0));
  for (int c = 0; c < 3; ++c) {
    float* plane = blob.ptr<float>(0, c);
    for (int y = 0; y < rh; ++y) {
      const uchar* row = src.ptr<uchar>(y);
      float* out = plane + static_cast<size_t>(y) * pw;
      for (int x = 0; x < rw; ++x) out[x] = static_cast<float>(row[3 * x + c]);
    }
  }
}
}  // namespace

Detector::Detector(const std::string& onnx_path, DetectorOptions opt)
    : impl_(std::make_unique<Impl>()) {
  impl_->opt = opt;
  impl_->path = onnx_path;
  impl_->net = read_yunet(onnx_path);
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
  fill_blob(*src, rw, rh, pw, ph, d.blob);
  d.net.setInput(d.blob);
  d.net.forward(d.outs, d.out_names);
  d.decode(pw, ph, scale, 0.0, 0.0, out);
}

void Detector::detect_region(const cv::Mat& frame, const cv::Vec4d& region, int size,
                             std::vector<Detection>& out) {
  Impl& d = *impl_;
  out.clear();
  if (frame.empty()) return;
  CV_Assert(frame.type() == CV_8UC3);
  if (size < 32 || size % 32 != 0)
    throw Error(ExitCode::kUsage, "roi size must be a multiple of 32 in 32..2048, not " +
                                      std::to_string(size));
  if (d.roi_net.empty()) d.roi_net = read_yunet(d.path);
  // app/detector.py region_blob: the pose crop's resampling (crop::crop, the pixels of pip
  // OpenCV's warpAffine), black outside the frame; network pixel u is frame pixel
  // u / scale + x0, scale being crop_affine's x factor.
  crop::crop(frame, region, size, d.region);
  fill_blob(d.region, size, size, size, size, d.roi_blob);
  d.roi_net.setInput(d.roi_blob);
  d.roi_net.forward(d.outs, d.out_names);
  d.decode(size, size, size / std::max(region[2] - region[0], 1e-6), region[0], region[1], out);
}

// app/detector.py decode: anchors -> boxes and landmarks (network pixels / scale + offset),
// the minimum face, then greedy NMS.
void Detector::Impl::decode(int pw, int ph, double scale, double ox, double oy,
                            std::vector<Detection>& out) {
  const bool offset = ox != 0.0 || oy != 0.0;
  boxes.clear();
  scores.clear();
  kps.clear();
  const int strides[3] = {8, 16, 32};
  for (int k = 0; k < 3; ++k) {
    const int s = strides[k], cols = pw / s, n = (ph / s) * cols;
    for (int j : {k, 3 + k, 6 + k, 9 + k}) {
      const size_t per = j < 6 ? 1 : j < 9 ? 4 : 10;
      if (outs[j].total() != per * n || outs[j].depth() != CV_32F)
        throw Error(ExitCode::kModelInvalid, "face detector output " + out_names[j] +
                                                 " has an unexpected shape");
    }
    const float* cls = outs[k].ptr<float>();
    const float* obj = outs[3 + k].ptr<float>();
    const float* bbox = outs[6 + k].ptr<float>();
    const float* kp = outs[9 + k].ptr<float>();
    for (int i = 0; i < n; ++i) {
      // float32 like numpy: clip, product, sqrt, compare with float32(threshold).
      const float c = std::min(std::max(cls[i], 0.f), 1.f);
      const float o = std::min(std::max(obj[i], 0.f), 1.f);
      const float score = std::sqrt(c * o);
      if (!(score >= opt.score_threshold)) continue;
      const double col = i % cols, row = i / cols;
      const double cx = (col + static_cast<double>(bbox[4 * i])) * s;
      const double cy = (row + static_cast<double>(bbox[4 * i + 1])) * s;
      const double w = std::exp(static_cast<double>(bbox[4 * i + 2])) * s;
      const double h = std::exp(static_cast<double>(bbox[4 * i + 3])) * s;
      cv::Vec4d b((cx - w / 2) / scale, (cy - h / 2) / scale, (cx + w / 2) / scale,
                  (cy + h / 2) / scale);
      // The offset before the minimum-face test, as Python adds it (same rounding).
      if (offset) b += cv::Vec4d(ox, oy, ox, oy);
      if (std::min(b[2] - b[0], b[3] - b[1]) < opt.min_face) continue;
      boxes.push_back(b);
      scores.push_back(score);
      Landmarks p;
      // ((col + k) * s) / scale (+ offset), the operations of app/detector.py decode.
      for (int j = 0; j < 5; ++j) {
        p[j] = cv::Point2d((col + static_cast<double>(kp[10 * i + 2 * j])) * s / scale,
                           (row + static_cast<double>(kp[10 * i + 2 * j + 1])) * s / scale);
        if (offset) p[j] += cv::Point2d(ox, oy);
      }
      kps.push_back(p);
    }
  }
  // Greedy NMS of app/detector.py: best score first (ties: lower index first); a kept box
  // suppresses every box whose IoU with it is above the threshold.
  const size_t m = boxes.size();
  order.resize(m);
  for (size_t i = 0; i < m; ++i) order[i] = i;
  // (score desc, index asc) is numpy's stable argsort of -score; std::sort, unlike
  // std::stable_sort, allocates nothing.
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return scores[a] != scores[b] ? scores[a] > scores[b] : a < b;
  });
  suppressed.assign(m, 0);
  for (size_t i : order) {
    if (suppressed[i]) continue;
    Detection det;
    det.box = boxes[i];
    det.score = scores[i];
    det.landmarks = kps[i];
    out.push_back(det);
    for (size_t j = 0; j < m; ++j)
      if (box_iou(boxes[i], boxes[j]) > opt.nms_iou) suppressed[j] = 1;
  }
}

}  // namespace asgpose
