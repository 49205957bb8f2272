// Tracker and smoother: mirror of app/tracker.py and app/smoothing.py (docs/PIPELINE.md).
#include <algorithm>
#include <cmath>
#include <limits>

#include "asgpose/asgpose.hpp"
#include "internal.hpp"

namespace asgpose {

Tracker::Tracker(TrackerOptions opt) : opt_(opt) {
  // Room for 64 faces: no allocation per frame below that.
  tracks_.reserve(64);
  kept_.reserve(64);
  pairs_.reserve(256);
  det_to_track_.reserve(64);
  det_ids_.reserve(64);
  track_matched_.reserve(64);
  order_.reserve(64);
}

void Tracker::reset() {
  tracks_.clear();
  next_id_ = 1;
}

namespace {
Landmarks nan_landmarks() {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  Landmarks l;
  l.fill(cv::Point2d(nan, nan));
  return l;
}
}  // namespace

void Tracker::update(const std::vector<cv::Vec4d>& boxes, const std::vector<float>& scores,
                     Tracked& out) {
  static const std::vector<Landmarks> none;
  update(boxes, scores, none, out);
}

void Tracker::update(const std::vector<cv::Vec4d>& boxes, const std::vector<float>& scores,
                     const std::vector<Landmarks>& landmarks, Tracked& out) {
  const bool have_lm = landmarks.size() == boxes.size();
  auto lm = [&](int d) { return have_lm ? landmarks[d] : nan_landmarks(); };
  const int nd = static_cast<int>(boxes.size()), nt = static_cast<int>(tracks_.size());
  // 1-3. IoU of each track's prediction box + vel * (misses + 1) with each detection; pairs
  // with IoU >= iou_min by IoU descending, then track id, then detection index.
  pairs_.clear();
  for (int t = 0; t < nt; ++t) {
    const Track& tr = tracks_[t];
    const cv::Vec4d pred = tr.box + tr.vel * static_cast<double>(tr.misses + 1);
    for (int d = 0; d < nd; ++d) {
      const double v = box_iou(pred, boxes[d]);
      if (v >= opt_.iou_min) pairs_.push_back({v, t, d});
    }
  }
  std::sort(pairs_.begin(), pairs_.end(), [&](const Pair& a, const Pair& b) {
    if (a.iou != b.iou) return a.iou > b.iou;
    if (tracks_[a.track].id != tracks_[b.track].id) return tracks_[a.track].id < tracks_[b.track].id;
    return a.det < b.det;
  });
  det_to_track_.assign(nd, -1);
  track_matched_.assign(nt, 0);
  for (const Pair& p : pairs_) {
    if (track_matched_[p.track] || det_to_track_[p.det] >= 0) continue;
    track_matched_[p.track] = 1;
    det_to_track_[p.det] = p.track;
  }
  // 3. Matched tracks take the detection.
  det_ids_.assign(nd, 0);
  for (int d = 0; d < nd; ++d) {
    const int t = det_to_track_[d];
    if (t < 0) continue;
    Track& tr = tracks_[t];
    // Element by element: cv::Vec's operator/ multiplies by the reciprocal (not numpy's /).
    const double m1 = static_cast<double>(tr.misses + 1);
    for (int j = 0; j < 4; ++j) {
      const double step = (boxes[d][j] - tr.box[j]) / m1;
      tr.vel[j] = opt_.vel_keep * tr.vel[j] + (1.0 - opt_.vel_keep) * step;
    }
    tr.box = boxes[d];
    tr.score = scores[d];
    tr.landmarks = lm(d);
    tr.hits += 1;
    tr.misses = 0;
    det_ids_[d] = tr.id;
  }
  // 5. Unmatched tracks miss; 4. unmatched detections start tracks (detection order).
  out.removed.clear();
  kept_.clear();
  for (int t = 0; t < nt; ++t) {
    Track& tr = tracks_[t];
    if (!track_matched_[t]) {
      tr.misses += 1;
      if (tr.misses > opt_.max_misses || tr.hits < opt_.min_hits) {
        out.removed.push_back(tr.id);
        continue;
      }
    }
    kept_.push_back(tr);
  }
  for (int d = 0; d < nd; ++d)
    if (det_to_track_[d] < 0) {
      kept_.push_back({next_id_, boxes[d], scores[d], 1, 0, cv::Vec4d::all(0.0), lm(d)});
      det_ids_[d] = next_id_++;
    }
  tracks_.swap(kept_);
  // Report every detection with its id, sorted by id (stable).
  order_.resize(nd);
  for (int d = 0; d < nd; ++d) order_[d] = static_cast<size_t>(d);
  // Ids are distinct, so std::sort (which, unlike stable_sort, never allocates) is enough.
  std::sort(order_.begin(), order_.end(),
            [&](size_t a, size_t b) { return det_ids_[a] < det_ids_[b]; });
  out.ids.resize(nd);
  out.boxes.resize(nd);
  out.scores.resize(nd);
  out.index.resize(nd);
  out.landmarks.resize(nd);
  for (int k = 0; k < nd; ++k) {
    const size_t d = order_[k];
    out.ids[k] = det_ids_[d];
    out.boxes[k] = boxes[d];
    out.scores[k] = scores[d];
    out.index[k] = static_cast<int>(d);
    out.landmarks[k] = lm(static_cast<int>(d));
  }
}

void Tracker::hold(Tracked& out) const {
  out.ids.clear();
  out.boxes.clear();
  out.scores.clear();
  out.index.clear();
  out.removed.clear();
  out.landmarks.clear();
  // tracks_ is in id order: survivors keep their order and new tracks are appended.
  for (const Track& t : tracks_) {
    if (t.misses != 0) continue;
    out.ids.push_back(t.id);
    out.boxes.push_back(t.box);
    out.scores.push_back(t.score);
    out.index.push_back(-1);
    out.landmarks.push_back(t.landmarks);
  }
}

void Tracker::predicted_live(std::vector<cv::Vec4d>& out) const {
  out.clear();
  // The prediction of update() with misses == 0: box + vel * 1.
  for (const Track& t : tracks_)
    if (t.misses == 0) out.push_back(t.box + t.vel * 1.0);
}

// ---------------------------------------------------------------- smoother

namespace {
constexpr double kPi = 3.14159265358979323846;
double alpha(double cutoff_hz, double dt) { return 1.0 / (1.0 + 1.0 / (2.0 * kPi * cutoff_hz * dt)); }
}  // namespace

cv::Vec3d Smoother::so3_log(const cv::Matx33d& R) {
  const double tr = R(0, 0) + R(1, 1) + R(2, 2);
  const double c = std::min(1.0, std::max(-1.0, (tr - 1.0) / 2.0));
  const double angle = std::acos(c);
  const cv::Vec3d v(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));
  if (angle < 1e-7) return 0.5 * v;
  if (angle > kPi - 1e-4) {
    // Near pi the antisymmetric part vanishes: take the axis from (R + I) / 2.
    cv::Matx33d M = (R + cv::Matx33d::eye()) * 0.5;
    int k = 0;
    for (int i = 1; i < 3; ++i)
      if (M(i, i) > M(k, k)) k = i;
    const double n = std::sqrt(std::max(M(k, k), 1e-12));
    cv::Vec3d axis(M(0, k) / n, M(1, k) / n, M(2, k) / n);
    if (axis.dot(v) < 0) axis = -axis;
    return axis * angle;
  }
  return v * (angle / (2.0 * std::sin(angle)));
}

cv::Matx33d Smoother::so3_exp(const cv::Vec3d& w) {
  const double angle = std::sqrt(w.dot(w));
  cv::Matx33d K(0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0);
  if (angle < 1e-9) return cv::Matx33d::eye() + K;
  for (double& k : K.val) k /= angle;
  return cv::Matx33d::eye() + std::sin(angle) * K + (1.0 - std::cos(angle)) * (K * K);
}

Smoother::Smoother(SmootherOptions opt) : opt_(opt) { state_.reserve(64); }

void Smoother::reset() { state_.clear(); }

cv::Matx33d Smoother::update(int track_id, const cv::Matx33d& R, double t) {
  auto it = std::find_if(state_.begin(), state_.end(),
                         [&](const State& s) { return s.id == track_id; });
  if (it == state_.end()) {
    state_.push_back({track_id, R, 0.0, t});
    return R;
  }
  State& s = *it;
  double dt = t - s.t;
  if (!(dt > 0)) dt = 1.0 / opt_.fps;
  s.t = t;
  const cv::Vec3d delta = so3_log(s.R.t() * R);
  s.w += alpha(opt_.d_cutoff, dt) * (std::sqrt(delta.dot(delta)) / dt - s.w);
  const double fc = opt_.min_cutoff + opt_.beta * s.w;
  s.R = s.R * so3_exp(alpha(fc, dt) * delta);
  return s.R;
}

void Smoother::forget(const std::vector<int>& ids) {
  state_.erase(std::remove_if(state_.begin(), state_.end(),
                              [&](const State& s) {
                                return std::find(ids.begin(), ids.end(), s.id) != ids.end();
                              }),
               state_.end());
}

}  // namespace asgpose
