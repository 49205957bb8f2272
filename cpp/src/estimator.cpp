// Pose network through cv::dnn: crop -> input blob -> "matrix" -> nearest rotation -> Euler.
#include <opencv2/core.hpp>
#include <opencv2/dnn.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>

#include "asgpose/asgpose.hpp"

namespace asgpose {

double empirical_cdf(double x, const std::vector<double>& q) {
  if (std::isnan(x)) return x;
  const size_t k = q.size(), last = k - 1;
  const size_t lo = static_cast<size_t>(std::lower_bound(q.begin(), q.end(), x) - q.begin());
  const size_t hi = static_cast<size_t>(std::upper_bound(q.begin(), q.end(), x) - q.begin());
  // x equals q[lo .. hi - 1]: the middle of their probabilities (a mid-rank).
  if (lo < hi) return static_cast<double>(lo + hi - 1) / 2.0 / static_cast<double>(last);
  if (lo == 0) return 0.0;  // below the table
  if (lo == k) return 1.0;  // above it
  const size_t i = lo - 1, j = lo;
  return (static_cast<double>(i) + (x - q[i]) / (q[j] - q[i])) / static_cast<double>(last);
}

double confidence_of(const cv::Matx33d& raw, double yaw_deg, const ConfidenceQuantiles& q,
                     double points_residual) {
  const double norm = geometry::confidence(raw);
  if (!q.present()) return norm;
  const double u =
      empirical_cdf(1.0 - norm, q.one_minus_norm) + empirical_cdf(std::fabs(yaw_deg), q.abs_yaw);
  if (!q.has_points()) return 1.0 - u / 2.0;
  return 1.0 - (u + empirical_cdf(points_residual, q.points_residual)) / 3.0;
}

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
  ConfidenceQuantiles quantiles;
  std::vector<cv::Vec3d> points_template;  // empty: no points head in use
  bool flip_average = false;
  bool batch2 = false;  // flip averaging as one batch of 2 (checked at load time)
  cv::dnn::Net net;
  std::vector<std::string> out_names{"matrix"};
  cv::Mat crop, mirrored, blob, blob2;
  std::vector<cv::Mat> outs;

  std::vector<cv::Vec2d> pts, pts_mirrored;  // the last run's "points" (crop, mirror)

  static cv::Matx33d raw_at(const cv::Mat& m, int k) {
    const float* p = m.ptr<float>() + 9 * k;
    cv::Matx33d raw;
    for (int i = 0; i < 9; ++i) raw.val[i] = p[i];
    return raw;
  }

  // Face k's points out of the "points" output of a batch of n: K x 2 floats each.
  bool points_at(int k, int n, std::vector<cv::Vec2d>& into) const {
    if (points_template.empty()) return true;
    const size_t K = points_template.size();
    const cv::Mat& m = outs[1];
    if (m.total() != K * 2 * static_cast<size_t>(n) || m.depth() != CV_32F || !m.isContinuous())
      return false;
    const float* p = m.ptr<float>() + 2 * K * static_cast<size_t>(k);
    into.resize(K);
    for (size_t i = 0; i < K; ++i) into[i] = cv::Vec2d(p[2 * i], p[2 * i + 1]);
    return true;
  }

  // One forward pass of a crop: the raw "matrix" output (its points into `points`).
  cv::Matx33d infer(const cv::Mat& crop_bgr, std::vector<cv::Vec2d>& points) {
    to_input(crop_bgr, pp, blob);
    net.setInput(blob);
    net.forward(outs, out_names);
    const cv::Mat& m = outs[0];
    if (m.total() != 9 || m.depth() != CV_32F)
      throw Error(ExitCode::kModelInvalid, "pose model output 'matrix' is not (1, 3, 3) float32");
    if (!points_at(0, 1, points))
      throw Error(ExitCode::kModelInvalid,
                  "pose model output 'points' is not (1, " +
                      std::to_string(points_template.size()) + ", 2) float32");
    return raw_at(m, 0);
  }

  // The crop and its mirror in one forward of a batch of 2 (app/estimator.py flip_averaged,
  // which batches them the same way). False when the output is not 2 x 9 floats.
  bool infer_pair(const cv::Mat& crop_bgr, const cv::Mat& mirrored_bgr, cv::Matx33d& raw,
                  cv::Matx33d& raw_mirrored) {
    const int s = crop_bgr.rows;
    const int sizes[4] = {2, 3, s, s};
    if (blob2.dims != 4 || blob2.size[0] != 2 || blob2.size[2] != s || blob2.size[3] != s)
      blob2.create(4, sizes, CV_32F);
    // to_input writes each half in place: headers of the right shape over blob2's memory.
    const int one[4] = {1, 3, s, s};
    cv::Mat first(4, one, CV_32F, blob2.ptr<float>(0)), second(4, one, CV_32F, blob2.ptr<float>(1));
    to_input(crop_bgr, pp, first);
    to_input(mirrored_bgr, pp, second);
    net.setInput(blob2);
    net.forward(outs, out_names);
    // OpenCV 4.6 reports (2, 3, 1, 3) for the exported graphs: 18 floats in (2, 3, 3) order.
    const cv::Mat& m = outs[0];
    if (m.total() != 18 || m.depth() != CV_32F || !m.isContinuous()) return false;
    if (!points_at(0, 2, pts) || !points_at(1, 2, pts_mirrored)) return false;
    raw = raw_at(m, 0);
    raw_mirrored = raw_at(m, 1);
    return true;
  }

  // The residual of the last run's points (crop and mirror averaged when `both`).
  double residual(bool both) const {
    if (points_template.empty()) return std::nan("");
    const double r = geometry::points_residual(pts, points_template);
    return both ? 0.5 * (r + geometry::points_residual(pts_mirrored, points_template)) : r;
  }

  // Whether a batch of 2 gives what two runs of 1 give, on a fixed noise crop: Debian's
  // cv::dnn gave a wrong shape and wrong values at batch 4 for an exported ResNet-18
  // (cpp/README.md), so the batch is used only where this model passes.
  bool batch2_agrees(int s) {
    cv::Mat noise(s, s, CV_8UC3), flipped;
    cv::RNG rng(20240617);
    rng.fill(noise, cv::RNG::UNIFORM, 0, 256);
    cv::flip(noise, flipped, 1);
    std::vector<cv::Vec2d> qa, qb;
    const cv::Matx33d a = infer(noise, qa), b = infer(flipped, qb);
    cv::Matx33d pa, pb;
    if (!infer_pair(noise, flipped, pa, pb)) return false;
    // Same input, same kernels: differences are rounding in a reordered sum, if any.
    const double tol = 1e-5 * (1.0 + cv::norm(a, cv::NORM_INF) + cv::norm(b, cv::NORM_INF));
    for (size_t i = 0; i < qa.size(); ++i)
      if (cv::norm(pts[i] - qa[i], cv::NORM_INF) > 1e-5 * (1.0 + cv::norm(qa[i], cv::NORM_INF)) ||
          cv::norm(pts_mirrored[i] - qb[i], cv::NORM_INF) >
              1e-5 * (1.0 + cv::norm(qb[i], cv::NORM_INF)))
        return false;
    return cv::norm(pa - a, cv::NORM_INF) <= tol && cv::norm(pb - b, cv::NORM_INF) <= tol;
  }
};

Estimator::Estimator(const std::string& onnx_path, EstimatorOptions opt)
    : impl_(std::make_unique<Impl>()) {
  if (!std::ifstream(onnx_path, std::ios::binary))
    throw Error(ExitCode::kModelInvalid, "pose model not found: " + onnx_path);
  const auto meta = read_onnx_metadata(onnx_path);
  impl_->pp = preprocessing_from_metadata(meta);
  impl_->quantiles = confidence_quantiles_from_metadata(meta);
  impl_->points_template = points_template_from_metadata(meta);
  if (impl_->quantiles.has_points() && impl_->points_template.empty())
    throw Error(ExitCode::kModelInvalid,
                "pose model's asgpose.confidence_quantiles has points_residual but the model has "
                "no asgpose.points_template: " + onnx_path);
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
    // asgexport's int8 files say so; asgapp (onnxruntime) runs them, Debian's cv::dnn does not
    // load QDQ graphs nor the quantised head of the exported models.
    const auto q = meta.find("asgpose.quantization");
    if (q != meta.end())
      throw Error(ExitCode::kModelInvalid,
                  "cannot load pose model: it is quantised (asgpose.quantization=" + q->second +
                      "), and cv::dnn (OpenCV 4.6) runs only the float model: " + onnx_path);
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
  if (!impl_->points_template.empty()) {
    bool found = impl_->net.getLayerId("points") >= 0;
    for (const auto& n : impl_->net.getUnconnectedOutLayersNames()) found = found || n == "points";
    if (!found)
      throw Error(ExitCode::kModelInvalid,
                  "pose model has asgpose.points_template but no output 'points' (B, K, 2): " +
                      onnx_path);
    impl_->out_names.push_back("points");
  }
  // One dry run: shape errors surface here as a model error instead of on the first face.
  try {
    const int s = impl_->pp.input_size;
    impl_->crop = cv::Mat::zeros(s, s, CV_8UC3);
    PoseOutput tmp;
    estimate_crop(impl_->crop, tmp);
    // A model declared with a fixed batch of 1 is run as it says.
    if (impl_->flip_average && opt.flip_batch && shape[0] != 1) {
      try {
        impl_->batch2 = impl_->batch2_agrees(s);
      } catch (const cv::Exception&) {
        impl_->batch2 = false;  // cv::dnn cannot run it at batch 2: two runs of 1 it is
      }
    }
  } catch (const cv::Exception&) {
    throw Error(ExitCode::kModelInvalid, "pose model does not run on a (1, 3, " +
                                      std::to_string(impl_->pp.input_size) + ", " +
                                      std::to_string(impl_->pp.input_size) +
                                      ") input: " + onnx_path);
  }
}

Estimator::~Estimator() = default;

const Preprocessing& Estimator::preprocessing() const { return impl_->pp; }

const ConfidenceQuantiles& Estimator::confidence_quantiles() const { return impl_->quantiles; }

const std::vector<cv::Vec3d>& Estimator::points_template() const { return impl_->points_template; }

bool Estimator::flip_batched() const { return impl_->batch2; }

void Estimator::estimate(const cv::Mat& frame, const cv::Vec4d& crop_box, PoseOutput& out) {
  crop::crop(frame, crop_box, impl_->pp.input_size, impl_->crop);
  estimate_crop(impl_->crop, out);
}

void Estimator::estimate_crop(const cv::Mat& crop_bgr, PoseOutput& out) {
  Impl& d = *impl_;
  if (d.flip_average) {
    // The mirrored crop is the same pixels, columns reversed (numpy's x[..., ::-1]).
    cv::flip(crop_bgr, d.mirrored, 1);
    cv::Matx33d raw, raw_mirrored;
    if (!(d.batch2 && d.infer_pair(crop_bgr, d.mirrored, raw, raw_mirrored))) {
      raw = d.infer(crop_bgr, d.pts);
      raw_mirrored = d.infer(d.mirrored, d.pts_mirrored);
    }
    out.raw = geometry::flip_average(raw, raw_mirrored);
  } else {
    out.raw = d.infer(crop_bgr, d.pts);
  }
  out.points_residual = d.residual(d.flip_average);
  out.R = geometry::nearest_rotation(out.raw);
  out.pyr_deg = geometry::matrix_to_euler_deg(out.R);
  out.confidence = confidence_of(out.raw, out.pyr_deg[1], d.quantiles, out.points_residual);
}

}  // namespace asgpose
