// Mirror of asgpose/geometry.py (the functions the runtime needs).
#include <Eigen/Dense>

#include <algorithm>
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

double points_residual(const std::vector<cv::Vec2d>& u, const std::vector<cv::Vec3d>& X) {
  const Eigen::Index k = static_cast<Eigen::Index>(X.size());
  if (k == 0 || u.size() != X.size()) return std::nan("");
  Eigen::MatrixXd uc(k, 2), Xc(k, 3);
  for (Eigen::Index i = 0; i < k; ++i) {
    uc(i, 0) = u[i][0];
    uc(i, 1) = u[i][1];
    for (int j = 0; j < 3; ++j) Xc(i, j) = X[i][j];
  }
  uc.rowwise() -= uc.colwise().mean();
  Xc.rowwise() -= Xc.colwise().mean();
  // The least-squares map uc ~ Xc Mt, as numpy's solve(Xc^T Xc, Xc^T) @ uc.
  const Eigen::Matrix3d G = Xc.transpose() * Xc;
  const Eigen::MatrixXd Mt = G.partialPivLu().solve(Xc.transpose()) * uc;  // (3, 2)
  // Dynamic sizes: Eigen's thin SVD (V: 3 x 2, as numpy's full_matrices=False) needs them.
  const Eigen::MatrixXd M = Mt.transpose();
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(M, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Eigen::MatrixXd A = svd.matrixU() * svd.matrixV().transpose();  // (2, 3)
  const double s = svd.singularValues().mean();
  const Eigen::MatrixXd r = uc - s * Xc * A.transpose();
  const double rms = std::sqrt(r.rowwise().squaredNorm().mean());
  return rms / std::max(s, 1e-12);
}

}  // namespace asgpose::geometry
