// The scene cache: a round trip gives the same arrays, counts and bounds, read from a
// mapped file; truncated, corrupted and foreign files are rejected with what is wrong.
#include <doctest/doctest.h>

#include <cstring>
#include <filesystem>
#include <string>

#include "scene_test_util.hpp"

using ooc_test::TempDir;

namespace {

std::string open_error(const std::string& path, bool verify = true) {
  try {
    ooc::open_scene_cache(path, ooc::SceneCacheOptions{verify});
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}

ooc::Scene sample_scene(const TempDir& dir, bool wide, bool attributes) {
  ooc::ObjOptions options;
  options.force_64bit_indices = wide;
  options.load_normals = attributes;
  options.load_uvs = attributes;
  return ooc::load_obj(dir.write("sample.obj",
                                 "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 5 5 -5\nvn 0 0 1\nvt 0.5 0.5\n"
                                 "f 1/1/1 2/1/1 3/1/1 4/1/1\nf 2 3 5\n"),
                       options)
      .scene;
}

void flip_byte(const std::string& path, std::uint64_t at) {
  std::string bytes = ooc_test::read_file(path);
  bytes[at] = char(bytes[at] ^ 0x10);
  std::ofstream(path, std::ios::binary).write(bytes.data(), std::streamsize(bytes.size()));
}

}  // namespace

TEST_CASE("cache: a round trip keeps arrays, counts, width and bounds, and maps the file") {
  TempDir dir;
  for (bool wide : {false, true})
    for (bool attributes : {false, true}) {
      CAPTURE(wide);
      CAPTURE(attributes);
      ooc::Scene scene = sample_scene(dir, wide, attributes);
      std::string path = dir.file("sample.oocscene");
      ooc::write_scene_cache(scene, path);
      CHECK(ooc::is_scene_cache(path));
      CHECK_FALSE(std::filesystem::exists(path + ".partial"));
      ooc::Scene back = ooc::open_scene_cache(path);
      CHECK(back.storage()->kind() == std::string("mapped-file"));
      CHECK(back.vertex_count() == scene.vertex_count());
      CHECK(back.triangle_count() == scene.triangle_count());
      CHECK(back.normal_count() == scene.normal_count());
      CHECK(back.uv_count() == scene.uv_count());
      CHECK(back.index_bytes() == scene.index_bytes());
      CHECK(back.bounds() == scene.bounds());
      CHECK(ooc_test::scene_bytes(back) == ooc_test::scene_bytes(scene));
      CHECK(std::filesystem::file_size(path) == back.layout().total_bytes);
      // Read-only: writing through the scene is refused.
      CHECK_THROWS_AS(back.mutable_positions(), std::logic_error);
      // Through load_scene, recognised by its magic whatever the extension.
      std::string renamed = dir.file("renamed.bin");
      std::filesystem::copy_file(path, renamed, std::filesystem::copy_options::overwrite_existing);
      ooc::LoadedScene loaded = ooc::load_scene(renamed);
      CHECK(loaded.kind == "cache");
      CHECK(ooc_test::scene_bytes(loaded.scene) == ooc_test::scene_bytes(scene));
    }
}

TEST_CASE("cache: load_scene writes the cache on request and returns the scene from it") {
  TempDir dir;
  std::string obj = dir.write("q.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nv nan 0 0\nf 1 2 4\n");
  ooc::SceneLoadOptions options;
  options.write_cache = dir.file("q.oocscene");
  ooc::LoadedScene first = ooc::load_scene(obj, options);
  CHECK(first.kind == "obj");
  CHECK(first.counts.skipped_vertices == 1);
  CHECK(first.counts.skipped_faces == 1);
  CHECK(first.scene.storage()->kind() == std::string("mapped-file"));
  ooc::LoadedScene second = ooc::load_scene(options.write_cache);
  CHECK(second.kind == "cache");
  CHECK(ooc_test::scene_bytes(second.scene) == ooc_test::scene_bytes(first.scene));
}

TEST_CASE("cache: truncated, corrupted, foreign and other-version files are rejected") {
  TempDir dir;
  ooc::Scene scene = sample_scene(dir, false, true);
  std::string good = dir.file("good.oocscene");
  ooc::write_scene_cache(scene, good);
  const std::string bytes = ooc_test::read_file(good);
  auto variant = [&](const std::string& name, const std::string& content) { return dir.write(name, content); };

  CHECK(open_error(good).empty());
  // Truncated at every interesting length.
  for (std::size_t n : {std::size_t(0), std::size_t(5), std::size_t(8), std::size_t(100), std::size_t(255),
                        std::size_t(256), std::size_t(300), bytes.size() - 1}) {
    CAPTURE(n);
    std::string e = open_error(variant("cut.oocscene", bytes.substr(0, n)));
    if (n < 8)
      CHECK(e.find("not an ooc scene cache") != std::string::npos);
    else
      CHECK(e.find("truncated scene cache") != std::string::npos);
    CHECK(e.find("cut.oocscene") != std::string::npos);
  }
  // Trailing bytes.
  CHECK(open_error(variant("long.oocscene", bytes + "xx")).find("2 trailing bytes") != std::string::npos);
  // A corrupted array byte: caught by the checksum (only when verifying).
  std::string p = variant("flip.oocscene", bytes);
  flip_byte(p, bytes.size() - 3);
  CHECK(open_error(p).find("array checksum mismatch") != std::string::npos);
  CHECK(open_error(p, false).empty());
  // Corrupted header fields: caught by the header checksum.
  for (std::uint64_t at : {std::uint64_t(12), std::uint64_t(24), std::uint64_t(offsetof(ooc::SceneCacheHeader, bounds)),
                           std::uint64_t(offsetof(ooc::SceneCacheHeader, payload_checksum)), std::uint64_t(250)}) {
    CAPTURE(at);
    p = variant("head.oocscene", bytes);
    flip_byte(p, at);
    CHECK(open_error(p).find("header checksum mismatch") != std::string::npos);
  }
  // Foreign files.
  CHECK(open_error(dir.write("foreign.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")).find("not an ooc scene cache") !=
        std::string::npos);
  CHECK(open_error(variant("zeros.bin", std::string(4096, '\0'))).find("not an ooc scene cache") != std::string::npos);
  CHECK(open_error(dir.file("absent.oocscene")).find("cannot open") != std::string::npos);
  // Another version with a valid header checksum: a clear version message.
  {
    ooc::SceneCacheHeader h;
    std::memcpy(&h, bytes.data(), sizeof h);
    h.version = 99;
    h.header_checksum = 0;
    h.header_checksum = ooc::scene_cache_checksum(reinterpret_cast<const std::byte*>(&h), sizeof h);
    std::string v = bytes;
    std::memcpy(&v[0], &h, sizeof h);
    CHECK(open_error(variant("v99.oocscene", v)).find("version 99") != std::string::npos);
    // A consistent header whose counts disagree with the placement.
    std::memcpy(&h, bytes.data(), sizeof h);
    h.vertex_count += 1;
    h.header_checksum = 0;
    h.header_checksum = ooc::scene_cache_checksum(reinterpret_cast<const std::byte*>(&h), sizeof h);
    std::memcpy(&v[0], &h, sizeof h);
    CHECK(open_error(variant("counts.oocscene", v)).find("array placement") != std::string::npos);
  }
  // An index out of range with a matching checksum (a buggy writer): caught by verify.
  {
    ooc::Scene bad = ooc::Scene::allocate(ooc::SceneLayout::make(3, 1));
    bad.set_index(ooc::SceneArray::indices, 2, 7);
    std::string path = dir.file("badindex.oocscene");
    ooc::write_scene_cache(bad, path);
    CHECK(open_error(path).find("out-of-range index") != std::string::npos);
  }
}

TEST_CASE("cache: the checksum is the same for any thread count and sees every byte") {
  std::vector<std::byte> data(3 * (1u << 20) + 777);
  for (std::size_t i = 0; i < data.size(); ++i) data[i] = std::byte(ooc::detail::procedural_hash(5, i, 0) & 0xFF);
  int threads = omp_get_max_threads();
  omp_set_num_threads(1);
  std::uint64_t one = ooc::scene_cache_checksum(data.data(), data.size());
  omp_set_num_threads(2);
  std::uint64_t two = ooc::scene_cache_checksum(data.data(), data.size());
  omp_set_num_threads(threads);
  CHECK(one == two);
  for (std::size_t at : {std::size_t(0), std::size_t(31), std::size_t(1u << 20), data.size() - 1}) {
    data[at] ^= std::byte(1);
    CHECK(ooc::scene_cache_checksum(data.data(), data.size()) != one);
    data[at] ^= std::byte(1);
  }
  CHECK(ooc::scene_cache_checksum(data.data(), data.size() - 1) != one);
}

TEST_CASE("cache: a writer that never finishes leaves no file behind") {
  TempDir dir;
  const std::string path = dir.file("abandoned.oocscene");
  {
    ooc::SceneCacheWriter writer(path, ooc::scene_cache_layout(3, 1));
    CHECK(std::filesystem::exists(path + ".partial"));
  }
  CHECK_FALSE(std::filesystem::exists(path + ".partial"));
  CHECK_FALSE(std::filesystem::exists(path));
  // A procedural scene whose model cannot be found fails before any file is made.
  ooc::SceneLoadOptions options;
  options.write_cache = path;
  options.procedural.data_dir = dir.file("nowhere");
  CHECK_THROWS(ooc::load_scene("builtin:shelves", options));
  CHECK_FALSE(std::filesystem::exists(path + ".partial"));
}
