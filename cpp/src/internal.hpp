// Helpers shared by the library's translation units (not installed).
#pragma once
#include <opencv2/core.hpp>

namespace asgpose {
// IoU of two (x0, y0, x1, y1) boxes; 0 when the union is empty.
double box_iou(const cv::Vec4d& a, const cv::Vec4d& b);
}  // namespace asgpose
