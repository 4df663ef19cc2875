/// \file
/// Strict OBJ ingest. tinyobjloader parses the faces (LoadObjWithCallback streams them,
/// with raw indices), ooc checks what it gets, because tinyobjloader alone reads NaN and
/// inf as 0, keeps out-of-range faces and reports success on a binary file. Policy
/// (docs/SCENES.md): unreadable, not text, or no triangles -> one exception naming the file
/// (and line); a vertex with a NaN, infinite or unreadable coordinate -> skipped and
/// counted, and so is every face that uses it; a face with a zero or out-of-range index ->
/// skipped and counted; degenerate but finite triangles kept. Polygons are triangulated by
/// ear clipping (concave ones correctly), negative indices resolved against the vertices
/// read so far.
#pragma once

// Debian's libtinyobjloader is built with float coordinates (real_t = float) while its
// CMake package exports TINYOBJLOADER_USE_DOUBLE, which would declare callbacks that take
// doubles: every coordinate would arrive as garbage. Declare what the library really is;
// `detail::check_tinyobj_abi` verifies it at run time.
#ifdef TINYOBJLOADER_USE_DOUBLE
#undef TINYOBJLOADER_USE_DOUBLE
#endif
#include <tiny_obj_loader.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/scene/aabb.hpp"
#include "ooc/scene/scene.hpp"
#include "ooc/scene/triangulate.hpp"

namespace ooc {

/// What OBJ ingest keeps besides positions and triangle indices.
struct ObjOptions {
  bool load_normals = false;         ///< Keep `vn` normals and per-corner normal indices (when the file has them).
  bool load_uvs = false;             ///< Keep `vt` coordinates and per-corner uv indices (when the file has them).
  bool force_64bit_indices = false;  ///< Store 64-bit indices even when 32 bits fit (tests of the wide path).
};

/// A loaded OBJ scene with what ingest skipped.
struct ObjScene {
  Scene scene;          ///< The kept triangles.
  IngestCounts counts;  ///< Skipped vertices and faces.
};

namespace detail {

/// Splits a file into lines exactly as tinyobjloader does (LF, CRLF and lone CR all end a
/// line), in large chunks; strips a UTF-8 byte order mark; rejects bytes no text file has.
class ObjLineReader {
 public:
  explicit ObjLineReader(const std::string& path) : path_(path), file_(std::fopen(path.c_str(), "rb")) {
    if (file_ == nullptr) throw std::runtime_error("ooc: " + path + ": cannot open (" + std::strerror(errno) + ")");
    buffer_.resize(1 << 20);
  }
  ~ObjLineReader() {
    if (file_ != nullptr) std::fclose(file_);
  }
  ObjLineReader(const ObjLineReader&) = delete;
  ObjLineReader& operator=(const ObjLineReader&) = delete;

  /// Reads the next line into `line` (without its end); false at the end of the file.
  bool next(std::string& line) {
    line.clear();
    bool any = false;
    for (;;) {
      if (pos_ == end_ && !refill()) {
        if (any) ++line_number_;
        return any;
      }
      if (pending_cr_) {  // the LF of a CRLF belongs to the line already returned
        pending_cr_ = false;
        if (buffer_[pos_] == '\n') {
          ++pos_;
          continue;
        }
      }
      // Scan to the end of the line in this chunk, checking for bytes no text file has.
      const char* begin = buffer_.data() + pos_;
      const char* stop = buffer_.data() + end_;
      const char* p = begin;
      while (p < stop) {
        const unsigned char u = static_cast<unsigned char>(*p);
        if (u >= 0x20 && u != 0x7F) {
          ++p;
          continue;
        }
        if (u == '\t' || u == '\v' || u == '\f') {
          ++p;
          continue;
        }
        if (u == '\n' || u == '\r') break;
        line.append(begin, p);
        char hex[8];
        std::snprintf(hex, sizeof hex, "0x%02X", u);
        throw std::runtime_error("ooc: " + path_ + ":" + std::to_string(line_number_ + 1) +
                                 ": not a text file (byte " + hex + ")");
      }
      line.append(begin, p);
      any = any || p > begin;
      pos_ = std::size_t(p - buffer_.data());
      if (p < stop) {  // a line end
        pending_cr_ = *p == '\r';
        ++pos_;
        ++line_number_;
        return true;
      }
    }
  }
  /// Line number of the line last returned (1-based).
  std::uint64_t line_number() const { return line_number_; }
  /// Bytes read so far.
  std::uint64_t bytes_read() const { return bytes_; }
  /// True when the file started with a UTF-8 byte order mark.
  bool had_bom() const { return bom_; }

 private:
  bool refill() {
    std::size_t got = std::fread(buffer_.data(), 1, buffer_.size(), file_);
    if (got == 0) {
      if (std::ferror(file_)) throw std::runtime_error("ooc: " + path_ + ": read error (" + std::strerror(errno) + ")");
      return false;
    }
    pos_ = 0;
    end_ = got;
    if (bytes_ == 0 && got >= 3 && std::memcmp(buffer_.data(), "\xEF\xBB\xBF", 3) == 0) {
      pos_ = 3;
      bom_ = true;
    }
    bytes_ += got;
    return true;
  }

  std::string path_;
  std::FILE* file_;
  std::vector<char> buffer_;
  std::size_t pos_ = 0, end_ = 0;
  std::uint64_t bytes_ = 0;
  std::uint64_t line_number_ = 0;
  bool pending_cr_ = false;
  bool bom_ = false;
};

/// Kind of an OBJ line as tinyobjloader dispatches on it.
enum class ObjLineKind { vertex, face, other };

inline ObjLineKind classify_obj_line(const std::string& line, std::size_t& body) {
  std::size_t i = line.find_first_not_of(" \t");
  if (i == std::string::npos || i + 1 >= line.size()) return ObjLineKind::other;
  bool space = line[i + 1] == ' ' || line[i + 1] == '\t';
  body = i + 2;
  if (line[i] == 'v' && space) return ObjLineKind::vertex;
  if (line[i] == 'f' && space) return ObjLineKind::face;
  return ObjLineKind::other;
}

/// Checks one coordinate token: nullptr when it is a decimal number finite in float,
/// else why not.
inline const char* check_coordinate(const char* begin, const char* end) {
  // Decimal grammar only: [+-] digits [. digits] [(e|E) [+-] digits]; strtod alone would
  // also take hex and "nan", which tinyobjloader reads as 0.
  const char* p = begin;
  if (p < end && (*p == '+' || *p == '-')) ++p;
  const char* digits = p;
  while (p < end && *p == '0') ++p;
  const char* significant = p;
  while (p < end && *p >= '0' && *p <= '9') ++p;
  const long integer_digits = long(p - significant);  // without leading zeros
  bool mantissa = p > digits;
  if (p < end && *p == '.') {
    ++p;
    const char* frac = p;
    while (p < end && *p >= '0' && *p <= '9') ++p;
    mantissa = mantissa || p > frac;
  }
  if (!mantissa) {
    std::string word(begin, end);
    for (char& ch : word) ch = char(std::tolower(static_cast<unsigned char>(ch)));
    if (word.find("nan") != std::string::npos || word.find("inf") != std::string::npos) return "non-finite coordinate";
    return "unreadable coordinate";
  }
  long exponent = 0;
  if (p < end && (*p == 'e' || *p == 'E')) {
    ++p;
    bool negative = p < end && *p == '-';
    if (p < end && (*p == '+' || *p == '-')) ++p;
    const char* exp = p;
    while (p < end && *p >= '0' && *p <= '9') {
      if (exponent < 100000) exponent = exponent * 10 + (*p - '0');
      ++p;
    }
    if (p == exp) return "unreadable coordinate";
    if (negative) exponent = -exponent;
  }
  if (p != end) return "unreadable coordinate";
  // Below 10^38 the value is finite in float (FLT_MAX ~ 3.4e38): skip the slow strtof.
  if (integer_digits + exponent <= 38) return nullptr;
  std::string token(begin, end);
  float f = std::strtof(token.c_str(), nullptr);
  if (!std::isfinite(f)) return "coordinate out of float range";
  return nullptr;
}

/// Checks the three coordinates of a `v` line body; nullptr when good.
inline const char* check_vertex_line(const std::string& line, std::size_t body) {
  std::size_t i = body;
  int count = 0;
  while (count < 3) {
    i = line.find_first_not_of(" \t", i);
    if (i == std::string::npos) return "fewer than 3 coordinates";
    std::size_t e = line.find_first_of(" \t", i);
    if (e == std::string::npos) e = line.size();
    if (const char* why = check_coordinate(line.data() + i, line.data() + e)) return why;
    i = e;
    ++count;
  }
  return nullptr;
}

/// Makes sure the tinyobjloader library agrees with the header on the coordinate type.
inline void check_tinyobj_abi() {
  static const bool ok = [] {
    std::istringstream in("v 0.5 -2 8\n");
    float got[3] = {0, 0, 0};
    tinyobj::callback_t cb;
    cb.vertex_cb = [](void* user, tinyobj::real_t x, tinyobj::real_t y, tinyobj::real_t z, tinyobj::real_t) {
      float* g = static_cast<float*>(user);
      g[0] = float(x);
      g[1] = float(y);
      g[2] = float(z);
    };
    std::string warn, err;
    tinyobj::LoadObjWithCallback(in, cb, got, nullptr, &warn, &err);
    return got[0] == 0.5f && got[1] == -2.0f && got[2] == 8.0f;
  }();
  if (!ok)
    throw std::runtime_error(
        "ooc: the tinyobjloader library and header disagree on the coordinate type (TINYOBJLOADER_USE_DOUBLE)");
}

/// State of one ingest, shared with the tinyobjloader callbacks.
struct ObjIngest {
  const ObjOptions* options = nullptr;
  std::uint64_t total_vertices = 0;         // `v` lines in the file (from the pre-scan)
  std::vector<std::uint64_t> bad_vertices;  // ordinals of skipped `v` lines, ascending
  std::uint64_t vertices_seen = 0;          // `v` lines handed over so far
  std::uint64_t normals_seen = 0, uvs_seen = 0;
  std::vector<float> positions;
  std::vector<float> normals, uvs;
  std::vector<std::uint32_t> indices, normal_indices, uv_indices;
  IngestCounts counts;
  std::uint64_t first_bad_face = no_index;  // ordinal of the first skipped face
  const char* first_bad_face_why = nullptr;
  bool tinyobj_nonfinite = false;
  // scratch
  std::vector<std::uint64_t> corner_vertices;
  std::vector<Vec3f> corner_positions;
  std::vector<std::uint32_t> corner_triangles;
  TriangulateScratch scratch;

  bool is_bad(std::uint64_t v) const { return std::binary_search(bad_vertices.begin(), bad_vertices.end(), v); }
  std::uint64_t kept_index(std::uint64_t v) const {
    return v - std::uint64_t(std::lower_bound(bad_vertices.begin(), bad_vertices.end(), v) - bad_vertices.begin());
  }
  // OBJ index -> 0-based ordinal; `seen` resolves negative (relative) indices, `limit`
  // bounds positive ones. Returns no_index when zero or out of range.
  static std::uint64_t resolve(int raw, std::uint64_t seen, std::uint64_t limit) {
    if (raw > 0) return std::uint64_t(raw) <= limit ? std::uint64_t(raw) - 1 : no_index;
    if (raw < 0) {
      std::uint64_t back = std::uint64_t(-std::int64_t(raw));
      return back <= seen ? seen - back : no_index;
    }
    return no_index;
  }

  void vertex(float x, float y, float z) {
    std::uint64_t k = vertices_seen++;
    if (is_bad(k)) return;
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) tinyobj_nonfinite = true;
    positions.insert(positions.end(), {x, y, z});
  }

  void face(const tinyobj::index_t* idx, int n) {
    std::uint64_t ordinal = counts.faces++;
    auto skip = [&](const char* why) {
      ++counts.skipped_faces;
      if (first_bad_face == no_index) {
        first_bad_face = ordinal;
        first_bad_face_why = why;
      }
    };
    if (n < 3) return skip("face with fewer than 3 vertices");
    corner_vertices.resize(std::size_t(n));
    bool forward = false;
    for (int c = 0; c < n; ++c) {
      std::uint64_t v = resolve(idx[c].vertex_index, vertices_seen, total_vertices);
      if (v == no_index) return skip(idx[c].vertex_index == 0 ? "zero vertex index" : "vertex index out of range");
      if (is_bad(v)) return skip("face uses a skipped vertex");
      forward = forward || v >= vertices_seen;
      corner_vertices[std::size_t(c)] = kept_index(v);
    }
    // Triangulate (a forward reference has no position yet: fan it).
    corner_triangles.clear();
    if (n == 3) {
      corner_triangles.insert(corner_triangles.end(), {0u, 1u, 2u});
    } else {
      ++counts.polygons_split;
      if (forward) {
        for (int c = 1; c + 1 < n; ++c) corner_triangles.insert(corner_triangles.end(), {0u, std::uint32_t(c), std::uint32_t(c + 1)});
      } else {
        corner_positions.resize(std::size_t(n));
        for (int c = 0; c < n; ++c) {
          const float* p = &positions[3 * corner_vertices[std::size_t(c)]];
          corner_positions[std::size_t(c)] = {p[0], p[1], p[2]};
        }
        triangulate_polygon(corner_positions.data(), std::uint32_t(n), corner_triangles, scratch);
      }
    }
    for (std::uint32_t corner : corner_triangles) {
      indices.push_back(std::uint32_t(corner_vertices[corner]));
      if (options->load_normals) {
        std::uint64_t vn = resolve(idx[corner].normal_index, normals_seen, std::numeric_limits<std::uint64_t>::max());
        normal_indices.push_back(vn == no_index || vn >= 0xFFFFFFFFull ? 0xFFFFFFFFu : std::uint32_t(vn));
      }
      if (options->load_uvs) {
        std::uint64_t vt = resolve(idx[corner].texcoord_index, uvs_seen, std::numeric_limits<std::uint64_t>::max());
        uv_indices.push_back(vt == no_index || vt >= 0xFFFFFFFFull ? 0xFFFFFFFFu : std::uint32_t(vt));
      }
    }
  }
};

/// Line number of the `ordinal`-th face line of `path` (0 when not found).
inline std::uint64_t line_of_face(const std::string& path, std::uint64_t ordinal) {
  ObjLineReader reader(path);
  std::string line;
  std::uint64_t faces = 0;
  while (reader.next(line)) {
    std::size_t body = 0;
    if (classify_obj_line(line, body) == ObjLineKind::face && faces++ == ordinal) return reader.line_number();
  }
  return 0;
}

}  // namespace detail

/// Loads an OBJ file by the strict policy above. Throws std::runtime_error naming the file
/// (and the line where one is known) when it cannot be read, is not text, or keeps no
/// triangle. Peak host memory is about twice the kept arrays (parse buffers, then the scene).
inline ObjScene load_obj(const std::string& path, const ObjOptions& options = {}) {
  detail::check_tinyobj_abi();
  detail::ObjIngest ingest;
  ingest.options = &options;
  std::string first_vertex_problem;
  std::uint64_t v_lines = 0, f_lines = 0, reader_faces = 0;
  bool bom = false;

  // Pre-scan: reject binary files, count `v` lines, and find the non-finite or unreadable
  // coordinates tinyobjloader would silently read as 0.
  {
    detail::ObjLineReader reader(path);
    std::string line;
    while (reader.next(line)) {
      std::size_t body = 0;
      const detail::ObjLineKind kind = detail::classify_obj_line(line, body);
      if (kind == detail::ObjLineKind::face) ++reader_faces;
      if (kind != detail::ObjLineKind::vertex) continue;
      if (const char* why = detail::check_vertex_line(line, body)) {
        ingest.bad_vertices.push_back(v_lines);
        if (first_vertex_problem.empty())
          first_vertex_problem = path + ":" + std::to_string(reader.line_number()) + ": vertex skipped (" + why + ")";
      }
      ++v_lines;
    }
    bom = reader.had_bom();
    f_lines = reader_faces;
  }
  ingest.total_vertices = v_lines;
  // tinyobjloader numbers vertices with an int, and ingest keeps 32-bit indices.
  if (v_lines > 0x7FFFFFFFull)
    throw std::runtime_error("ooc: " + path + ": " + std::to_string(v_lines) +
                             " vertices; OBJ ingest reads at most 2147483647 (tinyobjloader's int indices)");
  // Reserve from the counts (triangles: one per face; polygons grow it), so the parse
  // buffers do not double their way up.
  ingest.positions.reserve(std::size_t(3 * (v_lines - ingest.bad_vertices.size())));
  ingest.indices.reserve(std::size_t(3 * f_lines));
  ingest.counts.skipped_vertices = ingest.bad_vertices.size();

  // Parse: tinyobjloader streams vertices and faces (raw indices) to the callbacks.
  {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw std::runtime_error("ooc: " + path + ": cannot open");
    if (bom) in.seekg(3);
    tinyobj::callback_t cb;
    cb.vertex_cb = [](void* user, tinyobj::real_t x, tinyobj::real_t y, tinyobj::real_t z, tinyobj::real_t) {
      static_cast<detail::ObjIngest*>(user)->vertex(float(x), float(y), float(z));
    };
    cb.index_cb = [](void* user, tinyobj::index_t* idx, int n) { static_cast<detail::ObjIngest*>(user)->face(idx, n); };
    if (options.load_normals)
      cb.normal_cb = [](void* user, tinyobj::real_t x, tinyobj::real_t y, tinyobj::real_t z) {
        auto* s = static_cast<detail::ObjIngest*>(user);
        s->normals.insert(s->normals.end(), {float(x), float(y), float(z)});
        ++s->normals_seen;
      };
    if (options.load_uvs)
      cb.texcoord_cb = [](void* user, tinyobj::real_t x, tinyobj::real_t y, tinyobj::real_t) {
        auto* s = static_cast<detail::ObjIngest*>(user);
        s->uvs.insert(s->uvs.end(), {float(x), float(y)});
        ++s->uvs_seen;
      };
    std::string warn, err;
    bool ok = tinyobj::LoadObjWithCallback(in, cb, &ingest, nullptr, &warn, &err);
    if (!ok) throw std::runtime_error("ooc: " + path + ": " + (err.empty() ? std::string("parse error") : err));
    if (ingest.vertices_seen != v_lines || ingest.tinyobj_nonfinite)
      throw std::runtime_error("ooc: " + path + ": internal error: pre-scan and tinyobjloader disagree on vertices");
  }

  // Report where the first skip happened.
  IngestCounts& counts = ingest.counts;
  if (!first_vertex_problem.empty()) {
    counts.first_problem = first_vertex_problem;
  } else if (ingest.first_bad_face != no_index) {
    counts.first_problem = path + ":" + std::to_string(detail::line_of_face(path, ingest.first_bad_face)) +
                           ": face skipped (" + ingest.first_bad_face_why + ")";
  }
  const std::uint64_t triangles = ingest.indices.size() / 3;
  if (triangles == 0) {
    std::string where = counts.first_problem.empty() ? std::string() : " (first problem: " + counts.first_problem + ")";
    throw std::runtime_error("ooc: " + path + ": no triangles (" + std::to_string(v_lines) + " vertex lines, " +
                             std::to_string(counts.faces) + " faces, " + std::to_string(counts.skipped_faces) +
                             " skipped)" + where);
  }

  // Build the scene: only the arrays asked for and present.
  const std::uint64_t vertices = ingest.positions.size() / 3;
  const std::uint64_t normals = options.load_normals ? ingest.normals.size() / 3 : 0;
  const std::uint64_t uvs = options.load_uvs ? ingest.uvs.size() / 2 : 0;
  SceneLayout layout = SceneLayout::make(vertices, triangles, normals, uvs, 0, options.force_64bit_indices);
  ObjScene result{Scene::allocate(layout), counts};
  Scene& scene = result.scene;
  std::memcpy(scene.mutable_positions(), ingest.positions.data(), vertices * 12);
  std::vector<float>().swap(ingest.positions);
  auto put_indices = [&](SceneArray a, std::vector<std::uint32_t>& src, std::uint64_t limit) {
    // A normal or uv index past the end (only known now) means the corner has none.
    if (a != SceneArray::indices)
      for (std::uint32_t& i : src)
        if (i >= limit) i = 0xFFFFFFFFu;
    if (layout.index_bytes == 4) {
      std::memcpy(scene.mutable_array_bytes(a), src.data(), src.size() * 4);
    } else {
      for (std::size_t i = 0; i < src.size(); ++i)
        scene.set_index(a, i, src[i] == 0xFFFFFFFFu ? no_index : std::uint64_t(src[i]));
    }
  };
  put_indices(SceneArray::indices, ingest.indices, vertices);
  if (normals > 0) {
    std::memcpy(scene.mutable_array_bytes(SceneArray::normals), ingest.normals.data(), normals * 12);
    put_indices(SceneArray::normal_indices, ingest.normal_indices, normals);
  }
  if (uvs > 0) {
    std::memcpy(scene.mutable_array_bytes(SceneArray::uvs), ingest.uvs.data(), uvs * 8);
    put_indices(SceneArray::uv_indices, ingest.uv_indices, uvs);
  }
  scene.set_bounds(scene.compute_bounds());
  return result;
}

}  // namespace ooc
