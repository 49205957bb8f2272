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
  std::printf("frames=%zu faces=%ld new_per_frame=%.1f bytes_per_frame=%.0f\n", video.size() - 5,
              faces, g_news.load() / n, g_bytes.load() / n);
  return 0;
}
