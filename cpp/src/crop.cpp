// Mirror of asgpose/crop.py (runtime part) and asgpose/preprocess.py.
#include <opencv2/imgproc.hpp>

#include <algorithm>

#include "asgpose/asgpose.hpp"

namespace asgpose {
namespace crop {

cv::Vec4d square_box(const cv::Vec4d& b, double scale, double shift_x, double shift_y) {
  const double side = scale * std::max(b[2] - b[0], b[3] - b[1]);
  const double cx = 0.5 * (b[0] + b[2]) + shift_x * side;
  const double cy = 0.5 * (b[1] + b[3]) + shift_y * side;
  return {cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2};
}

cv::Vec4d crop_box_from_detection(const cv::Vec4d& box, double scale, double shift_x,
                                  double shift_y) {
  return square_box(box, scale, shift_x, shift_y);
}

cv::Matx23d crop_affine(const cv::Vec4d& b, int size) {
  const double sx = size / std::max(b[2] - b[0], 1e-6);
  const double sy = size / std::max(b[3] - b[1], 1e-6);
  return {sx, 0.0, -b[0] * sx, 0.0, sy, -b[1] * sy};
}

void crop(const cv::Mat& image, const cv::Vec4d& box, int size, cv::Mat& out) {
  out.create(size, size, image.type());  // no-op when already allocated with this shape
  cv::warpAffine(image, out, cv::Mat(crop_affine(box, size)), cv::Size(size, size),
                 cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar::all(0));
}

}  // namespace crop

void to_input(const cv::Mat& crop_bgr, const Preprocessing& pp, cv::Mat& blob) {
  CV_Assert(crop_bgr.type() == CV_8UC3);
  const int h = crop_bgr.rows, w = crop_bgr.cols;
  const int sizes[4] = {1, 3, h, w};
  if (blob.dims != 4 || blob.type() != CV_32F || blob.size[2] != h || blob.size[3] != w ||
      blob.size[0] != 1 || blob.size[1] != 3)
    blob.create(4, sizes, CV_32F);
  float* planes[3];
  for (int c = 0; c < 3; ++c) planes[c] = blob.ptr<float>(0, c);
  // Same float32 operations and order as preprocess.to_input: (p * (1/255) - mean) / std.
  const float scale = pp.scale;
  for (int y = 0; y < h; ++y) {
    const uchar* row = crop_bgr.ptr<uchar>(y);
    for (int x = 0; x < w; ++x) {
      for (int c = 0; c < 3; ++c) {
        const int src = pp.rgb ? 2 - c : c;  // network channel c from BGR pixel
        const float v = static_cast<float>(row[3 * x + src]) * scale;
        planes[c][y * w + x] = (v - pp.mean[c]) / pp.std[c];
      }
    }
  }
}

}  // namespace asgpose
