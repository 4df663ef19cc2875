/// \file
/// The scene cache: a binary file that holds a scene's arrays exactly as a `SceneLayout`
/// places them, behind a 256-byte header (magic, version, byte order, counts, placement,
/// bounds, a checksum of the arrays and one of the header). Written on request, memory-
/// mapped on later runs, because parsing a 100M-triangle OBJ takes minutes. A truncated,
/// corrupted or foreign file is rejected with a message that says which, never read as
/// garbage. Format in docs/SCENES.md.
#pragma once

#include <omp.h>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <stdexcept>
#include <string>

#include "ooc/scene/aabb.hpp"
#include "ooc/scene/host_storage.hpp"
#include "ooc/scene/scene.hpp"

namespace ooc {

/// The first 256 bytes of a scene cache file (little-endian host order, checked).
struct SceneCacheHeader {
  char magic[8];                         ///< "OOCSCENE".
  std::uint32_t version;                 ///< `scene_cache_version`.
  std::uint32_t header_bytes;            ///< 256.
  std::uint32_t byte_order;              ///< 0x01020304 as written by the host.
  std::uint32_t index_bytes;             ///< 4 or 8.
  std::uint64_t vertex_count;            ///< Positions.
  std::uint64_t triangle_count;          ///< Triangles.
  std::uint64_t normal_count;            ///< Normals (0: none).
  std::uint64_t uv_count;                ///< Texture coordinates (0: none).
  std::uint64_t offsets[scene_array_count];  ///< Byte offset of each array from the file start.
  std::uint64_t sizes[scene_array_count];    ///< Bytes of each array.
  std::uint64_t file_bytes;              ///< Size of the whole file.
  float bounds[6];                       ///< Scene bounds: lo xyz, hi xyz.
  std::uint64_t payload_checksum;        ///< `scene_cache_checksum` of bytes [256, file_bytes).
  std::uint64_t header_checksum;         ///< Checksum of this header with this field zero.
  std::uint8_t reserved[256 - 8 - 16 - 32 - 96 - 8 - 24 - 16];  ///< Zero.
};
static_assert(sizeof(SceneCacheHeader) == 256, "the cache header is 256 bytes");

/// Format version this build writes and reads.
inline constexpr std::uint32_t scene_cache_version = 1;
/// Magic bytes at the start of every scene cache.
inline constexpr char scene_cache_magic[8] = {'O', 'O', 'C', 'S', 'C', 'E', 'N', 'E'};

/// How a cache is opened.
struct SceneCacheOptions {
  bool verify = true;  ///< Check the array checksum and every index (reads the whole file once).
};

namespace detail {
inline std::uint64_t mix64(std::uint64_t x) {
  x ^= x >> 33;
  x *= 0xFF51AFD7ED558CCDull;
  x ^= x >> 33;
  x *= 0xC4CEB9FE1A85EC53ull;
  return x ^ (x >> 33);
}
inline std::uint64_t hash_chunk(const std::byte* p, std::uint64_t n, std::uint64_t chunk_index) {
  // Four independent lanes over 8-byte words so the loop is not one long dependency chain.
  std::uint64_t lane[4] = {0x9E3779B97F4A7C15ull ^ chunk_index, 0xBF58476D1CE4E5B9ull, 0x94D049BB133111EBull,
                           0x2545F4914F6CDD1Dull};
  std::uint64_t i = 0;
  for (; i + 32 <= n; i += 32)
    for (int l = 0; l < 4; ++l) {
      std::uint64_t w;
      std::memcpy(&w, p + i + 8 * l, 8);
      lane[l] = (lane[l] ^ w) * 0x100000001B3ull;
      lane[l] ^= lane[l] >> 29;
    }
  std::uint64_t tail[4] = {0, 0, 0, 0};
  std::memcpy(tail, p + i, std::size_t(n - i));
  std::uint64_t h = n;
  for (int l = 0; l < 4; ++l) h = mix64(h ^ mix64(lane[l] ^ tail[l]));
  return h;
}
}  // namespace detail

/// Checksum of `n` bytes: per-MiB chunk hashes folded in order, computed in parallel; the
/// same value for any thread count.
inline std::uint64_t scene_cache_checksum(const std::byte* p, std::uint64_t n) {
  const std::uint64_t chunk = 1u << 20;
  const std::int64_t chunks = std::int64_t((n + chunk - 1) / chunk);
  std::unique_ptr<std::uint64_t[]> hashes(new std::uint64_t[std::size_t(chunks > 0 ? chunks : 1)]);
#pragma omp parallel for schedule(static)
  for (std::int64_t c = 0; c < chunks; ++c) {
    std::uint64_t begin = std::uint64_t(c) * chunk;
    std::uint64_t len = n - begin < chunk ? n - begin : chunk;
    hashes[std::size_t(c)] = detail::hash_chunk(p + begin, len, std::uint64_t(c));
  }
  std::uint64_t h = 0x6A09E667F3BCC908ull ^ n;
  for (std::int64_t c = 0; c < chunks; ++c) h = detail::mix64(h + hashes[std::size_t(c)]);
  return h;
}

/// The layout of a scene's arrays inside a cache file (after the 256-byte header).
inline SceneLayout scene_cache_layout(std::uint64_t vertices, std::uint64_t triangles, std::uint64_t normals = 0,
                                      std::uint64_t uvs = 0, bool force_64bit_indices = false) {
  return SceneLayout::make(vertices, triangles, normals, uvs, sizeof(SceneCacheHeader), force_64bit_indices);
}

/// Writes a scene cache in place: a mapped file laid out for the cache, which a generator
/// fills through `scene()` (so a scene larger than RAM goes straight to disk), then
/// `finish()` writes the header and renames the file into place.
class SceneCacheWriter {
 public:
  /// Creates `path + ".partial"` sized for `layout` (from `scene_cache_layout`).
  SceneCacheWriter(std::string path, const SceneLayout& layout) : path_(std::move(path)) {
    storage_ = MappedFileStorage::create(path_ + ".partial", layout.total_bytes);
    scene_ = Scene(storage_, layout, Aabb::empty());
  }
  /// Removes the partial file when `finish` was never reached (an exception while filling).
  ~SceneCacheWriter() {
    if (!finished_) {
      scene_ = Scene();
      storage_.reset();
      std::remove((path_ + ".partial").c_str());
    }
  }
  SceneCacheWriter(const SceneCacheWriter&) = delete;
  SceneCacheWriter& operator=(const SceneCacheWriter&) = delete;

  /// The scene to fill (positions, indices, ...; bounds via `Scene::set_bounds`).
  Scene& scene() { return scene_; }

  /// Computes the checksums, writes the header, syncs, and renames the file to its path;
  /// returns the scene, now read from the finished file.
  Scene finish() {
    const SceneLayout& l = scene_.layout();
    std::byte* base = storage_->mutable_bytes();
    SceneCacheHeader h;
    std::memset(&h, 0, sizeof h);
    std::memcpy(h.magic, scene_cache_magic, 8);
    h.version = scene_cache_version;
    h.header_bytes = sizeof(SceneCacheHeader);
    h.byte_order = 0x01020304u;
    h.index_bytes = l.index_bytes;
    h.vertex_count = l.vertex_count;
    h.triangle_count = l.triangle_count;
    h.normal_count = l.normal_count;
    h.uv_count = l.uv_count;
    for (std::uint32_t a = 0; a < scene_array_count; ++a) {
      h.offsets[a] = l.slots[a].offset;
      h.sizes[a] = l.slots[a].bytes;
    }
    h.file_bytes = l.total_bytes;
    const Aabb& b = scene_.bounds();
    const float bounds[6] = {b.lo.x, b.lo.y, b.lo.z, b.hi.x, b.hi.y, b.hi.z};
    std::memcpy(h.bounds, bounds, sizeof bounds);
    h.payload_checksum = scene_cache_checksum(base + sizeof h, l.total_bytes - sizeof h);
    h.header_checksum = scene_cache_checksum(reinterpret_cast<const std::byte*>(&h), sizeof h);
    std::memcpy(base, &h, sizeof h);
    storage_->flush();
    if (std::rename((path_ + ".partial").c_str(), path_.c_str()) != 0)
      throw std::runtime_error("ooc: " + path_ + ": cannot rename the finished cache into place");
    finished_ = true;
    return scene_;
  }

 private:
  std::string path_;
  std::shared_ptr<MappedFileStorage> storage_;
  Scene scene_;
  bool finished_ = false;
};

/// Writes `scene` to a cache file at `path` (replacing it when it exists).
inline void write_scene_cache(const Scene& scene, const std::string& path) {
  const SceneLayout& src = scene.layout();
  SceneLayout layout = scene_cache_layout(src.vertex_count, src.triangle_count, src.normal_count, src.uv_count,
                                          src.index_bytes == 8);
  SceneCacheWriter writer(path, layout);
  Scene& dst = writer.scene();
  for (std::uint32_t a = 0; a < scene_array_count; ++a) {
    const std::uint64_t bytes = src.slots[a].bytes;
    if (bytes == 0) continue;
    const std::byte* from = scene.array_bytes(SceneArray(a));
    std::byte* to = dst.mutable_array_bytes(SceneArray(a));
    const std::int64_t chunks = std::int64_t((bytes + (1u << 22) - 1) >> 22);
#pragma omp parallel for schedule(static)
    for (std::int64_t c = 0; c < chunks; ++c) {
      std::uint64_t begin = std::uint64_t(c) << 22;
      std::uint64_t len = bytes - begin < (1u << 22) ? bytes - begin : (1u << 22);
      std::memcpy(to + begin, from + begin, std::size_t(len));
    }
  }
  dst.set_bounds(scene.bounds());
  writer.finish();
}

/// True when the file at `path` starts with the scene cache magic.
inline bool is_scene_cache(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return false;
  char magic[8] = {};
  bool yes = std::fread(magic, 1, 8, f) == 8 && std::memcmp(magic, scene_cache_magic, 8) == 0;
  std::fclose(f);
  return yes;
}

/// Maps a scene cache read-only and checks it; throws std::runtime_error naming the file
/// and what is wrong (foreign, truncated, other version, corrupted header or arrays).
inline Scene open_scene_cache(const std::string& path, const SceneCacheOptions& options = {}) {
  std::shared_ptr<MappedFileStorage> storage = MappedFileStorage::open_read_only(path);
  auto fail = [&](const std::string& why) -> void {
    throw std::runtime_error("ooc: " + path + ": " + why);
  };
  const std::uint64_t size = storage->size();
  if (size < 8 || std::memcmp(storage->bytes(), scene_cache_magic, 8) != 0)
    fail("not an ooc scene cache (wrong magic)");
  if (size < sizeof(SceneCacheHeader))
    fail("truncated scene cache (" + std::to_string(size) + " bytes, the header alone needs 256)");
  SceneCacheHeader h;
  std::memcpy(&h, storage->bytes(), sizeof h);
  if (h.byte_order != 0x01020304u) fail("scene cache written with another byte order");
  if (h.version != scene_cache_version)
    fail("scene cache version " + std::to_string(h.version) + ", this build reads version " +
         std::to_string(scene_cache_version) + " (delete the file to rebuild it)");
  SceneCacheHeader zeroed = h;
  zeroed.header_checksum = 0;
  if (scene_cache_checksum(reinterpret_cast<const std::byte*>(&zeroed), sizeof zeroed) != h.header_checksum)
    fail("corrupted scene cache (header checksum mismatch)");
  if (h.index_bytes != 4 && h.index_bytes != 8) fail("corrupted scene cache (index width)");
  if (size < h.file_bytes)
    fail("truncated scene cache (" + std::to_string(size) + " bytes of " + std::to_string(h.file_bytes) + ")");
  if (size > h.file_bytes)
    fail("scene cache has " + std::to_string(size - h.file_bytes) + " trailing bytes (expected " +
         std::to_string(h.file_bytes) + ")");
  SceneLayout layout = scene_cache_layout(h.vertex_count, h.triangle_count, h.normal_count, h.uv_count, h.index_bytes == 8);
  bool same = layout.total_bytes == h.file_bytes && layout.index_bytes == h.index_bytes;
  for (std::uint32_t a = 0; a < scene_array_count; ++a)
    same = same && layout.slots[a].offset == h.offsets[a] && layout.slots[a].bytes == h.sizes[a];
  if (!same) fail("corrupted scene cache (array placement does not match the counts)");
  if (h.triangle_count == 0) fail("scene cache holds no triangles");
  const Aabb bounds{{h.bounds[0], h.bounds[1], h.bounds[2]}, {h.bounds[3], h.bounds[4], h.bounds[5]}};
  Scene scene(storage, layout, bounds);
  if (options.verify) {
    if (scene_cache_checksum(storage->bytes() + sizeof h, size - sizeof h) != h.payload_checksum)
      fail("corrupted scene cache (array checksum mismatch)");
    std::uint64_t bad = scene.first_bad_triangle();
    if (bad != no_index) fail("corrupted scene cache (triangle " + std::to_string(bad) + " has an out-of-range index)");
  }
  return scene;
}

}  // namespace ooc
