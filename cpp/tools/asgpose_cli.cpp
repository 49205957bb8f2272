// asgpose-cli: the C++ twin of `asgapp video` (same CSV, same exit codes; docs/PIPELINE.md).
//
//   asgpose-cli video IN --out poses.csv [--annotate OUT.mp4] [--model PATH] [--detector PATH]
//                        [--max-faces K] [--smooth] [--every N] [--det-size N] [--threads N]
//                        [--[no-]flip-average] [--focal-px F] [--fov DEG] [--times FILE]
//                        [--[no-]roi-detection] [--roi-size PX] [--roi-scale X]
//                        [--roi-full-every N] [--roi-min-score S] [--roi-max-tracks N]
//                        [--roi-crowd-hold N]
#include <opencv2/core/utils/logger.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <fcntl.h>
#include <pthread.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <climits>
#include <csignal>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <condition_variable>
#include <cstring>
#include <exception>
#include <functional>
#include <iostream>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "asgpose/asgpose.hpp"

namespace {

using asgpose::Error;
using asgpose::ExitCode;

// ---- the schema and formatting of app's CSV sink (docs/PIPELINE.md, "CSV"), version 2
constexpr const char* kHeader =
    "frame,time_s,face_id,x,y,w,h,det_score,yaw,pitch,roll,"
    "r00,r01,r02,r10,r11,r12,r20,r21,r22,confidence,"
    "reye_x,reye_y,leye_x,leye_y,nose_x,nose_y,rmouth_x,rmouth_y,lmouth_x,lmouth_y,"
    "pos_x,pos_y,pos_z";
// Fields after frame and time_s: the empty row of a frame without faces.
constexpr int kPoseFields = 32;

// Python's f"{v:.{n}f}" for finite v (printf rounds the exact binary value the same way).
void put_fixed(std::string& line, double v, int decimals) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.*f", decimals, v);
  line += buf;
}

// app/sinks.py format_rows: time_s %.4f, x y w h %.2f, det_score %.4f, angles %.3f,
// r %.6f, confidence %.4f, landmarks %.2f, position %.4f.
struct CsvFormat {
  int time = 4, box = 2, score = 4, angle = 3, matrix = 6, confidence = 4, landmark = 2,
      position = 4;
};

void append_row(std::string& line, int frame, double t, const asgpose::FacePose* p,
                const CsvFormat& f) {
  line.clear();
  line += std::to_string(frame);
  line += ',';
  put_fixed(line, t, f.time);
  if (!p) {
    line += std::string(kPoseFields, ',');
    line += '\n';
    return;
  }
  line += ',';
  line += std::to_string(p->face_id);
  const double box[4] = {p->box[0], p->box[1], p->box[2] - p->box[0], p->box[3] - p->box[1]};
  for (double v : box) {
    line += ',';
    put_fixed(line, v, f.box);
  }
  line += ',';
  put_fixed(line, p->det_score, f.score);
  for (double v : {p->yaw, p->pitch, p->roll}) {
    line += ',';
    put_fixed(line, v, f.angle);
  }
  for (int i = 0; i < 9; ++i) {
    line += ',';
    put_fixed(line, p->R.val[i], f.matrix);
  }
  line += ',';
  put_fixed(line, p->confidence, f.confidence);
  for (const cv::Point2d& q : p->landmarks) {
    line += ',';
    put_fixed(line, q.x, f.landmark);
    line += ',';
    put_fixed(line, q.y, f.landmark);
  }
  for (int i = 0; i < 3; ++i) {
    line += ',';
    put_fixed(line, p->position[i], f.position);
  }
  line += '\n';
}

// ---- command line
struct Args {
  std::string input, out, annotate, model, detector, times;
  int max_faces = 0, every = 1, det_size = 640, threads = -1;
  double focal_px = 0, fov = asgpose::camera::kDefaultFovDeg;
  bool smooth = false, quiet = false;
  int flip_average = -1;  // -1: the model's default (EstimatorOptions::flip_average)
  asgpose::RoiOptions roi = cli_roi();  // --roi-*: detection on a budget (on, as asgapp)

  static asgpose::RoiOptions cli_roi() {
    asgpose::RoiOptions r;
    r.enabled = true;
    return r;
  }
};

[[noreturn]] void usage_error(const std::string& msg) { throw Error(ExitCode::kUsage, msg); }

const char* kUsage =
    "usage: asgpose-cli video IN [--out poses.csv] [--annotate OUT.mp4] [--model PATH]\n"
    "                    [--detector PATH] [--max-faces K] [--smooth] [--every N]\n"
    "                    [--det-size N] [--threads N] [--[no-]flip-average] [--times FILE]\n"
    "                    [--focal-px F] [--fov DEG] [--[no-]roi-detection] [--roi-size PX]\n"
    "                    [--roi-scale X] [--roi-full-every N] [--roi-min-score S]\n"
    "                    [--roi-max-tracks N] [--roi-crowd-hold N] [--quiet]\n";

int to_int(const std::string& opt, const std::string& v, int lo) {
  char* end = nullptr;
  errno = 0;
  const long x = std::strtol(v.c_str(), &end, 10);
  if (v.empty() || *end || errno || x < lo || x > 1000000)
    usage_error("invalid value for " + opt + ": '" + v + "' (an integer >= " +
                std::to_string(lo) + ")");
  return static_cast<int>(x);
}

// A number in [lo, hi] (typer's FloatRange for --focal-px and --fov).
double to_double(const std::string& opt, const std::string& v, double lo, double hi) {
  char* end = nullptr;
  errno = 0;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end || errno || !std::isfinite(x) || x < lo || x > hi)
    usage_error("invalid value for " + opt + ": '" + v + "' (a number in " + std::to_string(lo) +
                ".." + std::to_string(hi) + ")");
  return x;
}

Args parse(int argc, char** argv) {
  Args a;
  std::vector<std::string> pos;
  for (int i = 1; i < argc; ++i) {
    const std::string s = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) usage_error("option " + s + " needs a value");
      return argv[++i];
    };
    if (s == "--out" || s == "-o") a.out = value();
    else if (s == "--annotate") a.annotate = value();
    else if (s == "--model") a.model = value();
    else if (s == "--detector") a.detector = value();
    else if (s == "--times") a.times = value();
    else if (s == "--max-faces") a.max_faces = to_int(s, value(), 0);
    else if (s == "--every") a.every = to_int(s, value(), 1);
    else if (s == "--det-size") a.det_size = to_int(s, value(), 32);
    else if (s == "--threads") a.threads = to_int(s, value(), 0);
    else if (s == "--focal-px") a.focal_px = to_double(s, value(), 1e-6, 1e12);
    else if (s == "--fov") a.fov = to_double(s, value(), 1.0, 179.0);
    else if (s == "--smooth") a.smooth = true;
    else if (s == "--flip-average") a.flip_average = 1;
    else if (s == "--no-flip-average") a.flip_average = 0;
    else if (s == "--roi-detection") a.roi.enabled = true;
    else if (s == "--no-roi-detection") a.roi.enabled = false;
    // typer's ranges in app/cli.py; the multiple of 32 is the library's check (exit 2 too).
    else if (s == "--roi-size") a.roi.size = to_int(s, value(), 32);
    else if (s == "--roi-scale") a.roi.scale = to_double(s, value(), 1.0, 16.0);
    else if (s == "--roi-full-every") a.roi.full_every = to_int(s, value(), 1);
    else if (s == "--roi-min-score") a.roi.min_score = to_double(s, value(), 0.0, 1.0);
    else if (s == "--roi-max-tracks") a.roi.max_tracks = to_int(s, value(), 1);
    else if (s == "--roi-crowd-hold") a.roi.crowd_hold = to_int(s, value(), 0);
    else if (s == "--quiet" || s == "-q") a.quiet = true;
    else if (s == "--help" || s == "-h") {
      std::cout << kUsage;
      std::exit(0);
    } else if (s.size() > 1 && s[0] == '-') usage_error("no such option: " + s);
    else pos.push_back(s);
  }
  if (pos.size() == 1 && pos[0] == "config") {
    a.input.clear();
    a.out = "config";
    return a;
  }
  asgpose::check_roi_options(a.roi);  // before any file is looked at, as app/cli.py does
  if (pos.empty() || pos[0] != "video") usage_error("expected the command 'video' (or 'config')");
  if (pos.size() != 2) usage_error("'video' takes exactly one input (got " +
                                   std::to_string(pos.size() - 1) + ")");
  a.input = pos[1];
  return a;
}

bool file_exists(const std::string& p) {
  struct stat st{};
  return ::stat(p.c_str(), &st) == 0 && S_ISREG(st.st_mode);
}

std::string exe_dir() {
  char buf[4096];
  const ssize_t n = ::readlink("/proc/self/exe", buf, sizeof(buf) - 1);
  if (n <= 0) return ".";
  std::string p(buf, static_cast<size_t>(n));
  return p.substr(0, p.find_last_of('/'));
}

// First existing candidate: installed share/asgpose, then the source tree's app/models.
std::string find_data(const std::string& file, const std::string& build_path,
                      const std::string& install_path) {
  const std::string dir = exe_dir();
  for (const std::string& c : {dir + "/../share/asgpose/" + file, install_path, build_path,
                               dir + "/../../app/models/" + file}) {
    if (!c.empty() && file_exists(c)) return c;
  }
  return {};
}

// ---- input checks that mirror app/sources.py
constexpr const char* kLiveSchemes[] = {"rtsp", "rtsps", "rtmp", "udp", "tcp",
                                        "srt",  "http",  "https"};

std::string url_scheme(const std::string& s) {
  const auto k = s.find("://");
  if (k == std::string::npos) return {};
  std::string scheme = s.substr(0, k);
  for (char& c : scheme) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  for (char c : scheme)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '+' || c == '-' || c == '.'))
      return {};
  return scheme;
}

constexpr const char* kVideoExtensions[] = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v",
                                            ".mpg", ".mpeg", ".wmv", ".flv", ".ts", ".mts",
                                            ".m2ts", ".3gp", ".ogv"};

constexpr const char* kImageExtensions[] = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff",
                                            ".webp", ".pgm", ".ppm"};

std::string lower_ext(const std::string& name) {
  const auto k = name.find_last_of('.');
  if (k == std::string::npos || k == 0) return {};
  std::string e = name.substr(k);
  for (char& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

// app/sources.py frame_time: the container's timestamp of a decoded frame (POS_MSEC after the
// read), unless it is missing or does not increase (OpenCV 4.6 reports 0 for the frames the
// decoder hands out after the last packet): then the previous time + step, the interval
// between the two frames before (1 / fps until there are two).
double frame_time(double pos_msec, int i, double previous, double step) {
  const double t = pos_msec / 1000.0;
  if (std::isfinite(t) && t >= 0 && (i == 0 || t > previous)) return t;
  return i == 0 ? 0.0 : previous + step;
}

// app/sources.py VideoFile / VideoFolder / LiveCapture (without the live frame dropping):
// frame = decode index continued across the files of a folder, time_s = its offset + the
// frame's container time (frame_time).
struct Source {
  cv::VideoCapture cap;
  double fps = 30.0;        // of the first file: what the smoother and the writer use
  bool live = false;
  std::string path;         // the file being read
  std::vector<std::string> files;
  size_t next_file = 0;
  double file_fps = 30.0;
  int header_frames = 0, frames_read = 0, first_index = 0;
  double time_offset = 0;
  double last_time = 0;  // the last frame's time from its file's start (valid when frames_read)
  double last_step = 1.0 / 30;  // the interval before it (1 / fps until two frames were read)
  int total = 0;
  bool image = false;  // a still image: one frame at time 0 (app/sources.py ImageFiles)

  // app/sources.py input_files: the local files read (outputs must not replace them).
  std::vector<std::string> input_files() const {
    if (!files.empty()) return files;
    if (live || path.empty() || !url_scheme(path).empty()) return {};
    return {path};
  }

  void check_complete() const {
    const int n = frames_read, h = header_frames;
    if (n == 0) {
      if (h > 0)
        throw Error(ExitCode::kInputCorrupt, "corrupt video: no frame decodes (header says " +
                                                 std::to_string(h) + "): " + path);
      throw Error(ExitCode::kInputEmpty, "video has zero frames: " + path);
    }
    if (h > 0 && n < h - std::max(3.0, 0.05 * h))
      throw Error(ExitCode::kInputCorrupt, "corrupt or truncated video: decoded " +
                                               std::to_string(n) + " of " + std::to_string(h) +
                                               " frames: " + path);
  }

  void open_file(const std::string& p) {
    struct stat st{};
    if (::stat(p.c_str(), &st) != 0) throw Error(ExitCode::kInputUnreadable, "input not found: " + p);
    if (S_ISDIR(st.st_mode)) throw Error(ExitCode::kInputUnreadable, "not a video file: " + p);
    if (::access(p.c_str(), R_OK) != 0)
      throw Error(ExitCode::kInputUnreadable, "input not readable: " + p);
    if (st.st_size == 0) throw Error(ExitCode::kInputUnreadable, "not a video (empty file): " + p);
    bool ok = false;
    try {
      // FFmpeg only, like pip OpenCV: Debian's build would fall back to GStreamer, which
      // decodes differently and prints its own warnings.
      ok = cap.open(p, cv::CAP_FFMPEG);
    } catch (const cv::Exception&) {
      ok = false;
    }
    if (!ok)
      throw Error(ExitCode::kInputUnreadable,
                  "not a readable video (cannot open or corrupt header): " + p);
    const double f = cap.get(cv::CAP_PROP_FPS);
    file_fps = std::isfinite(f) && f > 0 && f < 1000 ? f : 30.0;
    const double count = cap.get(cv::CAP_PROP_FRAME_COUNT);
    header_frames = std::isfinite(count) && count > 0 ? static_cast<int>(count) : 0;
    frames_read = 0;
    last_time = 0;
    last_step = 1.0 / file_fps;
    path = p;
  }

  // Next frame; false at the end of the source. Throws for a corrupt or truncated file.
  bool read(cv::Mat& frame, int& index, double& t, double elapsed_s) {
    if (image) {
      if (total > 0) return false;
      frame = cv::imread(path, cv::IMREAD_COLOR);
      if (frame.empty()) throw Error(ExitCode::kInputUnreadable, "not a readable image: " + path);
      index = 0;
      t = 0.0;
      ++total;
      return true;
    }
    while (true) {
      bool ok = false;
      try {
        ok = cap.read(frame) && !frame.empty();
      } catch (const cv::Exception&) {
        ok = false;
      }
      if (ok) {
        const int i = frames_read++;
        index = live ? total : first_index + i;
        if (live) {
          t = elapsed_s;
        } else {
          const double ft = frame_time(cap.get(cv::CAP_PROP_POS_MSEC), i, last_time, last_step);
          if (i > 0) last_step = ft - last_time;
          last_time = ft;
          t = time_offset + last_time;
        }
        ++total;
        return true;
      }
      if (live) {
        if (total == 0) throw Error(ExitCode::kInputEmpty, "no frame from " + path);
        return false;
      }
      check_complete();
      if (next_file >= files.size()) return false;
      first_index += frames_read;
      // app/sources.py VideoFile.end_time: one frame after the file's last.
      time_offset += last_time + last_step;
      open_file(files[next_file++]);
    }
  }
};

void open_source(const std::string& spec, Source& src) {
  std::string path = spec;
  const std::string scheme = url_scheme(spec);
  if (!scheme.empty()) {
    if (scheme == "file") {
      path = spec.substr(7);
    } else {
      if (std::find(std::begin(kLiveSchemes), std::end(kLiveSchemes), scheme) ==
          std::end(kLiveSchemes))
        throw Error(ExitCode::kUnsupportedUrl,
                    "unsupported URL scheme '" + scheme +
                        "://' (supported: rtsp://, rtsps://, rtmp://, udp://, tcp://, srt://, "
                        "http://, https://, file://)");
      if (!src.cap.open(spec, cv::CAP_FFMPEG))
        throw Error(ExitCode::kInputUnreadable, "cannot open " + spec);
      src.path = spec;
      // A video file served over HTTP is read like a file (every frame, checked at the end).
      src.live = !((scheme == "http" || scheme == "https") &&
                   std::find(std::begin(kVideoExtensions), std::end(kVideoExtensions),
                             lower_ext(spec.substr(0, spec.find('?')))) !=
                       std::end(kVideoExtensions));
      const double fps = src.cap.get(cv::CAP_PROP_FPS);
      src.fps = src.file_fps = std::isfinite(fps) && fps > 0 && fps < 1000 ? fps : 30.0;
      src.last_step = 1.0 / src.file_fps;
      const double count = src.cap.get(cv::CAP_PROP_FRAME_COUNT);
      src.header_frames = std::isfinite(count) && count > 0 ? static_cast<int>(count) : 0;
      return;
    }
  }
  struct stat st{};
  if (::stat(path.c_str(), &st) != 0)
    throw Error(ExitCode::kInputUnreadable, "input not found: " + path);
  if (S_ISDIR(st.st_mode)) {
    // A folder of recordings: its video files in name order, one stream. Listing it needs
    // search permission too (app/sources.py _check_file).
    if (::access(path.c_str(), R_OK | X_OK) != 0)
      throw Error(ExitCode::kInputUnreadable, "input not readable: " + path);
    cv::glob(path + "/*", src.files, false);
    std::vector<std::string> videos;
    for (const auto& f : src.files) {
      struct stat fs{};
      const std::string name = f.substr(f.find_last_of('/') + 1);
      if (::stat(f.c_str(), &fs) == 0 && S_ISREG(fs.st_mode) &&
          std::find(std::begin(kVideoExtensions), std::end(kVideoExtensions), lower_ext(name)) !=
              std::end(kVideoExtensions))
        videos.push_back(f);
    }
    std::sort(videos.begin(), videos.end());
    if (videos.empty()) throw Error(ExitCode::kInputUnreadable, "no video files in folder: " + path);
    src.files = videos;
    src.open_file(src.files[0]);
    src.next_file = 1;
  } else if (std::find(std::begin(kImageExtensions), std::end(kImageExtensions),
                       lower_ext(path.substr(path.find_last_of('/') + 1))) !=
             std::end(kImageExtensions)) {
    if (::access(path.c_str(), R_OK) != 0)
      throw Error(ExitCode::kInputUnreadable, "input not readable: " + path);
    src.image = true;
    src.path = path;
    src.file_fps = 1.0;
  } else {
    src.open_file(path);
  }
  src.fps = src.file_fps;
}

// Grey and BGRA frames to BGR (docs/PIPELINE.md §1), in place.
void to_bgr(cv::Mat& frame) {
  if (frame.channels() == 1) cv::cvtColor(frame, frame, cv::COLOR_GRAY2BGR);
  else if (frame.channels() == 4) cv::cvtColor(frame, frame, cv::COLOR_BGRA2BGR);
}

// app/sources.py open_source: which sources decode ahead (Prefetch). Video files, folders and
// HTTP video files; a live source is read in the loop (its time is the capture time, and
// asgapp's LiveCapture has a thread of its own), a still image is one frame.
bool prefetched(const Source& src) { return !src.live && !src.image; }

// app/sources.py Prefetch (app/prefetch.py iter_ahead): the source read ahead in a thread
// through a queue bounded at `depth` frames (docs/PIPELINE.md §1: 4), so that the next frame
// decodes while this one is processed. The frames, their indices and times are the source's,
// in its order; an error of the source (a corrupt or truncated file) is thrown by read() at
// the position it happened, after every frame before it. The frame buffers circulate (at
// most depth + 2: the queue, the one being decoded, the caller's): no allocation per frame
// in steady state. Stopping (the destructor: the run ended, failed or was interrupted) makes
// the thread stop before its next frame and joins it; the caller's Source outlives this.
// With a `stage`, the thread also runs it on each frame after decoding it (here: detection
// and tracking, app/pipeline.py Pipeline._tracked), and read() hands its outputs over with
// the frame; an exception it throws is the source's, at that frame.
class Prefetch {
 public:
  static constexpr int kDepth = 4;  // app/sources.py Prefetch(depth=4)
  using Stage = std::function<void(cv::Mat& frame, asgpose::Tracked&, asgpose::StageTimes&)>;

  explicit Prefetch(Source& src, Stage stage = nullptr, int depth = kDepth)
      : src_(src), stage_(std::move(stage)), ring_(static_cast<size_t>(std::max(1, depth))) {
    spare_.reserve(ring_.size() + 2);
    worker_ = std::thread([this] { work(); });
  }
  Prefetch(const Prefetch&) = delete;
  Prefetch& operator=(const Prefetch&) = delete;
  ~Prefetch() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    changed_.notify_all();
    worker_.join();
  }

  // Source::read's contract: the next frame into `frame`, false at the end of the source;
  // throws what the source threw. The buffer `frame` held goes back to the thread, which
  // decodes into it again: keep no other cv::Mat on it.
  bool read(cv::Mat& frame, int& index, double& t, asgpose::Tracked* tracked = nullptr,
            asgpose::StageTimes* times = nullptr) {
    std::unique_lock<std::mutex> lock(mutex_);
    if (!frame.empty()) spare_.push_back(std::move(frame));
    frame.release();
    changed_.notify_all();
    changed_.wait(lock, [this] { return count_ > 0 || ended_; });
    if (count_ == 0) {
      if (error_) std::rethrow_exception(std::exchange(error_, nullptr));
      return false;
    }
    Item& item = ring_[head_];
    frame = std::move(item.image);
    index = item.index;
    t = item.t;
    if (tracked) std::swap(*tracked, item.tracked);
    if (times) *times = item.times;
    head_ = (head_ + 1) % ring_.size();
    --count_;
    lock.unlock();
    changed_.notify_all();
    return true;
  }

 private:
  struct Item {
    cv::Mat image;
    int index = 0;
    double t = 0;
    asgpose::Tracked tracked;  // the stage's outputs
    asgpose::StageTimes times;
  };

  void work() {
    // Stop signals go to the main thread, whose loop checks them between frames.
    sigset_t block;
    sigemptyset(&block);
    for (int s : {SIGINT, SIGTERM, SIGPIPE}) sigaddset(&block, s);
    pthread_sigmask(SIG_BLOCK, &block, nullptr);
    try {
      while (true) {
        cv::Mat image;
        {
          std::unique_lock<std::mutex> lock(mutex_);
          changed_.wait(lock, [this] { return stop_ || count_ < ring_.size(); });
          if (stop_) return;
          if (!spare_.empty()) {
            image = std::move(spare_.back());
            spare_.pop_back();
          }
        }
        Item item;
        item.image = std::move(image);
        const bool ok = src_.read(item.image, item.index, item.t, 0.0);
        if (ok && stage_) stage_(item.image, item.tracked, item.times);
        {
          std::lock_guard<std::mutex> lock(mutex_);
          if (ok) {
            ring_[(head_ + count_) % ring_.size()] = std::move(item);
            ++count_;
          } else {
            ended_ = true;
          }
        }
        changed_.notify_all();
        if (!ok) return;
      }
    } catch (...) {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        error_ = std::current_exception();
        ended_ = true;
      }
      changed_.notify_all();
    }
  }

  Source& src_;
  Stage stage_;
  std::vector<Item> ring_;     // the queue: count_ frames from head_
  size_t head_ = 0, count_ = 0;
  std::vector<cv::Mat> spare_;  // buffers handed back by the caller, reused by the decoder
  bool ended_ = false, stop_ = false;
  std::exception_ptr error_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::thread worker_;  // last: starts after the members above exist
};

// ---- atomic output (app/sinks.py open_atomic): a hidden temporary sibling, renamed on commit
std::string parent_dir(const std::string& p) {
  const auto k = p.find_last_of('/');
  if (k == std::string::npos) return ".";
  return k == 0 ? "/" : p.substr(0, k);
}
std::string base_name(const std::string& p) {
  const auto k = p.find_last_of('/');
  return k == std::string::npos ? p : p.substr(k + 1);
}

// Checks the target and reserves `tmp` (an empty file); throws OUTPUT_UNWRITABLE.
std::string reserve_tmp(const std::string& path, const std::string& suffix) {
  struct stat st{};
  if (::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode))
    throw Error(ExitCode::kOutputUnwritable, "output path is a directory: " + path);
  const std::string parent = parent_dir(path);
  if (::stat(parent.c_str(), &st) != 0 || !S_ISDIR(st.st_mode))
    throw Error(ExitCode::kOutputUnwritable, "output folder does not exist: " + parent);
  std::string tmpl = parent + "/." + base_name(path) + ".XXXXXX" + suffix;
  std::vector<char> buf(tmpl.begin(), tmpl.end());
  buf.push_back('\0');
  const int fd = ::mkstemps(buf.data(), static_cast<int>(suffix.size()));
  if (fd < 0)
    throw Error(ExitCode::kOutputUnwritable, "cannot write to " + parent + ": " + std::strerror(errno));
  ::close(fd);
  const std::string tmp(buf.data());
  if (::access(path.c_str(), F_OK) == 0 && ::access(path.c_str(), W_OK) != 0) {
    std::remove(tmp.c_str());
    throw Error(ExitCode::kOutputUnwritable, "output not writable: " + path);
  }
  const mode_t um = ::umask(0);
  ::umask(um);
  ::chmod(tmp.c_str(), 0666 & ~um);
  return tmp;
}

struct AtomicFile {
  std::string path, tmp;
  FILE* f = nullptr;
  bool to_stdout = false;
  explicit AtomicFile(const std::string& p) : path(p) {
    if (p.empty()) {
      f = stdout;
      to_stdout = true;
      return;
    }
    tmp = reserve_tmp(p, ".tmp");
    f = std::fopen(tmp.c_str(), "wb");
    if (!f) {
      std::remove(tmp.c_str());
      throw Error(ExitCode::kOutputUnwritable, "cannot write " + path + ": " + std::strerror(errno));
    }
  }
  // One write (and flush) per frame: an interruption never splits a frame.
  void write(const std::string& s) {
    if (failed) return;
    if (std::fwrite(s.data(), 1, s.size(), f) != s.size() || std::fflush(f) != 0) fail();
  }
  void commit() {
    if (to_stdout) {
      if (!failed && std::fflush(f) != 0) fail();
      return;
    }
    const bool ok = std::fflush(f) == 0 && ::fsync(fileno(f)) == 0;
    const bool closed = std::fclose(f) == 0;
    f = nullptr;
    if (!ok || !closed || std::rename(tmp.c_str(), path.c_str()) != 0) {
      std::remove(tmp.c_str());
      throw Error(ExitCode::kOutputUnwritable, "cannot write " + path + ": " + std::strerror(errno));
    }
  }
  ~AtomicFile() {
    if (f && !to_stdout) {
      std::fclose(f);
      std::remove(tmp.c_str());
    }
  }

 private:
  bool failed = false;  // stdout only: nothing more is written after a failure
  // app/sinks.py StdoutSink._emit: a closed pipe ends the run quietly (kBrokenPipe), any
  // other failure (a full disk) is kOutputUnwritable.
  [[noreturn]] void fail() {
    const int err = errno;
    if (!to_stdout)
      throw Error(ExitCode::kOutputUnwritable, "cannot write " + path + ": " + std::strerror(err));
    failed = true;
    // What is still buffered would fail again when exit() flushes stdout.
    std::setvbuf(f, nullptr, _IONBF, 0);
    const int devnull = ::open("/dev/null", O_WRONLY);
    if (devnull >= 0) {
      ::dup2(devnull, fileno(f));
      ::close(devnull);
    }
    if (err == EPIPE) throw Error(ExitCode::kBrokenPipe, "stdout closed by its reader");
    throw Error(ExitCode::kOutputUnwritable, std::string("cannot write to stdout: ") +
                                                 std::strerror(err));
  }
};

// app/sinks.py same_file: one inode (hard links, symlinks, ./x), or, for a path that does
// not exist yet, the same resolved path (its folder resolved).
std::string resolved(const std::string& p) {
  char buf[PATH_MAX];
  if (::realpath(p.c_str(), buf)) return buf;
  if (::realpath(parent_dir(p).c_str(), buf)) return std::string(buf) + "/" + base_name(p);
  return p;
}

bool same_file(const std::string& a, const std::string& b) {
  struct stat sa{}, sb{};
  if (::stat(a.c_str(), &sa) == 0 && ::stat(b.c_str(), &sb) == 0)
    return sa.st_dev == sb.st_dev && sa.st_ino == sb.st_ino;
  return resolved(a) == resolved(b);
}

// app/sinks.py check_outputs: an output moved onto an input would destroy it, onto another
// output it would lose that one.
void check_outputs(const std::vector<std::string>& inputs,
                   const std::vector<std::string>& outputs) {
  std::vector<std::string> outs;
  for (const auto& o : outputs)
    if (!o.empty()) outs.push_back(o);
  for (size_t k = 0; k < outs.size(); ++k) {
    for (const auto& in : inputs)
      if (same_file(outs[k], in))
        throw Error(ExitCode::kOutputUnwritable, "output would overwrite the input: " + outs[k]);
    for (size_t j = 0; j < k; ++j)
      if (same_file(outs[k], outs[j]))
        throw Error(ExitCode::kOutputUnwritable,
                    "two outputs are the same file: " + outs[j] + " and " + outs[k]);
  }
}

// app/annotate.py frames_in: the frame count a video file declares, -1 if it does not open.
int frames_in(const std::string& p) {
  cv::VideoCapture cap;
  try {
    if (!cap.open(p, cv::CAP_FFMPEG)) return -1;
  } catch (const cv::Exception&) {
    return -1;
  }
  return static_cast<int>(cap.get(cv::CAP_PROP_FRAME_COUNT));
}

// app/annotate.py AnnotatedVideoSink: codecs by extension, tried in order (the first this
// OpenCV can write), the writer opened on the first frame.
struct AnnotatedVideo {
  std::string path, tmp;
  std::vector<std::string> codecs;
  std::string codec;  // the one written
  double fps = 30;
  cv::VideoWriter writer;
  cv::Size size;
  int frames = 0;
  AnnotatedVideo(const std::string& p, double fps_in) : path(p), fps(fps_in > 0 ? fps_in : 30.0) {
    std::string ext = p.substr(std::min(p.size(), p.find_last_of('.') == std::string::npos
                                                      ? p.size() : p.find_last_of('.')));
    for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (ext == ".mp4" || ext == ".mov") codecs = {"avc1", "mp4v"};
    else if (ext == ".webm") codecs = {"VP90", "VP80"};
    else if (ext == ".avi" || ext == ".mkv") codecs = {"MJPG"};
    else
      throw Error(ExitCode::kOutputUnwritable,
                  "annotated video must end in .mp4, .mov, .webm, .avi, .mkv: " + p);
    tmp = reserve_tmp(p, ext);
  }
  void write(const cv::Mat& img) {
    if (!writer.isOpened()) {
      size = img.size();
      for (const std::string& c : codecs) {
        // FFmpeg only, like pip OpenCV (Debian's build would try GStreamer first).
        if (writer.open(tmp, cv::CAP_FFMPEG, cv::VideoWriter::fourcc(c[0], c[1], c[2], c[3]), fps,
                        size)) {
          codec = c;
          break;
        }
      }
      if (!writer.isOpened()) {
        std::string all;
        for (const std::string& c : codecs) all += (all.empty() ? "" : ", ") + c;
        throw Error(ExitCode::kOutputUnwritable,
                    "cannot write video " + path + " (this OpenCV writes none of " + all + ")");
      }
    }
    writer.write(img);
    ++frames;
  }
  void commit() {
    writer.release();
    if (frames == 0) {
      std::remove(tmp.c_str());
      tmp.clear();
      return;
    }
    // app/annotate.py: OpenCV's writers ignore failed writes (a full disk); a file that does
    // not read back with the frames written (one of slack: .mkv derives its count from the
    // duration) is not committed.
    if (frames_in(tmp) < std::max(1, frames - 1)) {
      std::remove(tmp.c_str());
      tmp.clear();
      throw Error(ExitCode::kOutputUnwritable,
                  "cannot write video " + path + ": the file is incomplete (disk full?)");
    }
    if (std::rename(tmp.c_str(), path.c_str()) != 0) {
      std::remove(tmp.c_str());
      tmp.clear();
      throw Error(ExitCode::kOutputUnwritable, "cannot write " + path + ": " + std::strerror(errno));
    }
    tmp.clear();
  }
  ~AnnotatedVideo() {
    writer.release();
    if (!tmp.empty()) std::remove(tmp.c_str());
  }
};

std::atomic<int> g_signal{0};
extern "C" void on_signal(int sig) { g_signal.store(sig); }

cv::Point ipt(double x, double y) {
  return {static_cast<int>(std::nearbyint(x)), static_cast<int>(std::nearbyint(y))};
}

// app/annotate.py _label_origin: above the box, else below, else stacked upward: the first
// place that overlaps no label drawn before.
cv::Point label_origin(double x0, double y0, double y1, cv::Size ts, int baseline,
                       std::vector<cv::Rect>& taken, cv::Size frame) {
  const int tw = ts.width, th = ts.height;
  const int x = std::min(std::max(0, static_cast<int>(std::nearbyint(x0))),
                         std::max(0, frame.width - tw));
  const int above = std::max(th + 2, static_cast<int>(std::nearbyint(y0)) - 6);
  const int below = std::min(frame.height - baseline - 2, static_cast<int>(std::nearbyint(y1)) + th + 6);
  std::vector<int> candidates = {above, below};
  for (int k = 1; k < 8; ++k) candidates.push_back(above - k * (th + baseline + 4));
  for (int y : candidates) {
    const cv::Rect r(x, y - th - 2, tw, th + baseline + 4);
    if (y - th < 0) continue;
    bool free = true;
    for (const cv::Rect& o : taken)
      if ((r & o).area() > 0) free = false;
    if (free) {
      taken.push_back(r);
      return {x, y};
    }
  }
  taken.emplace_back(x, above - th - 2, tw, th + baseline + 4);
  return {x, above};
}

// app/annotate.py draw: box, landmarks, head axes (columns of Q, forward = -back), a label.
void draw(cv::Mat& img, const std::vector<asgpose::FacePose>& poses) {
  const int h = img.rows;
  const int thick = std::max(1, static_cast<int>(std::nearbyint(h / 360.0)));
  const cv::Scalar colors[3] = {{0, 0, 255}, {0, 200, 0}, {255, 80, 0}};
  std::vector<cv::Rect> taken;
  for (const auto& p : poses) {
    const double x0 = p.box[0], y0 = p.box[1], x1 = p.box[2], y1 = p.box[3];
    cv::rectangle(img, ipt(x0, y0), ipt(x1, y1), cv::Scalar(0, 255, 255), thick, cv::LINE_AA);
    for (const cv::Point2d& q : p.landmarks)
      if (std::isfinite(q.x) && std::isfinite(q.y))
        cv::circle(img, ipt(q.x, q.y), thick + 1, cv::Scalar(0, 255, 255), -1, cv::LINE_AA);
    const cv::Matx33d Q = asgpose::geometry::to_camera_orientation(p.R);
    const double cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    const double len = 0.6 * std::max(x1 - x0, y1 - y0);
    for (int k = 0; k < 3; ++k) {
      const double sgn = k == 2 ? -1.0 : 1.0;
      cv::arrowedLine(img, ipt(cx, cy), ipt(cx + len * sgn * Q(0, k), cy + len * sgn * Q(1, k)),
                      colors[k], thick + 1, cv::LINE_AA, 0, 0.15);
    }
    char label[96];
    std::snprintf(label, sizeof(label), "#%d y%+.0f p%+.0f r%+.0f", p.face_id, p.yaw, p.pitch,
                  p.roll);
    const double scale = std::max(0.4, h / 900.0);
    int baseline = 0;
    const cv::Size ts = cv::getTextSize(label, cv::FONT_HERSHEY_SIMPLEX, scale, thick + 2, &baseline);
    const cv::Point org = label_origin(x0, y0, y1, ts, baseline, taken, img.size());
    cv::putText(img, label, org, cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(0, 0, 0), thick + 2,
                cv::LINE_AA);
    cv::putText(img, label, org, cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(255, 255, 255),
                thick, cv::LINE_AA);
  }
}

// `asgpose-cli config`: the compiled-in constants, key=value, for the parity test.
int print_config() {
  const asgpose::DetectorOptions det;
  const asgpose::TrackerOptions tr;
  const asgpose::SmootherOptions sm;
  std::printf("version=%s\n", asgpose::version());
  std::printf("crop.DETECTION_SCALE=%.17g\ncrop.DETECTION_SHIFT_X=%.17g\ncrop.DETECTION_SHIFT_Y=%.17g\n",
              asgpose::crop::kDetectionScale, asgpose::crop::kDetectionShiftX,
              asgpose::crop::kDetectionShiftY);
  std::printf("detector.SCORE_THRESHOLD=%.9g\ndetector.NMS_IOU=%.17g\ndetector.MIN_FACE=%.17g\n"
              "detector.DET_SIZE=%d\n",
              det.score_threshold, det.nms_iou, det.min_face, det.det_size);
  std::printf("tracker.IOU_MIN=%.17g\ntracker.MAX_MISSES=%d\ntracker.MIN_HITS=%d\n"
              "tracker.VEL_KEEP=%.17g\n", tr.iou_min, tr.max_misses, tr.min_hits, tr.vel_keep);
  std::printf("smoothing.MIN_CUTOFF=%.17g\nsmoothing.BETA=%.17g\nsmoothing.D_CUTOFF=%.17g\n",
              sm.min_cutoff, sm.beta, sm.d_cutoff);
  std::printf("sources.FALLBACK_FPS=30\n");
  const asgpose::RoiOptions roi;
  std::printf("roi.ROI_SIZE=%d\nroi.ROI_SCALE=%.17g\nroi.ROI_FULL_EVERY=%d\n"
              "roi.ROI_MIN_SCORE=%.17g\nroi.ROI_MAX_TRACKS=%d\nroi.ROI_CROWD_HOLD=%d\n",
              roi.size, roi.scale, roi.full_every, roi.min_score, roi.max_tracks,
              roi.crowd_hold);
  std::printf("camera.FACE_HEIGHT_M=%.17g\ncamera.DEFAULT_FOV_DEG=%.17g\n",
              asgpose::camera::kFaceHeightM, asgpose::camera::kDefaultFovDeg);
  return 0;
}

int run(const Args& a) {
  if (a.input.empty() && a.out == "config") return print_config();
  // Checks in the Python CLI's order (app/cli.py _run_stream): the model path, the source,
  // outputs that would replace an input, the models themselves, then the outputs.
  asgpose::PipelineOptions po;
  po.pose_model = a.model;
  if (po.pose_model.empty()) {
    po.pose_model = find_data("asgpose_default.onnx", ASGPOSE_MODEL_BUILD, ASGPOSE_MODEL_INSTALL);
    if (po.pose_model.empty())
      throw Error(ExitCode::kNoModel, "the default model is missing from this installation; pass --model PATH");
  } else {
    struct stat st{};
    if (::stat(po.pose_model.c_str(), &st) != 0)
      throw Error(ExitCode::kModelInvalid, "model not found: " + po.pose_model);
    if (!S_ISREG(st.st_mode) || ::access(po.pose_model.c_str(), R_OK) != 0)
      throw Error(ExitCode::kModelInvalid, "model not readable: " + po.pose_model);
  }
  Source src;
  open_source(a.input, src);
  check_outputs(src.input_files(), {a.out, a.annotate, a.times});
  po.detector_model = a.detector.empty()
                          ? find_data("face_detection_yunet_2023mar.onnx", ASGPOSE_YUNET_BUILD,
                                      ASGPOSE_YUNET_INSTALL)
                          : a.detector;
  if (po.detector_model.empty())
    throw Error(ExitCode::kModelInvalid, "face detector model not found (use --detector PATH)");
  if (!a.detector.empty() && !file_exists(a.detector))
    throw Error(ExitCode::kModelInvalid, "face detector model not found: " + a.detector);
  po.max_faces = a.max_faces;
  po.smooth = a.smooth;
  po.estimator.flip_average = a.flip_average;
  po.detector.det_size = a.det_size;
  po.roi = a.roi;
  // --threads 0 means the library default, as in asgapp (cv::setNumThreads(0) would mean
  // "no threading"; -1 restores the default).
  if (a.threads >= 0) cv::setNumThreads(a.threads == 0 ? -1 : a.threads);
  po.fps = src.fps;
  po.detect_every = a.every;
  po.focal_px = a.focal_px;
  po.fov_deg = a.fov;
  asgpose::Pipeline pipe(po);
  AtomicFile csv(a.out);
  std::unique_ptr<AnnotatedVideo> video;
  if (!a.annotate.empty()) video = std::make_unique<AnnotatedVideo>(a.annotate, src.fps);
  std::unique_ptr<AtomicFile> times;
  if (!a.times.empty()) {
    times = std::make_unique<AtomicFile>(a.times);
    times->write("frame,decode_ms,detect_ms,track_ms,crop_ms,pose_ms,smooth_ms,write_ms,faces\n");
  }
  csv.write(std::string(kHeader) + "\n");

  cv::Mat frame;
  std::vector<asgpose::FacePose> poses;
  poses.reserve(64);
  std::string line, rows, tline;
  line.reserve(512);
  rows.reserve(4096);
  const CsvFormat fmt;
  int n = 0;
  using Clock = std::chrono::steady_clock;
  auto ms = [](Clock::time_point t0) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  };
  double total_ms = 0;
  // Declared after the outputs: an error that ends the run stops and joins the decoding
  // thread before the outputs are discarded. decode_ms (--times) is then this loop's wait
  // for the next frame, as asgapp's "decode" stage. The thread also detects and tracks each
  // frame (Pipeline::detect_track), one frame ahead of the pose in this loop, as asgapp's
  // detect_ahead; the outputs are those of process() in the loop.
  std::unique_ptr<Prefetch> ahead;
  if (prefetched(src))
    ahead = std::make_unique<Prefetch>(
        src, [&pipe](cv::Mat& image, asgpose::Tracked& tr, asgpose::StageTimes& st) {
          to_bgr(image);
          pipe.detect_track(image, tr, st);
        });
  asgpose::Tracked tracked;
  asgpose::StageTimes st;
  const auto start = Clock::now();
  int stopped_by = 0;  // the signal that ended the loop (SIGPIPE: stdout's reader left)
  while (!(stopped_by = g_signal.load())) {
    auto t0 = Clock::now();
    int index = 0;
    double t = 0;
    if (!(ahead ? ahead->read(frame, index, t, &tracked, &st)
                : src.read(frame, index, t, ms(start) / 1000.0)))
      break;
    if (!ahead) to_bgr(frame);
    const double decode_ms = ms(t0);
    ++n;
    if (ahead) {
      pipe.estimate(frame, tracked, t, poses, st);
    } else {
      pipe.process(frame, t, poses);
      st = pipe.last_times();
    }
    t0 = Clock::now();
    rows.clear();
    if (poses.empty()) {
      append_row(line, index, t, nullptr, fmt);
      rows += line;
    }
    for (const auto& p : poses) {
      append_row(line, index, t, &p, fmt);
      rows += line;
    }
    try {
      csv.write(rows);
    } catch (const Error& e) {
      if (e.code() != ExitCode::kBrokenPipe) throw;
      // app/sinks.py StdoutClosed: stop as on a signal, keeping the finished frames.
      stopped_by = SIGPIPE;
      break;
    }
    if (video) {
      draw(frame, poses);
      video->write(frame);
    }
    const double write_ms = ms(t0);
    if (times) {
      char buf[200];
      std::snprintf(buf, sizeof(buf), "%d,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%zu\n", index,
                    decode_ms, st.detect_ms, st.track_ms, st.crop_ms, st.pose_ms, st.smooth_ms,
                    write_ms, poses.size());
      times->write(buf);
    }
  }
  total_ms = ms(start);
  if (const int sig = stopped_by) {
    // Like the Python CLI (keep_partial): the finished frames become the output.
    if (sig != SIGPIPE) csv.commit();
    if (times) times->commit();
    if (video) video->commit();
    if (sig == SIGPIPE) throw Error(ExitCode::kBrokenPipe, "stdout closed by its reader");
    throw Error(sig == SIGTERM ? ExitCode::kTerminated : ExitCode::kInterrupted,
                "interrupted by signal " + std::to_string(sig) + " after " + std::to_string(n) +
                    " frames (partial output kept)");
  }
  csv.commit();
  if (times) times->commit();
  if (video) video->commit();
  if (!a.quiet)
    std::fprintf(stderr, "%d frames, %.1f FPS in %.1f s -> %s%s\n", n,
                 total_ms > 0 ? 1000.0 * n / total_ms : 0.0, total_ms / 1000.0,
                 a.out.empty() ? "stdout" : a.out.c_str(),
                 video ? (", " + video->path + " (" + video->codec + ")").c_str() : "");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  ::setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", 0);
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_SILENT);
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  // A closed stdout pipe becomes EPIPE on the write (handled like the Python runtime: the
  // other outputs keep the finished frames), not a kill by SIGPIPE.
  std::signal(SIGPIPE, SIG_IGN);
  try {
    return run(parse(argc, argv));
  } catch (const Error& e) {
    // app/cli.py: the reader has what it wanted; end quietly, as a tool SIGPIPE stops.
    if (e.code() == ExitCode::kBrokenPipe) return static_cast<int>(e.code());
    std::cerr << "asgpose-cli: error: " << e.what()
              << (e.code() == ExitCode::kUsage ? " (see asgpose-cli --help)" : "") << "\n";
    return static_cast<int>(e.code());
  } catch (const cv::Exception& e) {
    std::cerr << "asgpose-cli: internal error: " << e.err << "\n";
    return static_cast<int>(ExitCode::kInternal);
  } catch (const std::exception& e) {
    std::cerr << "asgpose-cli: internal error: " << e.what() << "\n";
    return static_cast<int>(ExitCode::kInternal);
  }
}
