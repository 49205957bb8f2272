// Known-answer tests of the library pieces that need no model and no Python.
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "asgpose/asgpose.hpp"

namespace g = asgpose::geometry;
static int failures = 0;

#define CHECK(cond)                                                     \
  do {                                                                  \
    if (!(cond)) {                                                      \
      std::fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      ++failures;                                                       \
    }                                                                   \
  } while (0)

static bool near(double a, double b, double tol = 1e-9) { return std::fabs(a - b) <= tol; }

static void test_geometry() {
  const double d2r = M_PI / 180.0;
  // R = Rz(roll) Ry(yaw) Rx(pitch): yaw 90 maps x to -z (R20 = -sin(yaw)).
  const cv::Matx33d Ry = g::euler_to_matrix({0, 90 * d2r, 0});
  CHECK(near(Ry(2, 0), -1.0) && near(Ry(0, 2), 1.0));
  const cv::Vec3d a(10 * d2r, -35 * d2r, 70 * d2r);
  const cv::Vec3d b = g::matrix_to_euler(g::euler_to_matrix(a));
  for (int i = 0; i < 3; ++i) CHECK(near(a[i], b[i], 1e-12));
  // Gimbal lock: roll goes to 0 and the in-plane angle into pitch.
  const cv::Vec3d lock = g::matrix_to_euler_deg(g::euler_deg_to_matrix({20, 90, 15}));
  CHECK(near(lock[1], 90, 1e-6) && near(lock[2], 0, 1e-9));
  CHECK(near(lock[0], 20 - 15, 1e-5) || near(lock[0], 20 + 15, 1e-5));
  // Nearest rotation of a reflection is proper; of a scaled rotation is the rotation.
  const cv::Matx33d refl(1, 0, 0, 0, 1, 0, 0, 0, -0.5);
  CHECK(near(cv::determinant(g::nearest_rotation(refl)), 1.0, 1e-12));
  const cv::Matx33d R = g::euler_to_matrix(a);
  const cv::Matx33d Rn = g::nearest_rotation(R * 0.7);
  for (int i = 0; i < 9; ++i) CHECK(near(Rn.val[i], R.val[i], 1e-12));
  CHECK(near(g::confidence(R * 0.7), 0.7, 1e-12));
  // Q = D R^T D is an involution.
  const cv::Matx33d QQ = g::to_camera_orientation(g::to_camera_orientation(R));
  for (int i = 0; i < 9; ++i) CHECK(near(QQ.val[i], R.val[i], 1e-15));
}

static void test_crop() {
  const cv::Vec4d c = asgpose::crop::crop_box_from_detection({10, 20, 30, 60}, 1.6, 0.0, 0.0);
  // side 1.6 * 40 = 64 around the centre (20, 40).
  CHECK(near(c[0], -12) && near(c[1], 8) && near(c[2], 52) && near(c[3], 72));
  const cv::Matx23d A = asgpose::crop::crop_affine(c, 32);
  CHECK(near(A(0, 0), 0.5) && near(A(0, 2), 6) && near(A(1, 2), -4));
  const cv::Vec4d s = asgpose::crop::square_box({10, 20, 30, 60}, 1.0, 0.0, 0.5);  // shift x side
  CHECK(near(s[0], 0) && near(s[1], 40) && near(s[2], 40) && near(s[3], 80));
  cv::Mat img(100, 100, CV_8UC3, cv::Scalar(10, 20, 30)), out;
  asgpose::crop::crop(img, c, 32, out);
  CHECK(out.rows == 32 && out.cols == 32);
  CHECK(out.at<cv::Vec3b>(16, 0)[0] == 0);    // x = -12: outside the image, black
  CHECK(out.at<cv::Vec3b>(16, 20)[2] == 30);  // inside
  // Preprocessing: BGR (10, 20, 30) -> RGB channel 0 = (30/255 - 0.485) / 0.229.
  asgpose::Preprocessing pp;
  cv::Mat blob;
  asgpose::to_input(out, pp, blob);
  CHECK(blob.dims == 4 && blob.size[1] == 3 && blob.size[2] == 32);
  const float expect = (30.f * (1.f / 255.f) - 0.485f) / 0.229f;
  CHECK(blob.ptr<float>(0, 0)[16 * 32 + 20] == expect);
}

static void put_varint(std::string& s, uint64_t v) {
  while (v >= 0x80) {
    s += static_cast<char>((v & 0x7f) | 0x80);
    v >>= 7;
  }
  s += static_cast<char>(v);
}
static void put_ld(std::string& s, int field, const std::string& payload) {
  put_varint(s, (static_cast<uint64_t>(field) << 3) | 2);
  put_varint(s, payload.size());
  s += payload;
}

static void test_metadata() {
  // ModelProto {ir_version: 8, graph: {input: [{name: "input", type: {tensor: {shape:
  // [?, 3, 96, 96]}}}]}, metadata_props: [...]} written by hand.
  std::string dims, shape, tensor, type, vi, graph, model;
  std::string d;
  put_ld(d, 2, "B");
  put_ld(shape, 1, d);
  for (int v : {3, 96, 96}) {
    d.clear();
    put_varint(d, 8);  // field 1, varint
    put_varint(d, static_cast<uint64_t>(v));
    put_ld(shape, 1, d);
  }
  put_ld(tensor, 2, shape);
  put_ld(type, 1, tensor);
  put_ld(vi, 1, "input");
  put_ld(vi, 2, type);
  put_ld(graph, 11, vi);
  put_varint(model, 8);
  put_varint(model, 8);
  put_ld(model, 7, graph);
  auto entry = [](const std::string& k, const std::string& v) {
    std::string e;
    put_ld(e, 1, k);
    put_ld(e, 2, v);
    return e;
  };
  put_ld(model, 14, entry("asgpose.input_size", "96"));
  put_ld(model, 14, entry("asgpose.mean", "0.5,0.25,0.125"));
  put_ld(model, 14, entry("asgpose.color_order", "bgr"));
  const std::string path = "test_core_model.onnx";
  std::ofstream(path, std::ios::binary) << model;
  const auto meta = asgpose::read_onnx_metadata(path);
  CHECK(meta.size() == 3 && meta.at("asgpose.input_size") == "96");
  const auto pp = asgpose::preprocessing_from_metadata(meta);
  CHECK(pp.input_size == 96 && !pp.rgb && pp.mean[1] == 0.25f && pp.std[0] == 0.229f);
  CHECK(!pp.flip_average);  // absent: off, as preprocess.spec_from_metadata
  auto with = [&](const std::string& v) {
    auto m = meta;
    m["asgpose.flip_average"] = v;
    return m;
  };
  CHECK(asgpose::preprocessing_from_metadata(with("1")).flip_average);
  CHECK(!asgpose::preprocessing_from_metadata(with("0")).flip_average);
  bool bad_flip = false;
  try {
    asgpose::preprocessing_from_metadata(with("yes"));
  } catch (const asgpose::Error& e) {
    bad_flip = e.code() == asgpose::ExitCode::kModelInvalid;
  }
  CHECK(bad_flip);
  // app/estimator.py input_size_from / spec_from: each bad value is a model error (exit 7),
  // an empty one counts as absent.
  auto rejects = [&](const char* key, const std::string& v) {
    auto m = meta;
    m[key] = v;
    try {
      asgpose::preprocessing_from_metadata(m);
    } catch (const asgpose::Error& e) {
      return e.code() == asgpose::ExitCode::kModelInvalid;
    }
    return false;
  };
  for (const char* v : {"-5", "0", "15", "4097", "96x", "9.6e1", "abc"})
    CHECK(rejects("asgpose.input_size", v));
  for (const char* v : {"0,0,0", "0.2,-0.2,0.2", "nan,1,1", "inf,1,1", "1,1", "1,1,1,",
                        "1,1,1,1", "0.2x,1,1", "1e40,1,1"})
    CHECK(rejects("asgpose.std", v));
  for (const char* v : {"nan,0,0", "0,0", "0,0,x"}) CHECK(rejects("asgpose.mean", v));
  {
    auto m = meta;
    m["asgpose.input_size"] = " 112 ";
    m["asgpose.std"] = "";
    m["asgpose.color_order"] = "RGB";
    const auto p2 = asgpose::preprocessing_from_metadata(m);
    CHECK(p2.input_size == 112 && p2.from_metadata && p2.std[0] == 0.229f && p2.rgb);
    m["asgpose.input_size"] = "";
    CHECK(!asgpose::preprocessing_from_metadata(m).from_metadata);
  }
  const auto shp = asgpose::read_onnx_input_shape(path, "input");
  CHECK(shp.size() == 4 && shp[0] == -1 && shp[1] == 3 && shp[2] == 96);
  // Truncated file: a model error, not a crash.
  std::ofstream(path, std::ios::binary) << model.substr(0, model.size() - 5);
  bool threw = false;
  try {
    asgpose::read_onnx_metadata(path);
  } catch (const asgpose::Error& e) {
    threw = e.code() == asgpose::ExitCode::kModelInvalid;
  }
  CHECK(threw);
  std::ofstream(path, std::ios::binary) << "this is not a model";
  threw = false;
  try {
    asgpose::Estimator est(path);
  } catch (const asgpose::Error& e) {
    threw = e.code() == asgpose::ExitCode::kModelInvalid;
  }
  CHECK(threw);
  std::remove(path.c_str());
}

static void test_tracker() {
  // app/tracker.py rules: ids from 1, output sorted by id, tentative tracks die on one miss.
  asgpose::Tracker tr;
  asgpose::Tracked out;
  tr.update({{0, 0, 10, 10}, {50, 50, 70, 70}}, {0.9f, 0.8f}, out);
  CHECK(out.ids == std::vector<int>({1, 2}));
  tr.update({{52, 51, 72, 71}, {1, 0, 11, 10}, {200, 200, 220, 220}}, {0.9f, 0.8f, 0.7f}, out);
  CHECK(out.ids == std::vector<int>({1, 2, 3}));
  CHECK(out.index == std::vector<int>({1, 0, 2}));
  CHECK(out.scores[0] == 0.8f && out.boxes[1][0] == 52);
  tr.hold(out);
  CHECK(out.ids == std::vector<int>({1, 2, 3}) && out.index[0] == -1);
  // Track 3 has 1 hit (tentative): its first miss removes it; 1 and 2 (2 hits) too.
  tr.update({{1, 0, 11, 10}}, {0.9f}, out);
  CHECK(out.ids == std::vector<int>({1}));
  CHECK(out.removed == std::vector<int>({2, 3}));
  tr.update({{1, 0, 11, 10}}, {0.9f}, out);  // hits 4: confirmed
  for (int i = 0; i < 15; ++i) tr.update({}, {}, out);
  CHECK(out.removed.empty());
  tr.update({}, {}, out);  // 16th miss > max_misses
  CHECK(out.removed == std::vector<int>({1}));
  tr.update({{1, 0, 11, 10}}, {0.9f}, out);
  CHECK(out.ids == std::vector<int>({4}));  // ids are never reused

  // Constant velocity: a face moving 8 px per detection frame, missed once, is still matched
  // at 24 px from its last box, where the plain IoU (0.2) would start a new track.
  asgpose::Tracker mv;
  for (int k = 0; k < 6; ++k) mv.update({{8.0 * k, 0, 8.0 * k + 20, 20}}, {0.9f}, out);
  mv.update({}, {}, out);
  mv.update({{8.0 * 7, 0, 8.0 * 7 + 20, 20}}, {0.9f}, out);
  CHECK(out.ids == std::vector<int>({1}));
}

static void test_smoother() {
  using S = asgpose::Smoother;
  const cv::Matx33d R = g::euler_deg_to_matrix({10, -40, 25});
  const cv::Matx33d R2 = S::so3_exp(S::so3_log(R));
  for (int i = 0; i < 9; ++i) CHECK(near(R2.val[i], R.val[i], 1e-12));
  const cv::Matx33d Rpi = g::euler_deg_to_matrix({180, 0, 0});
  const cv::Vec3d w = S::so3_log(Rpi);
  CHECK(near(cv::norm(w), M_PI, 1e-9));
  S sm;
  for (int k = 0; k < 5; ++k) {
    const cv::Matx33d out = sm.update(1, R, k / 30.0);
    for (int i = 0; i < 9; ++i) CHECK(near(out.val[i], R.val[i], 1e-12));  // constant stays
  }
  // A step is followed part of the way, not jumped to.
  const cv::Matx33d step = g::euler_deg_to_matrix({10, -20, 25});
  const cv::Vec3d e = g::matrix_to_euler_deg(sm.update(1, step, 5 / 30.0));
  CHECK(e[1] > -40 && e[1] < -20);
}

static void test_exit_codes() {
  // Same numbers as app/errors.py.
  CHECK(static_cast<int>(asgpose::ExitCode::kUsage) == 2);
  CHECK(static_cast<int>(asgpose::ExitCode::kInputUnreadable) == 3);
  CHECK(static_cast<int>(asgpose::ExitCode::kInputCorrupt) == 4);
  CHECK(static_cast<int>(asgpose::ExitCode::kInputEmpty) == 5);
  CHECK(static_cast<int>(asgpose::ExitCode::kUnsupportedUrl) == 6);
  CHECK(static_cast<int>(asgpose::ExitCode::kModelInvalid) == 7);
  CHECK(static_cast<int>(asgpose::ExitCode::kNoModel) == 8);
  CHECK(static_cast<int>(asgpose::ExitCode::kOutputUnwritable) == 9);
  CHECK(static_cast<int>(asgpose::ExitCode::kInterrupted) == 130);
  CHECK(static_cast<int>(asgpose::ExitCode::kBrokenPipe) == 141);
  CHECK(static_cast<int>(asgpose::ExitCode::kTerminated) == 143);
}

// camera::head_position (app/camera.py): z = f * 0.19 / h, x and y along the box centre's ray.
static void test_camera_and_landmarks() {
  namespace c = asgpose::camera;
  // A 60 deg field of view over 640 px: f = 320 / tan(30 deg).
  CHECK(near(c::focal_from_fov(640, 60.0), 320.0 / std::tan(M_PI / 6), 1e-9));
  const cv::Vec3d p = c::head_position({300, 200, 380, 300}, 640, 480, 500.0);
  CHECK(near(p[2], 500.0 * 0.19 / 100.0) && near(p[0], 20.0 * p[2] / 500.0) &&
        near(p[1], 10.0 * p[2] / 500.0));
  // The tracker carries each detection's landmarks, and reports a track's last ones on held
  // frames; without landmarks they are NaN.
  asgpose::Tracker tr;
  asgpose::Tracked out;
  asgpose::Landmarks lm;
  for (int k = 0; k < 5; ++k) lm[k] = cv::Point2d(10.0 + k, 20.0 + k);
  tr.update({{0, 0, 50, 50}}, {0.9f}, {lm}, out);
  tr.hold(out);
  CHECK(out.landmarks.size() == 1 && near(out.landmarks[0][4].x, 14.0) &&
        near(out.landmarks[0][4].y, 24.0));
  tr.update({{1, 1, 51, 51}}, {0.9f}, out);
  CHECK(out.landmarks.size() == 1 && std::isnan(out.landmarks[0][0].x));
}

// empirical_cdf and confidence_of against known answers (app/estimator.py's tests mirror them).
static void test_confidence() {
  using asgpose::empirical_cdf;
  // The quantiles of a uniform on [0, 1] (K = 11): the CDF is x itself, clamped outside.
  std::vector<double> lin;
  for (int i = 0; i <= 10; ++i) lin.push_back(i / 10.0);
  for (double x : {0.0, 0.05, 0.1, 0.37, 0.5, 0.999, 1.0}) CHECK(near(empirical_cdf(x, lin), x, 1e-12));
  CHECK(empirical_cdf(-3.0, lin) == 0.0 && empirical_cdf(7.0, lin) == 1.0);
  CHECK(std::isnan(empirical_cdf(NAN, lin)));
  // Uneven spacing: linear between the points; probabilities i / (K - 1) = 0, 1/2, 1.
  const std::vector<double> uneven{0.0, 1.0, 5.0};
  CHECK(near(empirical_cdf(0.5, uneven), 0.25) && near(empirical_cdf(3.0, uneven), 0.75));
  // A run of equal values (a plateau of the data): the middle of its probabilities.
  const std::vector<double> ties{0.0, 1.0, 1.0, 1.0, 2.0};  // probabilities 0, .25, .5, .75, 1
  CHECK(near(empirical_cdf(1.0, ties), 0.5));
  CHECK(near(empirical_cdf(0.5, ties), 0.125) && near(empirical_cdf(1.5, ties), 0.875));
  const std::vector<double> flat{3.0, 3.0};
  CHECK(near(empirical_cdf(3.0, flat), 0.5) && empirical_cdf(2.9, flat) == 0.0 &&
        empirical_cdf(3.1, flat) == 1.0);
  // Nondecreasing over a dense sweep of a table with ties.
  double prev = -1;
  bool monotone = true;
  for (int k = -100; k <= 300; ++k) {
    const double v = empirical_cdf(k / 100.0, ties);
    monotone = monotone && v >= prev && v >= 0 && v <= 1;
    prev = v;
  }
  CHECK(monotone);

  // confidence_of: without tables the mean column norm; with, 1 - the mean of two CDFs.
  const cv::Matx33d R = g::euler_deg_to_matrix({0, 30, 0});
  cv::Matx33d M = R;
  for (int r = 0; r < 3; ++r) M(r, 0) *= 0.5, M(r, 1) *= 0.9;  // column norms 0.5, 0.9, 1
  asgpose::ConfidenceQuantiles none;
  CHECK(!none.present() && near(asgpose::confidence_of(M, 30, none), 0.8, 1e-12));
  asgpose::ConfidenceQuantiles q;
  q.one_minus_norm = {0.0, 0.4};    // 1 - 0.8 = 0.2: F = 0.5
  q.abs_yaw = {0.0, 60.0, 90.0};    // |yaw| 30: F = 0.25
  CHECK(q.present() && near(asgpose::confidence_of(M, -30, q), 1 - (0.5 + 0.25) / 2, 1e-12));
  CHECK(near(asgpose::confidence_of(M, 95, q), 1 - (0.5 + 1.0) / 2, 1e-12));

  // asgpose.confidence_quantiles: JSON, each bad value a model error (exit 7).
  using Meta = std::map<std::string, std::string>;
  auto read = [](const std::string& v) {
    return asgpose::confidence_quantiles_from_metadata(Meta{{"asgpose.confidence_quantiles", v}});
  };
  CHECK(!asgpose::confidence_quantiles_from_metadata(Meta{}).present());
  CHECK(!read("").present());  // empty counts as absent
  const auto ok = read(
      " {\"one_minus_norm\": [0, 1e-3, 2.5E-3], \"abs_yaw\": [-0.0, 10, 80.5],\n"
      "  \"source\": \"val \\\"v5\\\" \\u00e9\\ud83d\\ude00\", \"n\": 2000, \"x\": {\"y\": [true, "
      "null, false, {}, []]}} ");
  CHECK(ok.one_minus_norm.size() == 3 && ok.one_minus_norm[1] == 1e-3 &&
        ok.one_minus_norm[2] == 2.5e-3 && ok.abs_yaw[2] == 80.5);
  // A duplicated key: the last one, as Python's json.
  CHECK(read("{\"one_minus_norm\": [5], \"abs_yaw\": [0, 1], \"one_minus_norm\": [0, 2]}")
            .one_minus_norm[1] == 2.0);
  auto rejects = [&](const std::string& v) {
    try {
      read(v);
    } catch (const asgpose::Error& e) {
      return e.code() == asgpose::ExitCode::kModelInvalid;
    }
    return false;
  };
  for (const char* v : {
           "not json", "[0, 1]", "{\"abs_yaw\": [0, 1]}", "{\"one_minus_norm\": [0, 1]}",
           "{\"one_minus_norm\": [0], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [1, 0], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [0, NaN], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [0, 1e400], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [0, true], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [0, \"1\"], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": 0.5, \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [0, 1], \"abs_yaw\": [0, 1],}",
           "{\"one_minus_norm\": [0, 1], \"abs_yaw\": [0, 1]} x",
           "{\"one_minus_norm\": [0, 01], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [0, .5], \"abs_yaw\": [0, 1]}",
           "{\"one_minus_norm\": [0, 1], \"abs_yaw\": [0, 1], \"s\": \"\\x\"}",
           "{\"one_minus_norm\": [0, 1], \"abs_yaw\": [0, 1]",
       })
    CHECK(rejects(v));
}

int main() {
  test_geometry();
  test_confidence();
  test_camera_and_landmarks();
  test_crop();
  test_metadata();
  test_tracker();
  test_smoother();
  test_exit_codes();
  if (failures) std::fprintf(stderr, "%d check(s) failed\n", failures);
  else std::printf("all checks passed\n");
  return failures ? 1 : 0;
}
