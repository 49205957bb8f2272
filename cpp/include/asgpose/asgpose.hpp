// asgpose: facial head-pose estimation (ASG-LDL) for C++ programs.
//
// The C++ mirror of the Python runtime `asgapp` (docs/PIPELINE.md is the spec both follow):
//   frame -> Detector (YuNet) -> crop box -> crop -> input -> Estimator (pose ONNX)
//         -> nearest rotation -> Tracker (ids) -> optional Smoother -> FacePose
// Depends on OpenCV (core, imgproc, dnn) only; Eigen is private to the library.
#pragma once

#include <opencv2/core.hpp>

#include "asgpose/crop_constants.hpp"

#include <array>
#include <cmath>
#include <cstdint>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace asgpose {

// ---------------------------------------------------------------- errors
// Exit codes shared with the Python CLI (docs/PIPELINE.md, "Exit codes").
enum class ExitCode : int {
  kOk = 0,
  kInternal = 1,          // a bug: an exception nobody anticipated (still one line)
  kUsage = 2,             // bad command line
  kInputUnreadable = 3,   // input missing, unreadable, not a video; camera cannot be opened
  kInputCorrupt = 4,      // the video opens but its frames cannot be decoded
  kInputEmpty = 5,        // a valid container with no frame at all
  kUnsupportedUrl = 6,    // a URL scheme the runtime does not read
  kModelInvalid = 7,      // model file missing, not ONNX, wrong inputs/outputs, bad metadata
  kNoModel = 8,           // no --model and no default model shipped
  kOutputUnwritable = 9,  // an output path cannot be written, or is an input / another output
  kInterrupted = 130,     // SIGINT
  kBrokenPipe = 141,      // stdout's reader went away (`| head`): 128 + SIGPIPE, no message
  kTerminated = 143,      // SIGTERM
};

// Every error the library throws: a one-line message and the CLI exit code it maps to.
class Error : public std::runtime_error {
 public:
  Error(ExitCode code, const std::string& msg) : std::runtime_error(msg), code_(code) {}
  ExitCode code() const noexcept { return code_; }

 private:
  ExitCode code_;
};

// ---------------------------------------------------------------- geometry
// Same conventions as asgpose/geometry.py: R = Rz(roll) Ry(yaw) Rx(pitch), angles in radians,
// (pitch, yaw, roll) order, matrices row-major cv::Matx33d.
namespace geometry {
cv::Matx33d euler_to_matrix(const cv::Vec3d& pitch_yaw_roll);
// Inverse with yaw in [-pi/2, pi/2]; at gimbal lock roll = 0 and the in-plane angle goes to pitch.
cv::Vec3d matrix_to_euler(const cv::Matx33d& R);
cv::Matx33d euler_deg_to_matrix(const cv::Vec3d& pitch_yaw_roll_deg);
cv::Vec3d matrix_to_euler_deg(const cv::Matx33d& R);
// Closest proper rotation (SVD with the determinant correction: det = +1).
cv::Matx33d nearest_rotation(const cv::Matx33d& M);
// Q = D R^T D with D = diag(1, -1, -1): the head's axes in the OpenCV camera frame.
cv::Matx33d to_camera_orientation(const cv::Matx33d& R);
// Mean column norm of the raw expected-vector matrix: the model's confidence.
double confidence(const cv::Matx33d& M);
// The pose seen in the horizontally mirrored image: F M F, F = diag(-1, 1, 1).
cv::Matx33d mirror_x(const cv::Matx33d& M);
// Test-time flip averaging of raw matrices: (M + F M_mirrored F) / 2, before nearest_rotation.
cv::Matx33d flip_average(const cv::Matx33d& M, const cv::Matx33d& M_mirrored);
// How far image points u (K, 2) are from any scaled orthographic view s A X + c of the rigid
// template X (K, 3): the RMS of the least-squares fit's residual over its scale (A = U V^T and
// s = the mean singular value of the fitted 2 x 3 map). 0 for an exact view
// (asgpose/geometry.py points_residual, the same expressions).
double points_residual(const std::vector<cv::Vec2d>& u, const std::vector<cv::Vec3d>& X);
}  // namespace geometry

// ---------------------------------------------------------------- crop / preprocessing
namespace crop {
// kDetectionScale, kDetectionShiftX/Y: asgpose/crop.py's DETECTION_SCALE, DETECTION_SHIFT
// (generated at configure time, see crop_constants.hpp).
// Boxes are (x0, y0, x1, y1) in full-image pixels.
cv::Vec4d square_box(const cv::Vec4d& box, double scale, double shift_x, double shift_y);
cv::Vec4d crop_box_from_detection(const cv::Vec4d& box, double scale = kDetectionScale,
                                  double shift_x = kDetectionShiftX,
                                  double shift_y = kDetectionShiftY);
// (2, 3) affine mapping the box onto a size x size image (aspect not kept).
cv::Matx23d crop_affine(const cv::Vec4d& box, int size);
// How the crop is resampled. kFloat (default): bilinear with float32 coordinates and weights,
// the algorithm of OpenCV >= 4.11's warpAffine that the Python runtime (pip OpenCV) runs;
// kWarpAffine: the linked OpenCV's own warpAffine (4.6 on Debian: 5-bit fixed point, which
// differs by up to 2 grey levels on ~3% of pixels).
enum class CropMethod { kFloat, kWarpAffine };
// Bilinear, black border; writes into `out` (reused when already size x size).
void crop(const cv::Mat& image, const cv::Vec4d& box, int size, cv::Mat& out,
          CropMethod method = CropMethod::kFloat);
}  // namespace crop

// Accepted crop sides S (asgpose.input_size or the declared input), as app/estimator.py.
constexpr int kMinInputSize = 16, kMaxInputSize = 4096;

// What the pose network expects; read from the ONNX metadata_props (asgpose.* keys).
struct Preprocessing {
  int input_size = 224;
  bool rgb = true;                                // asgpose.color_order == "rgb"
  std::array<float, 3> mean{0.485f, 0.456f, 0.406f};  // RGB order, applied to pixel*scale
  std::array<float, 3> std{0.229f, 0.224f, 0.225f};
  float scale = 1.0f / 255.0f;
  bool flip_average = false;   // asgpose.flip_average: the model's default for flip averaging
  bool from_metadata = false;  // false: defaults (the file had no asgpose.* keys)
};

// (S, S, 3) uint8 BGR crop -> (1, 3, S, S) float32 blob, same float ops as preprocess.to_input.
void to_input(const cv::Mat& crop_bgr, const Preprocessing& pp, cv::Mat& blob);

// metadata_props of an ONNX file, read straight from its protobuf encoding (cv::dnn 4.6 does not
// expose them). Throws Error(kModel) when the file is not a readable ONNX model.
std::map<std::string, std::string> read_onnx_metadata(const std::string& path);
// Declared shape of the graph input `name` (-1 for a symbolic dim); empty when not found.
std::vector<int64_t> read_onnx_input_shape(const std::string& path, const std::string& name);
Preprocessing preprocessing_from_metadata(const std::map<std::string, std::string>& meta);

// The reference distributions of a model's confidence (asgpose.confidence_quantiles, a JSON
// object; app/estimator.py ConfidenceQuantiles): quantiles of 1 - the mean column norm and of
// the predicted |yaw| (degrees) on its synthetic validation split, each nondecreasing, at the
// probabilities i / (K - 1). Empty tables: the file has none (the confidence stays the mean
// column norm).
struct ConfidenceQuantiles {
  std::vector<double> one_minus_norm;
  std::vector<double> abs_yaw;
  // Optional third table: the points' residual from the template (a model with a points head,
  // asgexport.points); empty: the confidence has the two scores above.
  std::vector<double> points_residual;
  bool present() const { return !one_minus_norm.empty(); }
  bool has_points() const { return !points_residual.empty(); }
};
// asgpose.confidence_quantiles parsed and checked (absent or empty: no tables); throws
// Error(kModelInvalid) when it is not JSON, or a table is not >= 2 finite nondecreasing numbers.
ConfidenceQuantiles confidence_quantiles_from_metadata(
    const std::map<std::string, std::string>& meta);
// The CDF a quantile table describes, at x: linear between its points, 0 below and 1 above
// (clamped), the middle of the probabilities on a run of equal values, NaN for NaN
// (app/estimator.py empirical_cdf, the same expressions). `table`: >= 2 nondecreasing values,
// as confidence_quantiles_from_metadata checks.
double empirical_cdf(double x, const std::vector<double>& table);
// Confidence in [0, 1] of the raw (flip-averaged) matrix and its predicted yaw (degrees):
// 1 - (F_norm(1 - norm) + F_yaw(|yaw|)) / 2 with the tables; with a points_residual table,
// 1 - (F_norm + F_yaw + F_res(points_residual)) / 3 (the residual is then required: NaN in,
// NaN out); without tables, the mean column norm (app/estimator.py confidence_of).
double confidence_of(const cv::Matx33d& raw, double yaw_deg, const ConfidenceQuantiles& q,
                     double points_residual = std::nan(""));
// asgpose.points_template: the rigid face (K >= 4 points, not in one plane) the points head's
// output is scored against; empty when absent. Throws Error(kModelInvalid) when malformed
// (app/estimator.py points_template_from_metadata).
std::vector<cv::Vec3d> points_template_from_metadata(
    const std::map<std::string, std::string>& meta);

// ---------------------------------------------------------------- detector
// YuNet's five points in frame pixels, in its order: the subject's right eye (on the image's
// left), left eye, nose tip, right and left mouth corners (app/sinks.py LANDMARK_NAMES).
// Doubles, computed as app/detector.py does, so that both clients print the same digits.
using Landmarks = std::array<cv::Point2d, 5>;

struct Detection {
  cv::Vec4d box;          // (x0, y0, x1, y1), full-frame pixels
  float score = 0.f;
  Landmarks landmarks;
};

// Same defaults as app/detector.py.
struct DetectorOptions {
  float score_threshold = 0.6f;  // score = sqrt(cls * obj) kept when >= this
  double nms_iou = 0.3;          // a box is dropped when its IoU with a kept one is above this
  double min_face = 16.0;        // boxes whose shorter side (frame pixels) is below are dropped
  int det_size = 640;            // long side of the detector input; frames are never enlarged
};

// YuNet 2023mar through cv::dnn::readNetFromONNX and our own decode of its 12 outputs.
class Detector {
 public:
  explicit Detector(const std::string& onnx_path, DetectorOptions opt = {});
  ~Detector();
  Detector(const Detector&) = delete;
  Detector& operator=(const Detector&) = delete;
  // Detections sorted by descending score (after NMS).
  void detect(const cv::Mat& frame_bgr, std::vector<Detection>& out);
  // The faces inside `region` (x0, y0, x1, y1, square, frame pixels; it may reach past the
  // frame, which reads as black), resampled onto size x size (a multiple of 32) by
  // crop::crop, in frame pixels (app/detector.py YuNet.detect_region). A second cv::dnn net,
  // loaded on the first call, runs the regions.
  void detect_region(const cv::Mat& frame_bgr, const cv::Vec4d& region, int size,
                     std::vector<Detection>& out);
  const DetectorOptions& options() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// ---------------------------------------------------------------- pose estimator
struct EstimatorOptions {
  int backend = -1;  // cv::dnn::Backend; -1: library default (OpenCV's own CPU backend)
  int target = -1;   // cv::dnn::Target; -1: CPU
  int input_size_override = 0;  // > 0: ignore asgpose.input_size
  // Also run the mirrored crop and average (geometry::flip_average): ~2x the pose time.
  // -1: the model's asgpose.flip_average (off when absent); 0: off; 1: on.
  int flip_average = -1;
  // The crop and its mirror in one batch of 2 (one forward). It is used only when a check at
  // load time finds that this model gives the same outputs in a batch of 2 as in two runs
  // of 1 (Debian's cv::dnn misshapes some graphs at batch > 1); false: always two runs.
  bool flip_batch = true;
};

struct PoseOutput {
  cv::Matx33d raw;       // "matrix" output: columns = expected left, down, front vectors
  cv::Matx33d R;         // nearest rotation
  cv::Vec3d pyr_deg;     // (pitch, yaw, roll), degrees
  double confidence = 0;  // confidence_of(raw, yaw, the model's confidence_quantiles())
  // The points' residual (geometry::points_residual, crop and mirror averaged under flip
  // averaging); NaN for a model without a points head.
  double points_residual = std::nan("");
};

class Estimator {
 public:
  explicit Estimator(const std::string& onnx_path, EstimatorOptions opt = {});
  ~Estimator();
  Estimator(const Estimator&) = delete;
  Estimator& operator=(const Estimator&) = delete;
  const Preprocessing& preprocessing() const;
  // The model's asgpose.confidence_quantiles (empty: none, the mean column norm).
  const ConfidenceQuantiles& confidence_quantiles() const;
  // The model's asgpose.points_template (empty: no points head in use).
  const std::vector<cv::Vec3d>& points_template() const;
  // Crop `crop_box` out of the frame and run the network on it.
  void estimate(const cv::Mat& frame_bgr, const cv::Vec4d& crop_box, PoseOutput& out);
  // Run the network on an already cropped (S, S, 3) BGR image.
  void estimate_crop(const cv::Mat& crop_bgr, PoseOutput& out);
  // Whether flip averaging runs the crop and its mirror in one batch of 2 (flip_batch and
  // the load-time check passed).
  bool flip_batched() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// ---------------------------------------------------------------- tracker / smoother
// app/tracker.py IoUTracker (docs/PIPELINE.md §5): greedy IoU matching of detections to the
// tracks' constant-velocity predictions; ids 1, 2, ... never reused.
struct TrackerOptions {
  double iou_min = 0.3;   // a pair matches when IoU >= this
  int max_misses = 15;    // detection frames a confirmed track survives unseen
  int min_hits = 3;       // fewer hits: tentative, removed by its first miss
  double vel_keep = 0.5;  // weight of the previous velocity in its exponential average
};

// Faces of one frame, sorted by id ascending.
struct Tracked {
  std::vector<int> ids;
  std::vector<cv::Vec4d> boxes;
  std::vector<float> scores;
  std::vector<int> index;    // detection each came from (-1 when held)
  std::vector<int> removed;  // ids removed by this update
  std::vector<Landmarks> landmarks;  // the detection's (NaN when none was given)
};

class Tracker {
 public:
  explicit Tracker(TrackerOptions opt = {});
  // One detection frame: `boxes`/`scores` best first (the detector's order).
  void update(const std::vector<cv::Vec4d>& boxes, const std::vector<float>& scores,
              Tracked& out);
  // The same with each detection's landmarks (kept per track for the held frames).
  void update(const std::vector<cv::Vec4d>& boxes, const std::vector<float>& scores,
              const std::vector<Landmarks>& landmarks, Tracked& out);
  // A frame without detection (--every N): tracks matched on the last detection frame.
  void hold(Tracked& out) const;
  // Predicted boxes (box + vel) of the tracks matched on the last detection frame, in track
  // order: where ROI detection looks for them (app/tracker.py predicted_live).
  void predicted_live(std::vector<cv::Vec4d>& out) const;
  void reset();

 private:
  struct Track {
    int id;
    cv::Vec4d box;
    float score;
    int hits, misses;
    cv::Vec4d vel;  // box change per detection frame
    Landmarks landmarks;
  };
  TrackerOptions opt_;
  std::vector<Track> tracks_, kept_;
  int next_id_ = 1;
  // scratch buffers reused between frames
  struct Pair {
    double iou;
    int track, det;
  };
  std::vector<Pair> pairs_;
  std::vector<int> det_to_track_, det_ids_;
  std::vector<char> track_matched_;
  std::vector<size_t> order_;
};

// app/smoothing.py: One-Euro filter per track on the tangent space of SO(3).
struct SmootherOptions {
  double min_cutoff = 1.0;  // Hz
  double beta = 0.5;
  double d_cutoff = 1.0;  // Hz
  double fps = 30.0;      // dt used when timestamps do not increase
};

class Smoother {
 public:
  explicit Smoother(SmootherOptions opt = {});
  cv::Matx33d update(int track_id, const cv::Matx33d& R, double t);
  void forget(const std::vector<int>& ids);
  void reset();
  // so(3) maps (public for tests): rotation vector <-> rotation.
  static cv::Vec3d so3_log(const cv::Matx33d& R);
  static cv::Matx33d so3_exp(const cv::Vec3d& w);

 private:
  struct State {
    int id;
    cv::Matx33d R;
    double w, t;
  };
  SmootherOptions opt_;
  std::vector<State> state_;  // flat and reserved: a new face reuses freed slots
};

// ---------------------------------------------------------------- head position
// app/camera.py: the head's 3-D position from its detector box, with a pinhole camera and an
// assumed adult face (docs/PIPELINE.md §4). An estimate: one camera cannot measure distance.
namespace camera {
constexpr double kFaceHeightM = 0.19;   // YuNet box height of an adult face, metres
constexpr double kDefaultFovDeg = 60.0;  // horizontal field of view when no focal is given
// Focal length in pixels of a `width`-pixel image with horizontal field of view `fov_deg`.
double focal_from_fov(int width, double fov_deg = kDefaultFovDeg);
// (x0, y0, x1, y1) box -> (x, y, z) metres in the OpenCV camera frame (x right, y down,
// z forward); principal point at the image centre.
cv::Vec3d head_position(const cv::Vec4d& box, int width, int height, double focal_px);
}  // namespace camera

// ---------------------------------------------------------------- pipeline
struct FacePose {
  int face_id = -1;
  cv::Vec4d box;          // detector box (x0, y0, x1, y1)
  float det_score = 0.f;
  double yaw = 0, pitch = 0, roll = 0;  // degrees
  cv::Matx33d R;          // pose matrix (smoothed when smoothing is on)
  double confidence = 0;
  Landmarks landmarks;    // the detector's five points (the last detection's on held frames)
  cv::Vec3d position;     // head position estimate, metres, camera frame (camera::head_position)
};

// Detection on a budget (docs/PIPELINE.md §2; app/roi.py RoiSettings): between full-frame
// detections, each tracked face is found again by the detector on a size x size region
// around it. Off by default in the library (as app/api.py); asgpose-cli turns it on (as asgapp).
struct RoiOptions {
  bool enabled = false;
  int size = 160;          // detector input side for one region, a multiple of 32
  double scale = 2.0;      // region side / the tracked box's long side
  int full_every = 10;     // a full-frame detection at least every this many frames
  double min_score = 0.7;  // a face found again below this (or lost): a full-frame detection
  int max_tracks = 1;      // regions only while at most this many faces are tracked
  int crowd_hold = 300;    // and not within this many frames of a full detection that found more
};

// The region around a track's predicted box (app/roi.py region_box): side scale x the box's
// long side rounded up to a multiple of size / 32, corner on whole pixels. On that grid
// crop::crop samples frame pixels u * k / 32 + x0, exact in float32, so both runtimes give
// the region the same pixels.
cv::Vec4d roi_region(const cv::Vec4d& predicted, double scale, int size);

// Throws Error(kUsage) for a value out of range: size a multiple of 32 in 32..2048, scale in
// 1..16, full_every >= 1, min_score in 0..1, max_tracks >= 1, crowd_hold >= 0 (app/roi.py
// RoiSettings.check).
void check_roi_options(const RoiOptions& roi);

struct PipelineOptions {
  std::string detector_model;
  std::string pose_model;
  int max_faces = 0;     // 0: no limit; otherwise the K highest-scoring detections
  int detect_every = 1;  // detect on every N-th frame; the others reuse the tracks' boxes
  bool smooth = false;
  double fps = 30.0;     // time of frame i when process() is given no time: i / fps
  double focal_px = 0;   // camera focal length in pixels; <= 0: from fov_deg and frame width
  double fov_deg = camera::kDefaultFovDeg;
  DetectorOptions detector;
  RoiOptions roi;
  EstimatorOptions estimator;
  TrackerOptions tracker;
  SmootherOptions smoother;
};

// Per-stage wall times of the last process() call, milliseconds.
struct StageTimes {
  double detect_ms = 0, track_ms = 0, crop_ms = 0, pose_ms = 0, smooth_ms = 0;
  bool detected = false;  // false on the frames --every N skips
  bool roi = false;       // detected in regions around the tracked faces (RoiOptions)
};

class Pipeline {
 public:
  explicit Pipeline(const PipelineOptions& opt);
  ~Pipeline();
  Pipeline(const Pipeline&) = delete;
  Pipeline& operator=(const Pipeline&) = delete;
  // Frame in, poses out (sorted by face_id). Our code allocates nothing per frame in steady
  // state (up to 64 faces): the detector blob, crops, network inputs, tracker and smoother
  // state and `out` are reused. cv::dnn::Net::forward() itself still makes ~1000 small
  // allocations per YuNet run and ~70 per pose run (OpenCV 4.6; tests/alloc_probe.cpp).
  // Frame i (counted from construction or reset()) has time i / fps.
  void process(const cv::Mat& frame_bgr, std::vector<FacePose>& out);
  // The same with the frame's time in seconds (used by the smoother).
  void process(const cv::Mat& frame_bgr, double time_s, std::vector<FacePose>& out);
  // process() in two halves (app/pipeline.py _detect_track / _finish), so that detection
  // and tracking can run one frame ahead in another thread: detect_track uses only the
  // detector and the tracker (and sets times' detect_ms, track_ms, detected, roi), estimate
  // only the estimator and the smoother (times' crop_ms, pose_ms, smooth_ms). Call both for
  // every frame, each in frame order; process() is detect_track then estimate.
  void detect_track(const cv::Mat& frame_bgr, Tracked& out, StageTimes& times);
  void estimate(const cv::Mat& frame_bgr, const Tracked& tracked, double time_s,
                std::vector<FacePose>& out, StageTimes& times);
  const StageTimes& last_times() const;
  const Preprocessing& preprocessing() const;
  void reset();  // forget tracks (a new video)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

const char* version();

}  // namespace asgpose
