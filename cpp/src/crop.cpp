// Mirror of asgpose/crop.py (runtime part) and asgpose/preprocess.py.
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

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

namespace {
// OpenCV's invertAffineTransform, in the same double arithmetic.
cv::Matx23d invert_affine(const cv::Matx23d& M) {
  double D = M(0, 0) * M(1, 1) - M(0, 1) * M(1, 0);
  D = D != 0 ? 1.0 / D : 0.0;
  const double a11 = M(1, 1) * D, a22 = M(0, 0) * D, a12 = -M(0, 1) * D, a21 = -M(1, 0) * D;
  return {a11, a12, -a11 * M(0, 2) - a12 * M(1, 2), a21, a22, -a21 * M(0, 2) - a22 * M(1, 2)};
}

inline float px(const cv::Mat& img, int x, int y, int c) {
  if (x < 0 || y < 0 || x >= img.cols || y >= img.rows) return 0.f;  // BORDER_CONSTANT 0
  return static_cast<float>(img.ptr<uchar>(y)[3 * x + c]);
}

// fmaf(a, b, c) without needing FMA hardware: the double product of two floats is exact, so
// only the final double -> float rounding can differ from a true fma (a ~2^-29 event).
inline float fma_f(float a, float b, float c) {
  return static_cast<float>(static_cast<double>(a) * b + c);
}

// Bilinear warp with float32 coordinates and weights: the algorithm of OpenCV >= 4.11's
// warpAffine (pip opencv-python 4.11+/5.x, what asgpose.crop.crop runs), which replaced the
// 5-bit fixed-point tables of 4.6 (Debian) that differ by up to 2 levels on ~3% of pixels.
void warp_float(const cv::Mat& src, const cv::Matx23d& A, int size, cv::Mat& dst) {
  const cv::Matx23d Mi = invert_affine(A);
  float m[6];
  for (int i = 0; i < 6; ++i) m[i] = static_cast<float>(Mi.val[i]);
  for (int y = 0; y < size; ++y) {
    const float fy_row = static_cast<float>(y);
    const float rx = fma_f(m[1], fy_row, m[2]), ry = fma_f(m[4], fy_row, m[5]);
    uchar* out = dst.ptr<uchar>(y);
    for (int x = 0; x < size; ++x) {
      const float sx = fma_f(m[0], static_cast<float>(x), rx);
      const float sy = fma_f(m[3], static_cast<float>(x), ry);
      if (!(std::fabs(sx) < 1e8f && std::fabs(sy) < 1e8f)) {
        out[3 * x] = out[3 * x + 1] = out[3 * x + 2] = 0;
        continue;
      }
      // floor without a libm call (|sx|, |sy| < 1e8 fit an int).
      int x0 = static_cast<int>(sx), y0 = static_cast<int>(sy);
      x0 -= static_cast<float>(x0) > sx;
      y0 -= static_cast<float>(y0) > sy;
      const float ax = sx - static_cast<float>(x0), ay = sy - static_cast<float>(y0);
      if (x0 >= 0 && y0 >= 0 && x0 + 1 < src.cols && y0 + 1 < src.rows) {
        // Inside: no border tests (same arithmetic as below).
        const uchar* r0 = src.ptr<uchar>(y0) + 3 * x0;
        const uchar* r1 = src.ptr<uchar>(y0 + 1) + 3 * x0;
        for (int c = 0; c < 3; ++c) {
          const float p00 = r0[c], p01 = r0[3 + c], p10 = r1[c], p11 = r1[3 + c];
          const float top = p00 + ax * (p01 - p00), bot = p10 + ax * (p11 - p10);
          out[3 * x + c] = cv::saturate_cast<uchar>(cvRound(top + ay * (bot - top)));  // half to even
        }
        continue;
      }
      for (int c = 0; c < 3; ++c) {
        const float p00 = px(src, x0, y0, c), p01 = px(src, x0 + 1, y0, c);
        const float p10 = px(src, x0, y0 + 1, c), p11 = px(src, x0 + 1, y0 + 1, c);
        const float top = p00 + ax * (p01 - p00), bot = p10 + ax * (p11 - p10);
        const float v = top + ay * (bot - top);
        out[3 * x + c] = cv::saturate_cast<uchar>(cvRound(v));
      }
    }
  }
}
}  // namespace

void crop(const cv::Mat& image, const cv::Vec4d& box, int size, cv::Mat& out, CropMethod method) {
  out.create(size, size, image.type());  // no-op when already allocated with this shape
  const cv::Matx23d A = crop_affine(box, size);
  if (method == CropMethod::kFloat && image.type() == CV_8UC3) {
    warp_float(image, A, size, out);
    return;
  }
  cv::warpAffine(image, out, cv::Mat(A), cv::Size(size, size), cv::INTER_LINEAR,
                 cv::BORDER_CONSTANT, cv::Scalar::all(0));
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
