/// \file
/// The triangle scene: only what the scene requires. Positions (three floats a vertex) and
/// triangle indices (three a triangle, 32-bit when every count fits, 64-bit otherwise) are
/// always there; normals and texture coordinates only when the scene has them and the
/// caller asked. Every array is a plain range inside one host storage block (memory or a
/// mapped file), at offsets given by a `SceneLayout`, so kernels and the pager see
/// pointer + count and nothing else.
#pragma once

#include <omp.h>

#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>

#include "ooc/config.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/scene/host_storage.hpp"

namespace ooc {

/// The arrays a scene may hold, in the order the layout places them.
enum class SceneArray : std::uint32_t {
  positions = 0,       ///< 3 floats per vertex.
  indices = 1,         ///< 3 vertex indices per triangle.
  normals = 2,         ///< 3 floats per normal (optional).
  normal_indices = 3,  ///< 3 normal indices per triangle (optional; `no_index` where a corner has none).
  uvs = 4,             ///< 2 floats per texture coordinate (optional).
  uv_indices = 5,      ///< 3 uv indices per triangle (optional; `no_index` where a corner has none).
};

/// Number of `SceneArray` kinds.
inline constexpr std::uint32_t scene_array_count = 6;

/// Index value of a corner that has no normal or uv.
inline constexpr std::uint64_t no_index = ~std::uint64_t(0);

/// Largest vertex (or normal, uv) count whose indices are stored in 32 bits; the 32-bit
/// all-ones value stays free for `no_index`.
inline constexpr std::uint64_t max_count_for_32bit_indices = 0xFFFFFFFFull;

/// Where one array lives inside the storage block.
struct ArraySlot {
  std::uint64_t offset = 0;  ///< Byte offset from the start of the storage block.
  std::uint64_t bytes = 0;   ///< Bytes of the array (0 when absent).
};

/// Counts, index width and array placement of a scene; the same in memory and in a cache file.
struct SceneLayout {
  std::uint64_t vertex_count = 0;    ///< Positions.
  std::uint64_t triangle_count = 0;  ///< Triangles.
  std::uint64_t normal_count = 0;    ///< Normals (0: none stored).
  std::uint64_t uv_count = 0;        ///< Texture coordinates (0: none stored).
  std::uint32_t index_bytes = 4;     ///< 4 or 8: width of every index array.
  ArraySlot slots[scene_array_count];  ///< Placement of each `SceneArray`.
  std::uint64_t total_bytes = 0;     ///< End of the last array, from the start of the block.

  /// The slot of array `a`.
  const ArraySlot& slot(SceneArray a) const { return slots[std::uint32_t(a)]; }

  /// Lays out the arrays one after the other from `base_offset`, each 64-byte aligned.
  /// Indices are 32-bit when every count fits (`force_64bit_indices` overrides, for tests).
  static SceneLayout make(std::uint64_t vertices, std::uint64_t triangles, std::uint64_t normals = 0,
                          std::uint64_t uvs = 0, std::uint64_t base_offset = 0, bool force_64bit_indices = false) {
    SceneLayout l;
    l.vertex_count = vertices;
    l.triangle_count = triangles;
    l.normal_count = normals;
    l.uv_count = uvs;
    bool wide = force_64bit_indices || vertices > max_count_for_32bit_indices ||
                normals > max_count_for_32bit_indices || uvs > max_count_for_32bit_indices;
    l.index_bytes = wide ? 8 : 4;
    const std::uint64_t sizes[scene_array_count] = {
        vertices * 12, triangles * 3 * l.index_bytes, normals * 12, normals > 0 ? triangles * 3 * l.index_bytes : 0,
        uvs * 8,       uvs > 0 ? triangles * 3 * l.index_bytes : 0};
    std::uint64_t at = base_offset;
    for (std::uint32_t a = 0; a < scene_array_count; ++a) {
      at = (at + 63) / 64 * 64;
      l.slots[a] = ArraySlot{sizes[a] > 0 ? at : 0, sizes[a]};
      at += sizes[a];
    }
    l.total_bytes = at;
    return l;
  }
};

/// The POD view of a scene's geometry that kernels and host loops read: positions and
/// indices as plain pointers.
struct TriangleView {
  const float* positions = nullptr;  ///< 3 floats per vertex.
  const void* indices = nullptr;     ///< 3 indices per triangle, `index_bytes` wide.
  std::uint64_t vertex_count = 0;    ///< Vertices.
  std::uint64_t triangle_count = 0;  ///< Triangles.
  std::uint32_t index_bytes = 4;     ///< 4 or 8.

  /// Vertex index of corner `corner` (0..2) of triangle `tri`.
  OOC_HD std::uint64_t vertex_index(std::uint64_t tri, std::uint32_t corner) const {
    return index_bytes == 4 ? std::uint64_t(static_cast<const std::uint32_t*>(indices)[3 * tri + corner])
                            : static_cast<const std::uint64_t*>(indices)[3 * tri + corner];
  }
  /// Position of vertex `v`.
  OOC_HD Vec3f vertex(std::uint64_t v) const { return {positions[3 * v], positions[3 * v + 1], positions[3 * v + 2]}; }
  /// Corner `corner` of triangle `tri`.
  OOC_HD Vec3f corner(std::uint64_t tri, std::uint32_t corner) const { return vertex(vertex_index(tri, corner)); }
  /// Box of triangle `tri`.
  OOC_HD Aabb triangle_bounds(std::uint64_t tri) const {
    Aabb b = Aabb::empty();
    for (std::uint32_t c = 0; c < 3; ++c) b.grow(corner(tri, c));
    return b;
  }
};

/// A triangle scene: a layout over one shared host storage block, plus its bounds. Copies
/// share the storage.
class Scene {
 public:
  /// An empty scene (no storage).
  Scene() = default;
  /// A scene over `storage` laid out by `layout`; `bounds` are the bounds of the triangles'
  /// vertices (use `compute_bounds` when they are not known).
  Scene(std::shared_ptr<HostStorage> storage, const SceneLayout& layout, const Aabb& bounds)
      : storage_(std::move(storage)), layout_(layout), bounds_(bounds) {
    if (!storage_ || storage_->size() < layout_.total_bytes)
      throw std::invalid_argument("ooc: scene storage is smaller than its layout");
  }

  /// A zero-filled in-memory scene of the given layout, to be filled by the caller.
  static Scene allocate(const SceneLayout& layout) {
    return Scene(std::make_shared<MemoryStorage>(layout.total_bytes), layout, Aabb::empty());
  }

  /// Vertices.
  std::uint64_t vertex_count() const { return layout_.vertex_count; }
  /// Triangles.
  std::uint64_t triangle_count() const { return layout_.triangle_count; }
  /// Normals stored (0 when none).
  std::uint64_t normal_count() const { return layout_.normal_count; }
  /// Texture coordinates stored (0 when none).
  std::uint64_t uv_count() const { return layout_.uv_count; }
  /// 4 or 8: the width of the index arrays.
  std::uint32_t index_bytes() const { return layout_.index_bytes; }
  /// Counts and placement of the arrays.
  const SceneLayout& layout() const { return layout_; }
  /// Bounds of every vertex that a triangle references.
  const Aabb& bounds() const { return bounds_; }
  /// Replaces the bounds (a generator that knows them).
  void set_bounds(const Aabb& b) { bounds_ = b; }
  /// The storage block (its kind tells memory from a mapped file).
  const HostStorage* storage() const { return storage_.get(); }
  /// Host bytes of the arrays.
  std::uint64_t bytes() const { return layout_.total_bytes; }

  /// First byte of array `a` (nullptr when absent).
  const std::byte* array_bytes(SceneArray a) const {
    const ArraySlot& s = layout_.slot(a);
    return s.bytes > 0 ? storage_->bytes() + s.offset : nullptr;
  }
  /// First byte of array `a` for writing; throws when the storage is read-only.
  std::byte* mutable_array_bytes(SceneArray a) {
    const ArraySlot& s = layout_.slot(a);
    if (s.bytes == 0) return nullptr;
    std::byte* base = storage_->mutable_bytes();
    if (base == nullptr) throw std::logic_error("ooc: scene storage is read-only");
    return base + s.offset;
  }
  /// Positions, 3 floats a vertex.
  const float* positions() const { return reinterpret_cast<const float*>(array_bytes(SceneArray::positions)); }
  /// Positions for writing.
  float* mutable_positions() { return reinterpret_cast<float*>(mutable_array_bytes(SceneArray::positions)); }
  /// Raw index array (`index_bytes()` wide).
  const void* indices() const { return array_bytes(SceneArray::indices); }
  /// Index array for writing.
  void* mutable_indices() { return mutable_array_bytes(SceneArray::indices); }
  /// Normals, 3 floats each (nullptr when absent).
  const float* normals() const { return reinterpret_cast<const float*>(array_bytes(SceneArray::normals)); }
  /// Texture coordinates, 2 floats each (nullptr when absent).
  const float* uvs() const { return reinterpret_cast<const float*>(array_bytes(SceneArray::uvs)); }

  /// Entry `i` of index array `a` (indices, normal_indices or uv_indices), widened.
  std::uint64_t index_of(SceneArray a, std::uint64_t i) const {
    const std::byte* p = array_bytes(a);
    if (layout_.index_bytes == 4) {
      std::uint32_t v = reinterpret_cast<const std::uint32_t*>(p)[i];
      return v == 0xFFFFFFFFu ? no_index : v;
    }
    return reinterpret_cast<const std::uint64_t*>(p)[i];
  }
  /// Writes entry `i` of index array `a` (`no_index` allowed for normal and uv indices).
  void set_index(SceneArray a, std::uint64_t i, std::uint64_t value) {
    std::byte* p = mutable_array_bytes(a);
    if (layout_.index_bytes == 4)
      reinterpret_cast<std::uint32_t*>(p)[i] = value == no_index ? 0xFFFFFFFFu : std::uint32_t(value);
    else
      reinterpret_cast<std::uint64_t*>(p)[i] = value;
  }

  /// The POD geometry view (positions and vertex indices).
  TriangleView view() const {
    return TriangleView{positions(), indices(), layout_.vertex_count, layout_.triangle_count, layout_.index_bytes};
  }

  /// Bounds of every vertex the triangles reference (unreferenced vertices do not count),
  /// in parallel; min and max do not depend on the order, so the result is exact.
  Aabb compute_bounds() const {
    const TriangleView v = view();
    const std::int64_t n = std::int64_t(v.triangle_count);
    Aabb total = Aabb::empty();
#pragma omp parallel
    {
      Aabb local = Aabb::empty();
#pragma omp for schedule(static) nowait
      for (std::int64_t t = 0; t < n; ++t) local.grow(v.triangle_bounds(std::uint64_t(t)));
#pragma omp critical(ooc_scene_bounds)
      total.grow(local);
    }
    return total;
  }

  /// Checks that every vertex index is in range; returns the first bad triangle or
  /// `no_index` when all are good.
  std::uint64_t first_bad_triangle() const {
    const TriangleView v = view();
    const std::int64_t n = std::int64_t(v.triangle_count);
    std::uint64_t first = no_index;
#pragma omp parallel for schedule(static) reduction(min : first)
    for (std::int64_t t = 0; t < n; ++t)
      for (std::uint32_t c = 0; c < 3; ++c)
        if (v.vertex_index(std::uint64_t(t), c) >= v.vertex_count) first = std::uint64_t(t) < first ? std::uint64_t(t) : first;
    return first;
  }

 private:
  std::shared_ptr<HostStorage> storage_;
  SceneLayout layout_;
  Aabb bounds_ = Aabb::empty();
};

/// What ingest dropped, by the skip-and-count policy (docs/SCENES.md); ooc_trace prints it
/// and writes it as `scene.skipped_vertices` and `scene.skipped_faces`.
struct IngestCounts {
  std::uint64_t skipped_vertices = 0;  ///< Vertices with a NaN or infinite coordinate.
  std::uint64_t skipped_faces = 0;     ///< Faces with a zero, out-of-range or skipped-vertex index.
  std::uint64_t faces = 0;             ///< Faces read (polygons before triangulation).
  std::uint64_t polygons_split = 0;    ///< Faces with more than 3 vertices, triangulated.
  std::string first_problem;           ///< The first skipped vertex, else the first skipped face ("file:line: why"); empty when none.
};

/// One line for stderr about what ingest skipped ("" when nothing was):
/// "ooc: skipped 2 vertices and 3 faces (first: FILE:LINE: why)".
inline std::string describe_skips(const IngestCounts& c) {
  if (c.skipped_vertices == 0 && c.skipped_faces == 0) return "";
  std::string line = "ooc: skipped " + std::to_string(c.skipped_vertices) +
                     (c.skipped_vertices == 1 ? " vertex and " : " vertices and ") + std::to_string(c.skipped_faces) +
                     (c.skipped_faces == 1 ? " face" : " faces");
  if (!c.first_problem.empty()) line += " (first: " + c.first_problem + ")";
  return line;
}

}  // namespace ooc
