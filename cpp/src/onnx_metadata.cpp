// ONNX metadata_props without libprotobuf: OpenCV 4.6's dnn module parses the model but does not
// expose ModelProto.metadata_props, so we walk the protobuf wire format of the top-level message
// ourselves. Only field 14 (repeated StringStringEntryProto {1: key, 2: value}) is decoded; every
// other top-level field is skipped by its wire type, so the (large) graph is never loaded.
#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <fstream>

#include "asgpose/asgpose.hpp"

namespace asgpose {
namespace {

constexpr int kMetadataProps = 14;
constexpr int kGraph = 7;

bool read_varint(std::istream& in, uint64_t& v) {
  v = 0;
  for (int shift = 0; shift < 64; shift += 7) {
    const int c = in.get();
    if (c == EOF) return false;
    v |= static_cast<uint64_t>(c & 0x7f) << shift;
    if (!(c & 0x80)) return true;
  }
  return false;  // more than 10 bytes: not a varint
}

bool read_varint(const std::string& s, size_t& pos, uint64_t& v) {
  v = 0;
  for (int shift = 0; shift < 64; shift += 7) {
    if (pos >= s.size()) return false;
    const auto c = static_cast<unsigned char>(s[pos++]);
    v |= static_cast<uint64_t>(c & 0x7f) << shift;
    if (!(c & 0x80)) return true;
  }
  return false;
}

// Walks the fields of a serialized message in order, calling
// on_field(field, wire, value, at) -> bool (false: stop). `value` is the varint (wire 0) or the
// payload length (wire 2, payload at msg[at, at + value)); fixed64/32 come with value 0 and are
// skipped. Returns false on a malformed message (bad varint, length past the end, unknown wire
// type); a fixed field that runs past the end just ends the walk, as protobuf readers tolerate.
template <typename OnField>
bool for_each_field(const std::string& msg, OnField&& on_field) {
  size_t pos = 0;
  while (pos < msg.size()) {
    uint64_t tag = 0, v = 0;
    if (!read_varint(msg, pos, tag)) return false;
    const int wire = static_cast<int>(tag & 7), field = static_cast<int>(tag >> 3);
    if (wire == 0) {
      if (!read_varint(msg, pos, v)) return false;
      if (!on_field(field, wire, v, pos)) return true;
    } else if (wire == 2) {
      if (!read_varint(msg, pos, v) || v > msg.size() - pos) return false;
      if (!on_field(field, wire, v, pos)) return true;
      pos += v;
    } else if (wire == 1 || wire == 5) {
      if (!on_field(field, wire, uint64_t{0}, pos)) return true;
      pos += wire == 1 ? 8 : 4;
    } else {
      return false;
    }
  }
  return true;
}

// StringStringEntryProto -> (key, value); false on a malformed entry.
bool parse_entry(const std::string& msg, std::string& key, std::string& value) {
  bool ok = true;
  const bool well_formed = for_each_field(msg, [&](int field, int wire, uint64_t len, size_t at) {
    if (wire == 0) return true;
    if (wire != 2) {
      ok = false;
      return false;
    }
    if (field == 1) key.assign(msg, at, len);
    if (field == 2) value.assign(msg, at, len);
    return true;
  });
  return well_formed && ok;
}

[[noreturn]] void bad(const std::string& path, const std::string& why) {
  throw Error(ExitCode::kModelInvalid, "not a readable ONNX model: " + path + " (" + why + ")");
}

}  // namespace

namespace {
struct TopLevel {
  std::map<std::string, std::string> meta;
  uint64_t graph_offset = 0, graph_size = 0;
};

TopLevel scan_model(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) bad(path, "cannot open");
  in.seekg(0, std::ios::end);
  const auto size = static_cast<uint64_t>(in.tellg());
  in.seekg(0);
  if (size == 0) bad(path, "empty file");
  TopLevel top;
  bool saw_graph = false;
  while (true) {
    uint64_t tag = 0;
    if (!read_varint(in, tag)) bad(path, "truncated field tag");
    const int wire = static_cast<int>(tag & 7), field = static_cast<int>(tag >> 3);
    if (field == 0) bad(path, "field number 0");
    uint64_t len = 0;
    switch (wire) {
      case 0:
        if (!read_varint(in, len)) bad(path, "truncated varint");
        break;
      case 1:
        in.seekg(8, std::ios::cur);
        break;
      case 5:
        in.seekg(4, std::ios::cur);
        break;
      case 2: {
        if (!read_varint(in, len)) bad(path, "truncated length");
        const auto here = static_cast<uint64_t>(in.tellg());
        if (len > size - here) bad(path, "field runs past the end of the file");
        if (field == kMetadataProps) {
          std::string msg(len, '\0');
          in.read(msg.data(), static_cast<std::streamsize>(len));
          std::string key, value;
          if (!parse_entry(msg, key, value)) bad(path, "malformed metadata entry");
          top.meta[key] = value;
        } else {
          if (field == kGraph) {
            saw_graph = true;
            top.graph_offset = here;
            top.graph_size = len;
          }
          in.seekg(static_cast<std::streamoff>(len), std::ios::cur);
        }
        break;
      }
      default:
        bad(path, "unsupported wire type " + std::to_string(wire));
    }
    if (!in) bad(path, "truncated");
    if (static_cast<uint64_t>(in.tellg()) == size) break;
  }
  if (!saw_graph) bad(path, "no graph");
  return top;
}

// Length-delimited sub-messages of `msg` with field number `field`, in order (a malformed tail
// is ignored: what was read before it is kept).
std::vector<std::string> submessages(const std::string& msg, int field) {
  std::vector<std::string> out;
  for_each_field(msg, [&](int f, int wire, uint64_t len, size_t at) {
    if (wire == 2 && f == field) out.emplace_back(msg, at, len);
    return true;
  });
  return out;
}

// First varint field `field` of `msg`, or -1.
int64_t varint_field(const std::string& msg, int field) {
  int64_t found = -1;
  for_each_field(msg, [&](int f, int wire, uint64_t v, size_t) {
    if (wire != 0 || f != field) return true;
    found = static_cast<int64_t>(v);
    return false;
  });
  return found;
}
}  // namespace

std::map<std::string, std::string> read_onnx_metadata(const std::string& path) {
  return scan_model(path).meta;
}

std::vector<int64_t> read_onnx_input_shape(const std::string& path, const std::string& name) {
  const TopLevel top = scan_model(path);
  std::ifstream in(path, std::ios::binary);
  std::string graph(top.graph_size, '\0');
  in.seekg(static_cast<std::streamoff>(top.graph_offset));
  in.read(graph.data(), static_cast<std::streamsize>(top.graph_size));
  if (!in) bad(path, "truncated graph");
  // GraphProto.input (11) -> ValueInfoProto {1: name, 2: TypeProto {1: Tensor {2: Shape {1: Dim
  // {1: dim_value}}}}}; a symbolic dim (dim_param) reads as -1.
  for (const auto& vi : submessages(graph, 11)) {
    const auto names = submessages(vi, 1);
    if (names.empty() || names[0] != name) continue;
    std::vector<int64_t> shape;
    for (const auto& type : submessages(vi, 2))
      for (const auto& tensor : submessages(type, 1))
        for (const auto& shp : submessages(tensor, 2))
          for (const auto& dim : submessages(shp, 1)) shape.push_back(varint_field(dim, 1));
    return shape;
  }
  return {};
}

namespace {
std::string trimmed(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return {};
  return s.substr(b, s.find_last_not_of(" \t\r\n") - b + 1);
}

[[noreturn]] void bad_metadata(const std::string& key, const std::string& value,
                               const std::string& what) {
  throw Error(ExitCode::kModelInvalid,
              "bad model metadata " + key + "='" + value + "' (" + what + ")");
}

// preprocess._floats: three comma-separated numbers, each parsed whole (std::stof would take
// "0.5x" as 0.5), finite as float32 like the input they scale.
std::array<float, 3> parse3(const std::string& key, const std::string& s, bool positive) {
  const char* what = positive ? "3 positive numbers" : "3 finite numbers";
  std::array<float, 3> v{};
  int n = 0;
  for (size_t start = 0; start <= s.size();) {
    const size_t comma = std::min(s.find(',', start), s.size());
    if (n == 3) bad_metadata(key, s, what);
    const std::string t = trimmed(s.substr(start, comma - start));
    start = comma + 1;
    char* end = nullptr;
    errno = 0;
    const float x = t.empty() ? 0.0f : std::strtof(t.c_str(), &end);
    if (t.empty() || *end || errno == ERANGE || !std::isfinite(x) || (positive && !(x > 0)))
      bad_metadata(key, s, what);
    v[n++] = x;
  }
  if (n != 3) bad_metadata(key, s, what);
  return v;
}
}  // namespace

Preprocessing preprocessing_from_metadata(const std::map<std::string, std::string>& meta) {
  Preprocessing pp;
  // An empty value counts as absent, as in preprocess.spec_from_metadata.
  auto get = [&](const char* k) -> const std::string* {
    const auto it = meta.find(k);
    return it == meta.end() || it->second.empty() ? nullptr : &it->second;
  };
  // app/estimator.py input_size_from: digits only, in [kMinInputSize, kMaxInputSize].
  if (const auto* v = get("asgpose.input_size")) {
    const std::string t = trimmed(*v);
    const bool digits = !t.empty() && t.size() <= 5 &&
                        t.find_first_not_of("0123456789") == std::string::npos;
    const int size = digits ? std::stoi(t) : -1;
    if (size < kMinInputSize || size > kMaxInputSize)
      bad_metadata("asgpose.input_size", *v,
                   "an integer in " + std::to_string(kMinInputSize) + ".." +
                       std::to_string(kMaxInputSize));
    pp.input_size = size;
    pp.from_metadata = true;
  }
  // asgpose.scale is informative: the Python runtime always uses 1/255, so do we.
  // preprocess.spec_from_metadata: the colour order compares case-insensitively.
  if (const auto it = meta.find("asgpose.color_order"); it != meta.end()) {
    std::string c = it->second;
    for (char& ch : c) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
    if (c != "rgb" && c != "bgr")
      throw Error(ExitCode::kModelInvalid,
                  "bad model metadata asgpose.color_order='" + it->second + "'");
    pp.rgb = c == "rgb";
  }
  if (const auto* v = get("asgpose.mean")) pp.mean = parse3("asgpose.mean", *v, false);
  if (const auto* v = get("asgpose.std")) pp.std = parse3("asgpose.std", *v, true);
  // preprocess.spec_from_metadata: "0" or "1", absent = off.
  if (const auto it = meta.find("asgpose.flip_average"); it != meta.end()) {
    if (it->second != "0" && it->second != "1")
      throw Error(ExitCode::kModelInvalid,
                  "bad model metadata asgpose.flip_average='" + it->second + "'");
    pp.flip_average = it->second == "1";
  }
  return pp;
}

namespace {
// A strict JSON reader for asgpose.confidence_quantiles: what Python's json.loads accepts
// (without its NaN / Infinity extension, which app/estimator.py refuses too), into the few
// values the runtime reads; every other value is checked and skipped.
// What a table's value held: a list (`list`), how many values, whether one was no number.
struct TableRead {
  bool seen = false;  // the key was in the object (whatever its value)
  bool list = false, non_number = false;
  size_t count = 0;
  std::vector<double> values;
};

class Json {
 public:
  explicit Json(const std::string& s) : s_(s) {}

  // The top-level object: the lists named in `wanted` (the last of a duplicated key, as
  // Python's); every other value is checked and skipped.
  void read(const std::map<std::string, TableRead*>& wanted) {
    ws();
    expect('{');
    ws();
    if (peek() != '}') {
      while (true) {
        ws();
        const std::string key = string();
        ws();
        expect(':');
        ws();
        const auto w = wanted.find(key);
        if (w != wanted.end()) {
          TableRead& table = *w->second;
          table = TableRead{};
          table.seen = true;
          numbers(table);
        } else {
          skip(0);
        }
        ws();
        if (peek() == ',') {
          ++i_;
          continue;
        }
        break;
      }
    }
    expect('}');
    ws();
    if (i_ != s_.size()) fail("extra data after the object");
  }

  struct Fail {
    std::string why;
  };

 private:
  const std::string& s_;
  size_t i_ = 0;

  [[noreturn]] void fail(const std::string& why) { throw Fail{why}; }
  char peek() const { return i_ < s_.size() ? s_[i_] : '\0'; }
  void ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r'))
      ++i_;
  }
  void expect(char c) {
    if (peek() != c || i_ >= s_.size()) fail(std::string("expected '") + c + "'");
    ++i_;
  }

  static void utf8(uint32_t cp, std::string& out) {
    if (cp < 0x80) {
      out += static_cast<char>(cp);
    } else if (cp < 0x800) {
      out += static_cast<char>(0xC0 | (cp >> 6));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      out += static_cast<char>(0xE0 | (cp >> 12));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      out += static_cast<char>(0xF0 | (cp >> 18));
      out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }

  uint32_t hex4() {
    if (s_.size() - i_ < 4) fail("truncated \\u escape");
    uint32_t v = 0;
    for (int k = 0; k < 4; ++k) {
      const char c = s_[i_++];
      const int d = c >= '0' && c <= '9'   ? c - '0'
                    : c >= 'a' && c <= 'f' ? c - 'a' + 10
                    : c >= 'A' && c <= 'F' ? c - 'A' + 10
                                           : -1;
      if (d < 0) fail("bad \\u escape");
      v = v * 16 + static_cast<uint32_t>(d);
    }
    return v;
  }

  // A string, escapes decoded (keys are compared decoded, as Python does).
  std::string string() {
    expect('"');
    std::string out;
    while (true) {
      if (i_ >= s_.size()) fail("unterminated string");
      const char c = s_[i_++];
      if (c == '"') return out;
      if (static_cast<unsigned char>(c) < 0x20) fail("control character in a string");
      if (c != '\\') {
        out += c;
        continue;
      }
      if (i_ >= s_.size()) fail("unterminated string");
      const char e = s_[i_++];
      switch (e) {
        case '"': out += '"'; break;
        case '\\': out += '\\'; break;
        case '/': out += '/'; break;
        case 'b': out += '\b'; break;
        case 'f': out += '\f'; break;
        case 'n': out += '\n'; break;
        case 'r': out += '\r'; break;
        case 't': out += '\t'; break;
        case 'u': {
          uint32_t cp = hex4();
          // A surrogate pair is one code point; a lone surrogate is kept as Python keeps it.
          if (cp >= 0xD800 && cp < 0xDC00 && s_.compare(i_, 2, "\\u") == 0) {
            const size_t at = i_;
            i_ += 2;
            const uint32_t lo = hex4();
            if (lo >= 0xDC00 && lo < 0xE000)
              cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
            else
              i_ = at;
          }
          utf8(cp, out);
          break;
        }
        default: fail("bad escape in a string");
      }
    }
  }

  // A JSON number: -?(0|[1-9][0-9]*)(.[0-9]+)?([eE][+-]?[0-9]+)?; false when there is none.
  bool number(double& v) {
    const size_t start = i_;
    auto digits = [&] {
      const size_t b = i_;
      while (i_ < s_.size() && s_[i_] >= '0' && s_[i_] <= '9') ++i_;
      return i_ - b;
    };
    if (peek() == '-') ++i_;
    if (peek() == '0') {
      ++i_;
    } else if (digits() == 0) {
      i_ = start;
      return false;
    }
    if (peek() == '.') {
      ++i_;
      if (digits() == 0) fail("bad number");
    }
    if (peek() == 'e' || peek() == 'E') {
      ++i_;
      if (peek() == '+' || peek() == '-') ++i_;
      if (digits() == 0) fail("bad number");
    }
    // Python's float() of the same text: the correctly rounded double (or inf, refused later).
    v = std::strtod(s_.substr(start, i_ - start).c_str(), nullptr);
    return true;
  }

  // A list of numbers into `out` (any other value is checked, skipped and noted in `out`).
  void numbers(TableRead& out) {
    if (peek() != '[') {
      skip(0);
      return;
    }
    out.list = true;
    ++i_;
    ws();
    if (peek() != ']') {
      while (true) {
        ws();
        double v = 0;
        ++out.count;
        if (number(v)) {
          out.values.push_back(v);
        } else {
          out.non_number = true;
          skip(1);
        }
        ws();
        if (peek() == ',') {
          ++i_;
          continue;
        }
        break;
      }
    }
    expect(']');
  }

  // Any JSON value, checked and skipped. Nesting is bounded (Python's parser has a
  // recursion limit too), so a hostile file cannot exhaust the stack.
  void skip(int depth) {
    if (depth > 500) fail("nested too deeply");
    ws();
    const char c = peek();
    if (c == '"') {
      string();
    } else if (c == '{' || c == '[') {
      const char close = c == '{' ? '}' : ']';
      ++i_;
      ws();
      if (peek() == close) {
        ++i_;
        return;
      }
      while (true) {
        ws();
        if (c == '{') {
          string();
          ws();
          expect(':');
        }
        skip(depth + 1);
        ws();
        if (peek() == ',') {
          ++i_;
          continue;
        }
        break;
      }
      expect(close);
    } else if (s_.compare(i_, 4, "true") == 0 || s_.compare(i_, 4, "null") == 0) {
      i_ += 4;
    } else if (s_.compare(i_, 5, "false") == 0) {
      i_ += 5;
    } else {
      double v = 0;
      if (!number(v)) fail("not a JSON value");
    }
  }
};

// app/estimator.py _table, checked in its order: >= 2 finite numbers, nondecreasing.
std::vector<double> checked_table(const TableRead& t, const std::string& name) {
  if (!t.list || t.count < 2) throw Json::Fail{"'" + name + "' must be a list of at least 2 numbers"};
  if (t.non_number) throw Json::Fail{"'" + name + "' must hold numbers only"};
  for (double v : t.values)
    if (!std::isfinite(v)) throw Json::Fail{"'" + name + "' must hold finite numbers"};
  for (size_t k = 1; k < t.values.size(); ++k)
    if (t.values[k] < t.values[k - 1]) throw Json::Fail{"'" + name + "' must be nondecreasing"};
  return t.values;
}
}  // namespace

ConfidenceQuantiles confidence_quantiles_from_metadata(
    const std::map<std::string, std::string>& meta) {
  ConfidenceQuantiles q;
  const auto it = meta.find("asgpose.confidence_quantiles");
  if (it == meta.end() || it->second.empty()) return q;  // absent: the mean column norm
  try {
    TableRead norm, yaw, res;
    Json(it->second).read({{"one_minus_norm", &norm}, {"abs_yaw", &yaw}, {"points_residual", &res}});
    q.one_minus_norm = checked_table(norm, "one_minus_norm");
    q.abs_yaw = checked_table(yaw, "abs_yaw");
    if (res.seen) q.points_residual = checked_table(res, "points_residual");
  } catch (const Json::Fail& f) {
    // The value is a few kB: the message names the key and the fault, not the value.
    throw Error(ExitCode::kModelInvalid,
                "bad model metadata asgpose.confidence_quantiles (" + f.why + ")");
  }
  return q;
}

std::vector<cv::Vec3d> points_template_from_metadata(
    const std::map<std::string, std::string>& meta) {
  std::vector<cv::Vec3d> X;
  const auto it = meta.find("asgpose.points_template");
  if (it == meta.end() || it->second.empty()) return X;  // absent: no points head in use
  try {
    TableRead xyz;
    Json(it->second).read({{"xyz", &xyz}});
    // app/estimator.py points_template_from_metadata, checked in its order.
    if (!xyz.list || xyz.count < 12 || xyz.count % 3)
      throw Json::Fail{"'xyz' must be a list of 3 K numbers, K >= 4"};
    if (xyz.non_number) throw Json::Fail{"'xyz' must hold numbers only"};
    for (double v : xyz.values)
      if (!std::isfinite(v)) throw Json::Fail{"'xyz' must hold finite numbers"};
    for (size_t k = 0; k < xyz.values.size(); k += 3)
      X.emplace_back(xyz.values[k], xyz.values[k + 1], xyz.values[k + 2]);
    // The fit solves with Xc^T Xc: a flat template has no solution.
    cv::Mat m(static_cast<int>(X.size()), 3, CV_64F);
    cv::Vec3d mean(0, 0, 0);
    for (const auto& p : X) mean += p * (1.0 / static_cast<double>(X.size()));
    for (int r = 0; r < m.rows; ++r)
      for (int c = 0; c < 3; ++c) m.at<double>(r, c) = X[static_cast<size_t>(r)][c] - mean[c];
    cv::Mat w;
    cv::SVD::compute(m, w, cv::SVD::NO_UV);
    if (w.at<double>(2) <= 1e-9 * std::max(w.at<double>(0), 1e-300))
      throw Json::Fail{"'xyz' points must not lie in one plane"};
  } catch (const Json::Fail& f) {
    throw Error(ExitCode::kModelInvalid,
                "bad model metadata asgpose.points_template (" + f.why + ")");
  }
  return X;
}

}  // namespace asgpose
