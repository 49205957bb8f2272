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

}  // namespace asgpose
