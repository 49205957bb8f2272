// Frame in -> poses out, the order of app/pipeline.py (docs/PIPELINE.md):
// detect (every N-th frame; the full frame or, with RoiOptions, regions around the tracks)
// -> max_faces -> tracker -> crop + pose per track box (sorted by id) -> smoother (forget
// removed ids first) -> FacePose.
#include <algorithm>
#include <chrono>
#include <cmath>

#include "asgpose/asgpose.hpp"
#include "internal.hpp"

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
  long last_full = -1;  // frame of the last full-frame detection (ROI detection); -1: none
  long last_crowd = -1;  // ... of the last one that found more than roi.max_tracks faces
  // reused between frames
  std::vector<Detection> dets, region_dets;
  std::vector<cv::Vec4d> predicted;
  std::vector<size_t> roi_order;
  std::vector<char> roi_suppressed;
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
    region_dets.reserve(64);
    predicted.reserve(64);
    roi_order.reserve(64);
    roi_suppressed.reserve(64);
    if (opt.detect_every < 1) opt.detect_every = 1;
    if (!(opt.fps > 0)) opt.fps = 30.0;
    check_roi_options(opt.roi);
  }

  // Detections of this frame into `dets`; returns whether they came from the regions.
  // app/roi.py RoiDetection.detect: a full frame when due (first frame, full_every frames
  // since the last), when the regions cost as many input pixels as the full frame, or when
  // a region loses its face; also while more than max_tracks faces are tracked or within
  // crowd_hold frames of a full detection that found more; otherwise one detection per
  // tracked face, through NMS.
  bool detect(const cv::Mat& frame) {
    const RoiOptions& r = opt.roi;
    if (r.enabled) {
      const bool due = last_full < 0 || frames - last_full >= r.full_every;
      tracker.predicted_live(predicted);
      const bool crowd = static_cast<long>(predicted.size()) > r.max_tracks ||
                         (last_crowd >= 0 && frames - last_crowd < r.crowd_hold);
      // The full frame's padded input (Detector::detect's letterbox): the detector's cost
      // is about proportional to its input pixels.
      const double scale = std::min(
          1.0, opt.detector.det_size / static_cast<double>(std::max(frame.cols, frame.rows)));
      auto padded = [scale](int n) {
        return (std::max(1, static_cast<int>(std::floor(n * scale + 0.5))) + 31) / 32 * 32L;
      };
      const bool cheaper = static_cast<long>(predicted.size()) * r.size * r.size <
                           padded(frame.cols) * padded(frame.rows);
      if (!due && !crowd && cheaper && detect_regions(frame)) return true;
      last_full = frames;
    }
    detector.detect(frame, dets);
    if (r.enabled && static_cast<long>(dets.size()) > r.max_tracks) last_crowd = frames;
    return false;
  }

  bool detect_regions(const cv::Mat& frame) {
    const RoiOptions& r = opt.roi;
    dets.clear();
    for (const cv::Vec4d& p : predicted) {
      detector.detect_region(frame, roi_region(p, r.scale, r.size), r.size, region_dets);
      if (region_dets.empty()) return false;
      // The best IoU with the prediction; the first of equal ones (the better score).
      size_t best = 0;
      double best_iou = -1.0;
      for (size_t k = 0; k < region_dets.size(); ++k) {
        const double v = box_iou(p, region_dets[k].box);
        if (v > best_iou) {
          best_iou = v;
          best = k;
        }
      }
      if (best_iou < opt.tracker.iou_min || region_dets[best].score < r.min_score) return false;
      dets.push_back(region_dets[best]);
    }
    // NMS over the picks (two regions can hold one face), best score first; ties keep the
    // track order, as numpy's stable argsort.
    const size_t m = dets.size();
    roi_order.resize(m);
    for (size_t i = 0; i < m; ++i) roi_order[i] = i;
    std::sort(roi_order.begin(), roi_order.end(), [&](size_t a, size_t b) {
      return dets[a].score != dets[b].score ? dets[a].score > dets[b].score : a < b;
    });
    roi_suppressed.assign(m, 0);
    region_dets.clear();
    for (size_t i : roi_order) {
      if (roi_suppressed[i]) continue;
      region_dets.push_back(dets[i]);
      for (size_t j = 0; j < m; ++j)
        if (box_iou(dets[i].box, dets[j].box) > opt.detector.nms_iou) roi_suppressed[j] = 1;
    }
    dets.swap(region_dets);
    return true;
  }
};

cv::Vec4d roi_region(const cv::Vec4d& b, double scale, int size) {
  // The operations of app/roi.py region_box, in its order.
  const double step = size / 32.0;
  const double long_side = std::max(b[2] - b[0], b[3] - b[1]);
  const double side = step * std::max(1.0, std::ceil(scale * long_side / step));
  const double rx = std::floor(0.5 * (b[0] + b[2]) - side / 2 + 0.5);
  const double ry = std::floor(0.5 * (b[1] + b[3]) - side / 2 + 0.5);
  return {rx, ry, rx + side, ry + side};
}

// app/roi.py RoiSettings.check: the same ranges and messages (exit code 2).
void check_roi_options(const RoiOptions& r) {
  auto num = [](double v) {
    std::string t = std::to_string(v);
    t = t.substr(0, t.find_last_not_of('0') + 1);
    return t.back() == '.' ? t + "0" : t;
  };
  if (r.size < 32 || r.size > 2048 || r.size % 32 != 0)
    throw Error(ExitCode::kUsage,
                "roi size must be a multiple of 32 in 32..2048, not " + std::to_string(r.size));
  if (!(r.scale >= 1.0 && r.scale <= 16.0))
    throw Error(ExitCode::kUsage, "roi scale must be in 1..16, not " + num(r.scale));
  if (r.full_every < 1)
    throw Error(ExitCode::kUsage,
                "roi full-every must be >= 1, not " + std::to_string(r.full_every));
  if (!(r.min_score >= 0.0 && r.min_score <= 1.0))
    throw Error(ExitCode::kUsage, "roi min-score must be in 0..1, not " + num(r.min_score));
  if (r.max_tracks < 1)
    throw Error(ExitCode::kUsage,
                "roi max-tracks must be >= 1, not " + std::to_string(r.max_tracks));
  if (r.crowd_hold < 0)
    throw Error(ExitCode::kUsage,
                "roi crowd-hold must be >= 0, not " + std::to_string(r.crowd_hold));
}

Pipeline::Pipeline(const PipelineOptions& opt) : impl_(std::make_unique<Impl>(opt)) {}
Pipeline::~Pipeline() = default;

const StageTimes& Pipeline::last_times() const { return impl_->times; }
const Preprocessing& Pipeline::preprocessing() const { return impl_->estimator.preprocessing(); }

void Pipeline::reset() {
  impl_->tracker.reset();
  impl_->smoother.reset();
  impl_->frames = 0;
  impl_->last_full = -1;
  impl_->last_crowd = -1;
}

void Pipeline::process(const cv::Mat& frame, std::vector<FacePose>& out) {
  process(frame, static_cast<double>(impl_->frames) / impl_->opt.fps, out);
}

void Pipeline::process(const cv::Mat& frame, double time_s, std::vector<FacePose>& out) {
  detect_track(frame, impl_->tracked, impl_->times);
  estimate(frame, impl_->tracked, time_s, out, impl_->times);
}

void Pipeline::detect_track(const cv::Mat& frame, Tracked& tr, StageTimes& st) {
  Impl& d = *impl_;
  auto t0 = Clock::now();
  st.detected = d.frames % d.opt.detect_every == 0;
  st.roi = false;
  if (st.detected) {
    st.roi = d.detect(frame);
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
    d.tracker.update(d.boxes, d.scores, d.landmarks, tr);
  } else {
    st.detect_ms = 0;
    d.tracker.hold(tr);
  }
  st.track_ms = ms_since(t0);
  ++d.frames;
}

void Pipeline::estimate(const cv::Mat& frame, const Tracked& tr, double time_s,
                        std::vector<FacePose>& out, StageTimes& st) {
  Impl& d = *impl_;
  auto t0 = Clock::now();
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
