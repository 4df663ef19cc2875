// Helpers of the scene tests: a private temporary folder, files written byte for byte, and
// serial oracles over a scene's triangles.
#pragma once

#include <unistd.h>

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <ooc/scene.hpp>

namespace ooc_test {

/// A fresh folder under the system temp dir, removed with everything in it at scope end.
class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    path_ = std::filesystem::temp_directory_path() /
            ("ooc_scene_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  /// Path of `name` inside the folder.
  std::string file(const std::string& name) const { return (path_ / name).string(); }
  /// Writes `bytes` to `name` exactly; returns its path.
  std::string write(const std::string& name, const std::string& bytes) const {
    std::ofstream out(file(name), std::ios::binary);
    out.write(bytes.data(), std::streamsize(bytes.size()));
    return file(name);
  }

 private:
  std::filesystem::path path_;
};

/// Reads a whole file.
inline std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

/// Corner positions of every triangle, 9 floats each (a serial walk of the scene).
inline std::vector<float> triangle_corners(const ooc::Scene& s) {
  std::vector<float> out;
  ooc::TriangleView v = s.view();
  for (std::uint64_t t = 0; t < v.triangle_count; ++t)
    for (std::uint32_t c = 0; c < 3; ++c) {
      ooc::Vec3f p = v.corner(t, c);
      out.insert(out.end(), {p.x, p.y, p.z});
    }
  return out;
}

/// Bounds of the triangles' corners by a plain serial loop.
inline ooc::Aabb serial_bounds(const ooc::Scene& s) {
  std::vector<float> c = triangle_corners(s);
  ooc::Aabb b = ooc::Aabb::empty();
  for (std::size_t i = 0; i < c.size(); i += 3) {
    b.lo.x = std::min(b.lo.x, c[i]);
    b.lo.y = std::min(b.lo.y, c[i + 1]);
    b.lo.z = std::min(b.lo.z, c[i + 2]);
    b.hi.x = std::max(b.hi.x, c[i]);
    b.hi.y = std::max(b.hi.y, c[i + 1]);
    b.hi.z = std::max(b.hi.z, c[i + 2]);
  }
  return b;
}

/// The bytes of every array of a scene, concatenated (for bit-identity checks).
inline std::string scene_bytes(const ooc::Scene& s) {
  std::string out;
  for (std::uint32_t a = 0; a < ooc::scene_array_count; ++a) {
    const std::byte* p = s.array_bytes(ooc::SceneArray(a));
    if (p != nullptr) out.append(reinterpret_cast<const char*>(p), std::size_t(s.layout().slots[a].bytes));
  }
  return out;
}

}  // namespace ooc_test
