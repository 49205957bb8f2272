// Mirror of asgpose/geometry.py (the functions the runtime needs).
#include <Eigen/Dense>

#include <cmath>

#include "asgpose/asgpose.hpp"

namespace asgpose::geometry {
namespace {
constexpr double kPi = 3.14159265358979323846;

cv::Matx33d rot_x(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return {1, 0, 0, 0, c, -s, 0, s, c};
}
cv::Matx33d rot_y(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return {c, 0, s, 0, 1, 0, -s, 0, c};
}
cv::Matx33d rot_z(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return {c, -s, 0, s, c, 0, 0, 0, 1};
}
}  // namespace

cv::Matx33d euler_to_matrix(const cv::Vec3d& a) { return rot_z(a[2]) * rot_y(a[1]) * rot_x(a[0]); }

cv::Vec3d matrix_to_euler(const cv::Matx33d& R) {
  const double sy = std::sqrt(R(2, 1) * R(2, 1) + R(2, 2) * R(2, 2));
  const bool locked = sy < 1e-6;
  const double pitch = locked ? std::atan2(-R(1, 2), R(1, 1)) : std::atan2(R(2, 1), R(2, 2));
  const double yaw = std::atan2(-R(2, 0), sy);
  const double roll = locked ? 0.0 : std::atan2(R(1, 0), R(0, 0));
  return {pitch, yaw, roll};
}

cv::Matx33d euler_deg_to_matrix(const cv::Vec3d& d) {
  return euler_to_matrix(d * (kPi / 180.0));
}

cv::Vec3d matrix_to_euler_deg(const cv::Matx33d& R) { return matrix_to_euler(R) * (180.0 / kPi); }

cv::Matx33d nearest_rotation(const cv::Matx33d& M) {
  Eigen::Matrix3d m;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) m(i, j) = M(i, j);
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d U = svd.matrixU();
  const Eigen::Matrix3d V = svd.matrixV();
  // numpy: d = sign(det(U Vt)), 0 -> 1; flip U's last column (smallest singular value).
  const double det = (U * V.transpose()).determinant();
  const double d = det < 0 ? -1.0 : 1.0;
  U.col(2) *= d;
  const Eigen::Matrix3d r = U * V.transpose();
  cv::Matx33d out;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) out(i, j) = r(i, j);
  return out;
}

cv::Matx33d to_camera_orientation(const cv::Matx33d& R) {
  const cv::Matx33d D(1, 0, 0, 0, -1, 0, 0, 0, -1);
  return D * R.t() * D;
}

double confidence(const cv::Matx33d& M) {
  double s = 0;
  for (int j = 0; j < 3; ++j)
    s += std::sqrt(M(0, j) * M(0, j) + M(1, j) * M(1, j) + M(2, j) * M(2, j));
  return s / 3.0;
}

cv::Matx33d mirror_x(const cv::Matx33d& M) {
  const cv::Matx33d F(-1, 0, 0, 0, 1, 0, 0, 0, 1);
  return F * M * F;
}

cv::Matx33d flip_average(const cv::Matx33d& M, const cv::Matx33d& M_mirrored) {
  return (M + mirror_x(M_mirrored)) * 0.5;
}

}  // namespace asgpose::geometry
