// Frame in -> poses out, the order of app/pipeline.py (docs/PIPELINE.md):
// detect (every N-th frame) -> max_faces -> tracker -> crop + pose per track box (sorted by
// id) -> smoother (forget removed ids first) -> FacePose.
#include <chrono>
#include <cmath>

#include "asgpose/asgpose.hpp"

namespace asgpose {
namespace {
using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}
}  // namespace

struct Pipeline::Impl {
  PipelineOptions opt;
  Detector detector;
  Estimator estimator;
  Tracker tracker;
  Smoother smoother;
  StageTimes times;
  long frames = 0;
  // reused between frames
  std::vector<Detection> dets;
  std::vector<cv::Vec4d> boxes;
  std::vector<float> scores;
  std::vector<Landmarks> landmarks;
  Tracked tracked;
  cv::Mat crop;
  PoseOutput pose;

  static SmootherOptions smoother_options(const PipelineOptions& o) {
    SmootherOptions s = o.smoother;
    s.fps = o.fps > 0 ? o.fps : 30.0;
    return s;
  }
  explicit Impl(const PipelineOptions& o)
      : opt(o),
        detector(o.detector_model, o.detector),
        estimator(o.pose_model, o.estimator),
        tracker(o.tracker),
        smoother(smoother_options(o)) {
    for (auto* v : {&tracked.ids, &tracked.index, &tracked.removed}) v->reserve(64);
    tracked.boxes.reserve(64);
    tracked.scores.reserve(64);
    tracked.landmarks.reserve(64);
    landmarks.reserve(64);
    boxes.reserve(64);
    scores.reserve(64);
    dets.reserve(64);
    if (opt.detect_every < 1) opt.detect_every = 1;
    if (!(opt.fps > 0)) opt.fps = 30.0;
  }
};

Pipeline::Pipeline(const PipelineOptions& opt) : impl_(std::make_unique<Impl>(opt)) {}
Pipeline::~Pipeline() = default;

const StageTimes& Pipeline::last_times() const { return impl_->times; }
const Preprocessing& Pipeline::preprocessing() const { return impl_->estimator.preprocessing(); }

void Pipeline::reset() {
  impl_->tracker.reset();
  impl_->smoother.reset();
  impl_->frames = 0;
}

void Pipeline::process(const cv::Mat& frame, std::vector<FacePose>& out) {
  process(frame, static_cast<double>(impl_->frames) / impl_->opt.fps, out);
}

void Pipeline::process(const cv::Mat& frame, double time_s, std::vector<FacePose>& out) {
  Impl& d = *impl_;
  StageTimes& st = d.times;
  auto t0 = Clock::now();
  st.detected = d.frames % d.opt.detect_every == 0;
  if (st.detected) {
    d.detector.detect(frame, d.dets);
    size_t n = d.dets.size();
    if (d.opt.max_faces > 0 && n > static_cast<size_t>(d.opt.max_faces)) n = d.opt.max_faces;
    d.boxes.resize(n);
    d.scores.resize(n);
    d.landmarks.resize(n);
    for (size_t i = 0; i < n; ++i) {  // best first: the detector's order
      d.boxes[i] = d.dets[i].box;
      d.scores[i] = d.dets[i].score;
      d.landmarks[i] = d.dets[i].landmarks;
    }
    st.detect_ms = ms_since(t0);
    t0 = Clock::now();
    d.tracker.update(d.boxes, d.scores, d.landmarks, d.tracked);
  } else {
    st.detect_ms = 0;
    d.tracker.hold(d.tracked);
  }
  st.track_ms = ms_since(t0);
  ++d.frames;

  const Tracked& tr = d.tracked;
  const size_t k = tr.ids.size();
  out.resize(k);
  st.crop_ms = st.pose_ms = 0;
  const int size = d.estimator.preprocessing().input_size;
  const double focal =
      d.opt.focal_px > 0 ? d.opt.focal_px : camera::focal_from_fov(frame.cols, d.opt.fov_deg);
  for (size_t i = 0; i < k; ++i) {
    t0 = Clock::now();
    crop::crop(frame, crop::crop_box_from_detection(tr.boxes[i]), size, d.crop);
    st.crop_ms += ms_since(t0);
    t0 = Clock::now();
    d.estimator.estimate_crop(d.crop, d.pose);
    st.pose_ms += ms_since(t0);
    FacePose& fp = out[i];
    fp.face_id = tr.ids[i];
    fp.box = tr.boxes[i];
    fp.det_score = tr.scores[i];
    fp.R = d.pose.R;
    fp.pitch = d.pose.pyr_deg[0];
    fp.yaw = d.pose.pyr_deg[1];
    fp.roll = d.pose.pyr_deg[2];
    fp.confidence = d.pose.confidence;
    fp.landmarks = tr.landmarks[i];
    fp.position = camera::head_position(tr.boxes[i], frame.cols, frame.rows, focal);
  }
  t0 = Clock::now();
  if (d.opt.smooth) {
    d.smoother.forget(tr.removed);
    for (FacePose& fp : out) {
      fp.R = d.smoother.update(fp.face_id, fp.R, time_s);
      const cv::Vec3d e = geometry::matrix_to_euler_deg(fp.R);
      fp.pitch = e[0];
      fp.yaw = e[1];
      fp.roll = e[2];
    }
  }
  st.smooth_ms = ms_since(t0);
}

namespace camera {
double focal_from_fov(int width, double fov_deg) {
  constexpr double kPi = 3.14159265358979323846;
  // app/camera.py: (width / 2) / tan(radians(fov) / 2), radians as math.radians computes it.
  return (width / 2.0) / std::tan(fov_deg * (kPi / 180.0) / 2.0);
}

cv::Vec3d head_position(const cv::Vec4d& b, int width, int height, double focal_px) {
  // The operations of app/camera.py head_position, in its order (identical doubles).
  const double z = focal_px * kFaceHeightM / (b[3] - b[1]);
  const double x = ((b[0] + b[2]) / 2.0 - width / 2.0) * z / focal_px;
  const double y = ((b[1] + b[3]) / 2.0 - height / 2.0) * z / focal_px;
  return {x, y, z};
}
}  // namespace camera

const char* version() { return ASGPOSE_VERSION; }

}  // namespace asgpose
