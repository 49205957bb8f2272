// Heap allocations per Pipeline::process() call in steady state: every malloc of the process
// (our code, OpenCV, cv::dnn) is counted.
//   alloc_probe POSE.onnx DETECTOR.onnx VIDEO [FRAMES]
// prints "frames=<n> new_per_frame=<x> bytes_per_frame=<y>" for the frames after the first 5.
#include <opencv2/videoio.hpp>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "asgpose/asgpose.hpp"

static std::atomic<long> g_news{0}, g_bytes{0};
static std::atomic<bool> g_count{false};

// Interpose the malloc family for the whole process (operator new, cv::fastMalloc, FFmpeg and
// cv::dnn all end here); glibc's own entry points do the work.
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void __libc_free(void*);

static void note(std::size_t n) {
  if (g_count.load(std::memory_order_relaxed)) {
    g_news.fetch_add(1, std::memory_order_relaxed);
    g_bytes.fetch_add(static_cast<long>(n), std::memory_order_relaxed);
  }
}
void* malloc(std::size_t n) {
  note(n);
  return __libc_malloc(n);
}
void* calloc(std::size_t a, std::size_t b) {
  note(a * b);
  return __libc_calloc(a, b);
}
void* realloc(void* p, std::size_t n) {
  note(n);
  return __libc_realloc(p, n);
}
int posix_memalign(void** out, std::size_t align, std::size_t n) {
  note(n);
  *out = __libc_memalign(align, n);
  return *out ? 0 : 12;
}
void* aligned_alloc(std::size_t align, std::size_t n) {
  note(n);
  return __libc_memalign(align, n);
}
void* memalign(std::size_t align, std::size_t n) {
  note(n);
  return __libc_memalign(align, n);
}
void free(void* p) { __libc_free(p); }
}

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: alloc_probe POSE.onnx DETECTOR.onnx VIDEO [FRAMES]\n");
    return 2;
  }
  const int frames = argc > 4 ? std::atoi(argv[4]) : 20;
  asgpose::PipelineOptions po;
  po.pose_model = argv[1];
  po.detector_model = argv[2];
  po.smooth = true;
  cv::setNumThreads(1);  // thread-pool bookkeeping would count otherwise
  asgpose::Pipeline pipe(po);
  cv::VideoCapture cap(argv[3]);
  std::vector<cv::Mat> video;
  cv::Mat f;
  while (static_cast<int>(video.size()) < frames && cap.read(f)) video.push_back(f.clone());
  if (video.size() < 6) return 2;
  std::vector<asgpose::FacePose> out;
  out.reserve(64);
  for (size_t i = 0; i < 5; ++i) pipe.process(video[i], out);
  long faces = 0;
  g_count = true;
  for (size_t i = 5; i < video.size(); ++i) {
    pipe.process(video[i], out);
    faces += static_cast<long>(out.size());
  }
  g_count = false;
  const double n = static_cast<double>(video.size() - 5);
  std::printf("pipeline frames=%zu faces=%ld allocs_per_frame=%.1f bytes_per_frame=%.0f\n",
              video.size() - 5, faces, g_news.load() / n, g_bytes.load() / n);
  // The same stages one by one, to see where the allocations are.
  asgpose::Detector det(po.detector_model);
  asgpose::Estimator est(po.pose_model);
  asgpose::Tracker tr;
  asgpose::Smoother sm;
  std::vector<asgpose::Detection> dets;
  std::vector<cv::Vec4d> boxes;
  std::vector<float> scores;
  asgpose::Tracked tracked;
  cv::Mat crop, blob;
  asgpose::PoseOutput pose;
  boxes.reserve(64);
  scores.reserve(64);
  dets.reserve(64);
  for (auto* v : {&tracked.ids, &tracked.index, &tracked.removed}) v->reserve(64);
  tracked.boxes.reserve(64);
  tracked.scores.reserve(64);
  long a_det = 0, a_crop = 0, a_pose = 0, a_track = 0, a_smooth = 0;
  for (int pass = 0; pass < 2; ++pass) {  // pass 0 warms up every buffer
    for (size_t i = 0; i < video.size(); ++i) {
      auto count = [&](long& acc, auto&& fn) {
        const long before = g_news.load();
        g_count = pass == 1;
        fn();
        g_count = false;
        acc += g_news.load() - before;
      };
      count(a_det, [&] { det.detect(video[i], dets); });
      boxes.clear();
      scores.clear();
      for (const auto& d : dets) {
        boxes.push_back(d.box);
        scores.push_back(d.score);
      }
      count(a_track, [&] { tr.update(boxes, scores, tracked); });
      for (size_t k = 0; k < tracked.ids.size(); ++k) {
        count(a_crop, [&] {
          asgpose::crop::crop(video[i], asgpose::crop::crop_box_from_detection(tracked.boxes[k]),
                              est.preprocessing().input_size, crop);
          asgpose::to_input(crop, est.preprocessing(), blob);
        });
        count(a_pose, [&] { est.estimate_crop(crop, pose); });
        count(a_smooth, [&] { sm.update(tracked.ids[k], pose.R, i / 30.0); });
      }
    }
  }
  const double m = static_cast<double>(video.size());
  std::printf("per frame: detector %.1f, crop+input %.1f, pose network %.1f, tracker %.1f, smoother %.1f\n",
              a_det / m, a_crop / m, a_pose / m, a_track / m, a_smooth / m);
  return 0;
}
