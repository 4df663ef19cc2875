/// \file
/// The setup stage of the build ("AABBs & Morton codes setup", Table 3 of §7): each
/// triangle's box, centroid and 60-bit Morton code on a grid over the scene's bounds, which
/// a loaded scene carries (§5); only a grid over the centroid bounds, or a scene whose
/// bounds are unknown, takes a first pass that reduces the bounds of the scene and of the
/// centroids (`MortonGrid`). The passes run on the device through the arena. When the
/// scene's indices and the vertex range they reference fit beside the outputs, they are
/// uploaded once and the passes read corners through the index buffer on the device
/// (traffic up = the scene's bytes). Otherwise the scene streams bucket by bucket: a bucket
/// goes up as its index slice plus the vertex range it references when that is smaller
/// than its corners (9 floats a triangle), else as gathered corners; after a first pass,
/// the second starts with its last bucket, still resident. So a scene of any size goes
/// through an arena of any capacity that holds one bucket, and the results do not depend
/// on how it went up.
#pragma once

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/scene/box_lanes.hpp"
#include "ooc/scene/morton.hpp"
#include "ooc/scene/scene.hpp"

namespace ooc {

/// A triangle's centroid: the centre of its box (what the Morton code quantizes).
OOC_HD inline Vec3f triangle_centroid(const Aabb& box) { return box.center(); }

/// Order-preserving map of a float to a 32-bit key (a < b iff key(a) < key(b), for
/// non-NaN values), so that min and max reduce with integer atomics, whose result does not
/// depend on the order in which blocks arrive.
OOC_HD inline std::uint32_t float_order_key(float f) {
  const std::uint32_t u = float_bits(f);
  // ~u for a negative float, u with the sign bit set otherwise: one xor, no branch.
  return u ^ (std::uint32_t(std::int32_t(u) >> 31) | 0x80000000u);
}
/// Inverse of `float_order_key`.
OOC_HD inline float float_from_order_key(std::uint32_t key) {
  return bits_float((key & 0x80000000u) ? (key & 0x7FFFFFFFu) : ~key);
}

/// Slots of the bounds reduction: 12 keys reduced by atomic min. The upper corners are
/// stored negated, so one operation serves both corners.
enum BoundsSlot : std::uint32_t {
  bounds_lo = 0,            ///< Scene bounds' lo x, y, z.
  bounds_neg_hi = 3,        ///< Scene bounds' -hi x, y, z.
  centroid_lo = 6,          ///< Centroid bounds' lo x, y, z.
  centroid_neg_hi = 9,      ///< Centroid bounds' -hi x, y, z.
  bounds_slot_count = 12,   ///< Keys in the reduction.
};

namespace detail {
// The lowest of three coordinates as `Aabb::empty()` grown by each in turn gives it (NaN
// ignored, -0 below +0): plain minima, which ignore a NaN as `min_f` does, then one fix
// of the sign of a zero result. `min_f`'s own tie test on every comparison compiles to
// branches that a triangle's corners, in no order, defeat about once an axis.
OOC_HD inline float corner_lo(float a, float b, float c) {
  float m = a < __builtin_huge_valf() ? a : __builtin_huge_valf();
  m = b < m ? b : m;
  m = c < m ? c : m;
  const std::uint32_t neg_zero = std::uint32_t(float_bits(a) == 0x80000000u) |
                                 std::uint32_t(float_bits(b) == 0x80000000u) |
                                 std::uint32_t(float_bits(c) == 0x80000000u);
  return bits_float(float_bits(m) | ((neg_zero & std::uint32_t(m == 0.0f)) << 31));
}
// The highest of three coordinates (see `corner_lo`; +0 above -0).
OOC_HD inline float corner_hi(float a, float b, float c) {
  float m = -__builtin_huge_valf() < a ? a : -__builtin_huge_valf();
  m = m < b ? b : m;
  m = m < c ? c : m;
  const std::uint32_t pos_zero =
      std::uint32_t(float_bits(a) == 0u) | std::uint32_t(float_bits(b) == 0u) | std::uint32_t(float_bits(c) == 0u);
  return bits_float(float_bits(m) & ~((pos_zero & std::uint32_t(m == 0.0f)) << 31));
}
/// `corner_box` in scalar code, for back ends without `OOC_BOX_LANES` (and its test).
OOC_HD inline Aabb corner_box_scalar(const Vec3f& p0, const Vec3f& p1, const Vec3f& p2) {
  return Aabb{{corner_lo(p0.x, p1.x, p2.x), corner_lo(p0.y, p1.y, p2.y), corner_lo(p0.z, p1.z, p2.z)},
              {corner_hi(p0.x, p1.x, p2.x), corner_hi(p0.y, p1.y, p2.y), corner_hi(p0.z, p1.z, p2.z)}};
}
}  // namespace detail

/// The box of a triangle's corners, bit for bit `Aabb::empty()` grown by `p0`, `p1`, `p2`
/// in turn (NaN coordinates ignored, -0 below +0), at a fraction of its cost in the
/// setup and refit kernels (see `detail::corner_lo`); the three axes at once where the
/// host has SSE2 (box_lanes.hpp).
OOC_HD inline Aabb corner_box(const Vec3f& p0, const Vec3f& p1, const Vec3f& p2) {
#if OOC_BOX_LANES
  const __m128 a = box_lanes::load_point(p0), b = box_lanes::load_point(p1), c = box_lanes::load_point(p2);
  return box_lanes::to_box(box_lanes::corner_lo(a, b, c), box_lanes::corner_hi(a, b, c));
#else
  return detail::corner_box_scalar(p0, p1, p2);
#endif
}

/// How a launch's kernel reads corners: the form of its `SetupGeometry`, fixed for the
/// whole launch, so that the kernels are compiled once a form and their per-triangle loop
/// carries no test of the form.
enum class SetupForm : std::uint32_t {
  corners = 0,    ///< Gathered corners, 3 a triangle.
  indices32 = 1,  ///< 32-bit indices into a vertex range.
  indices64 = 2,  ///< 64-bit indices into a vertex range.
};

/// Where a kernel reads the corners of its triangles (a POD view into device memory): either
/// gathered corners (3 a triangle), or an index slice into a vertex range [vertex_base, ...).
struct SetupGeometry {
  const Vec3f* corners = nullptr;    ///< 3 corners per triangle; nullptr: read through `indices`.
  const float* positions = nullptr;  ///< 3 floats per vertex, from vertex `vertex_base` on.
  const void* indices = nullptr;     ///< 3 indices per triangle, `index_bytes` wide (scene vertex ids).
  std::uint64_t vertex_base = 0;     ///< Scene id of the first vertex in `positions`.
  std::uint32_t index_bytes = 4;     ///< 4 or 8.

  /// The form this view reads its corners in.
  OOC_HD SetupForm form() const {
    return corners != nullptr ? SetupForm::corners : (index_bytes == 4 ? SetupForm::indices32 : SetupForm::indices64);
  }
  /// Vertex `v` (a scene id) of the range.
  OOC_HD Vec3f vertex(std::uint64_t v) const {
    const float* p = positions + 3 * (v - vertex_base);
    return {p[0], p[1], p[2]};
  }
  /// The box of triangle `i` of the view, read in form `Form` (which must be `form()`):
  /// the three indices first, then the three corners, so that the loads overlap.
  template <SetupForm Form>
  OOC_HD Aabb box(std::uint64_t i) const {
    if constexpr (Form == SetupForm::corners) {
      const Vec3f* c = corners + 3 * i;
      return corner_box(c[0], c[1], c[2]);
    } else if constexpr (Form == SetupForm::indices32) {
      const std::uint32_t* t = static_cast<const std::uint32_t*>(indices) + 3 * i;
      const std::uint32_t a = t[0], b = t[1], c = t[2];
      return corner_box(vertex(a), vertex(b), vertex(c));
    } else {
      const std::uint64_t* t = static_cast<const std::uint64_t*>(indices) + 3 * i;
      const std::uint64_t a = t[0], b = t[1], c = t[2];
      return corner_box(vertex(a), vertex(b), vertex(c));
    }
  }
  /// Hints that triangle `i`'s corners will be read soon (`OOC_PREFETCH`; indexed forms
  /// only: gathered corners are read in sequence).
  template <SetupForm Form>
  OOC_HD void prefetch(std::uint64_t i) const {
    if constexpr (Form != SetupForm::corners) {
      using Index = std::conditional_t<Form == SetupForm::indices32, std::uint32_t, std::uint64_t>;
      const Index* t = static_cast<const Index*>(indices) + 3 * i;
      for (std::uint32_t c = 0; c < 3; ++c) OOC_PREFETCH(positions + 3 * (std::uint64_t(t[c]) - vertex_base));
    }
  }
#if OOC_BOX_LANES
  /// `box<Form>(i)` as its two sides in lanes (box_lanes.hpp): lo and hi, x y z.
  template <SetupForm Form>
  void box_sides(std::uint64_t i, __m128& lo, __m128& hi) const {
    __m128 a, b, c;
    if constexpr (Form == SetupForm::corners) {
      const Vec3f* p = corners + 3 * i;
      a = box_lanes::load_point(p[0]);
      b = box_lanes::load_point(p[1]);
      c = box_lanes::load_point(p[2]);
    } else {
      using Index = std::conditional_t<Form == SetupForm::indices32, std::uint32_t, std::uint64_t>;
      const Index* t = static_cast<const Index*>(indices) + 3 * i;
      const std::uint64_t ia = t[0], ib = t[1], ic = t[2];  // the indices first, so the loads overlap
      a = box_lanes::load_point(vertex(ia));
      b = box_lanes::load_point(vertex(ib));
      c = box_lanes::load_point(vertex(ic));
    }
    lo = box_lanes::corner_lo(a, b, c);
    hi = box_lanes::corner_hi(a, b, c);
  }
#endif
  /// Corner `c` (0..2) of triangle `i` of the view (any form; for tests and host code).
  OOC_HD Vec3f corner(std::uint64_t i, std::uint32_t c) const {
    if (corners != nullptr) return corners[3 * i + c];
    return vertex(index_bytes == 4 ? std::uint64_t(static_cast<const std::uint32_t*>(indices)[3 * i + c])
                                   : static_cast<const std::uint64_t*>(indices)[3 * i + c]);
  }
  /// The view from its triangle `first` on.
  OOC_HD SetupGeometry from(std::uint64_t first) const {
    SetupGeometry g = *this;
    if (corners != nullptr)
      g.corners = corners + 3 * first;
    else
      g.indices = static_cast<const unsigned char*>(indices) + 3 * first * index_bytes;
    return g;
  }
};

/// Kernel: reduces the boxes and centroids of `n` triangles (corners read from a
/// `SetupGeometry` in form `Form`) into 12 order keys (`BoundsSlot`), one tree reduction
/// per block and one atomic min per block and slot.
template <SetupForm Form>
struct SceneBoundsKernel {
  static constexpr std::uint32_t block_threads = 256;  ///< Threads per block.
  /// Triangles a thread, so that the block's reduction — 255 steps of 12 minima — is paid
  /// once a 4K triangles, not once a 256. A thread takes consecutive triangles: on the
  /// CPU emulator the block then reads its triangles in one sweep (a stride of the block
  /// size between a thread's triangles had made the sweep 16 strided passes).
  static constexpr std::uint32_t items = 16;
  /// Triangles a block.
  static constexpr std::uint32_t block_items = block_threads * items;
  /// Per-slot partial minima of the block's threads, as order keys (integers, so the
  /// reduction has one total order, signed zeros included).
  struct Shared {
    std::uint32_t key[bounds_slot_count][block_threads];
  };
  SetupGeometry geometry;  ///< The triangles' corners, in device memory.
  std::uint64_t n;         ///< Triangles.
  std::uint32_t* keys;     ///< 12 keys in device memory, initialised to all-ones.
  Vec3f* centroids;        ///< Out: n centroids (device) for pass 2 (`CentroidCodesKernel`), or nullptr.

  /// Runs one block.
  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t t) {
      std::uint32_t key[bounds_slot_count];
      for (std::uint32_t s = 0; s < bounds_slot_count; ++s) key[s] = 0xFFFFFFFFu;
      const std::uint64_t first = block.index() * std::uint64_t(block_items) + std::uint64_t(t) * items;
      const std::uint64_t end = first + items < n ? first + items : n;
#if OOC_BOX_LANES
      // The same keys, four slots a register: box lo, -hi, centroid, -centroid (x y z);
      // minima of the keys as signed integers (SSE2 has no unsigned minimum): key ^ 2^31.
      // 4M triangles: the pass 84 -> 29 ms (with the lanes' corner boxes).
      const __m128i high = _mm_set1_epi32(std::int32_t(0x80000000u)), low = _mm_set1_epi32(0x7FFFFFFF);
      auto signed_key = [&](__m128 v) {  // float_order_key(v) ^ 2^31, lane by lane
        const __m128i u = _mm_castps_si128(v);
        return _mm_xor_si128(u, _mm_and_si128(_mm_srai_epi32(u, 31), low));
      };
      auto keep_min = [](__m128i& m, __m128i k) {
        const __m128i greater = _mm_cmpgt_epi32(m, k);
        m = _mm_or_si128(_mm_and_si128(greater, k), _mm_andnot_si128(greater, m));
      };
      const __m128 negate = box_lanes::sign_mask(), half = _mm_set1_ps(0.5f);
      __m128i k_lo = low, k_hi = low, k_c = low, k_nc = low;  // 0x7FFFFFFF = key 0xFFFFFFFF ^ 2^31
      for (std::uint64_t i = first; i < end; ++i) {
        __m128 lo, hi;
        geometry.template box_sides<Form>(i, lo, hi);
        const __m128 c = _mm_add_ps(_mm_mul_ps(half, lo), _mm_mul_ps(half, hi));  // Aabb::center
        if (centroids != nullptr) {
          alignas(16) float v[4];
          _mm_store_ps(v, c);
          centroids[i] = Vec3f{v[0], v[1], v[2]};
        }
        keep_min(k_lo, signed_key(lo));
        keep_min(k_hi, signed_key(_mm_xor_ps(hi, negate)));
        keep_min(k_c, signed_key(c));
        keep_min(k_nc, signed_key(_mm_xor_ps(c, negate)));
      }
      alignas(16) std::uint32_t lanes[4][4];
      _mm_store_si128(reinterpret_cast<__m128i*>(lanes[0]), _mm_xor_si128(k_lo, high));
      _mm_store_si128(reinterpret_cast<__m128i*>(lanes[1]), _mm_xor_si128(k_hi, high));
      _mm_store_si128(reinterpret_cast<__m128i*>(lanes[2]), _mm_xor_si128(k_c, high));
      _mm_store_si128(reinterpret_cast<__m128i*>(lanes[3]), _mm_xor_si128(k_nc, high));
      for (std::uint32_t s = 0; s < bounds_slot_count; ++s) key[s] = lanes[s / 3][s % 3];
#else
      for (std::uint64_t i = first; i < end; ++i) {
        const Aabb box = geometry.template box<Form>(i);
        const Vec3f centroid = triangle_centroid(box);
        if (centroids != nullptr) centroids[i] = centroid;
        // The 12 values in slot order, folded as one array: the same operation on each,
        // which the compiler runs several slots at a time.
        const float v[bounds_slot_count] = {box.lo.x,   box.lo.y,    box.lo.z,    -box.hi.x,
                                            -box.hi.y,  -box.hi.z,   centroid.x,  centroid.y,
                                            centroid.z, -centroid.x, -centroid.y, -centroid.z};
        for (std::uint32_t s = 0; s < bounds_slot_count; ++s) {
          const std::uint32_t k = float_order_key(v[s]);
          key[s] = k < key[s] ? k : key[s];
        }
      }
#endif
      for (std::uint32_t s = 0; s < bounds_slot_count; ++s) shared.key[s][t] = key[s];
    });
    for (std::uint32_t half = block_threads / 2; half > 0; half /= 2) {
      block.phase([&](std::uint32_t t) {
        if (t < half)
          for (std::uint32_t s = 0; s < bounds_slot_count; ++s) {
            const std::uint32_t other = shared.key[s][t + half];
            if (other < shared.key[s][t]) shared.key[s][t] = other;
          }
      });
    }
    block.phase([&](std::uint32_t t) {
      if (t < bounds_slot_count) block.atomic_min(&keys[t], shared.key[t][0]);
    });
  }
};

/// Kernel: each triangle's box, centroid and Morton code from its corners (`SetupGeometry`
/// in form `Form`).
template <SetupForm Form>
struct TriangleSetupKernel {
  static constexpr std::uint32_t block_threads = 256;  ///< Threads per block.
  /// Triangles ahead whose corners a thread hints (`SetupGeometry::prefetch`): the indexed
  /// forms gather their vertices, and on the CPU back end a block's threads run in turn,
  /// so the hint overlaps the loads of the next sixteen (4M triangles, in-core, the hint
  /// alone: `setup.triangles` 46-61 ms, 38-46 ms with it).
  static constexpr std::uint32_t prefetch_ahead = 16;
  SetupGeometry geometry;     ///< The triangles' corners, in device memory.
  std::uint64_t n;            ///< Triangles.
  MortonQuantizer quantizer;  ///< Of the Morton grid (`SetupResult::grid`).
  Aabb* boxes;                ///< Out: n boxes (device), or nullptr.
  Vec3f* centroids;           ///< Out: n centroids (device), or nullptr.
  std::uint64_t* codes;       ///< Out: n Morton codes (device).

  /// Runs one block.
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i + prefetch_ahead < n) geometry.template prefetch<Form>(i + prefetch_ahead);
      if (i >= n) return;
      const Aabb box = geometry.template box<Form>(i);
      const Vec3f centroid = triangle_centroid(box);
      if (boxes != nullptr) boxes[i] = box;
      if (centroids != nullptr) centroids[i] = centroid;
      codes[i] = morton60(centroid, quantizer);
    });
  }
};

/// Kernel: each triangle's Morton code from its centroid, which pass 1 left on the device
/// (`SceneBoundsKernel::centroids`): the same bits as `TriangleSetupKernel`'s codes, without
/// reading the corners a second time.
struct CentroidCodesKernel {
  static constexpr std::uint32_t block_threads = 256;  ///< Threads per block.
  const Vec3f* centroids;     ///< n centroids (device).
  std::uint64_t n;            ///< Triangles.
  MortonQuantizer quantizer;  ///< Of the Morton grid (`SetupResult::grid`).
  std::uint64_t* codes;       ///< Out: n Morton codes (device).

  /// Runs one block.
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < n) codes[i] = morton60(centroids[i], quantizer);
    });
  }
};

/// Launches `Kernel<Form>` made by `make(form_tag)` for the form of `geometry` (one
/// dispatch a launch; the kernels themselves never test the form).
template <template <SetupForm> class Kernel, class Device, class Make>
void launch_setup_kernel(Device& device, const char* label, std::uint64_t blocks, const SetupGeometry& geometry,
                         const Make& make) {
  switch (geometry.form()) {
    case SetupForm::corners:
      device.launch(label, blocks, make(Kernel<SetupForm::corners>{}));
      break;
    case SetupForm::indices32:
      device.launch(label, blocks, make(Kernel<SetupForm::indices32>{}));
      break;
    case SetupForm::indices64:
      device.launch(label, blocks, make(Kernel<SetupForm::indices64>{}));
      break;
  }
}

/// How the setup stage brings the scene's geometry to the device.
enum class SetupGeometryMode : std::uint32_t {
  automatic = 0,  ///< Resident when the scene fits beside the outputs and moves fewer bytes so (no bucket given), else streamed.
  resident = 1,   ///< Indices and the vertex range they reference uploaded once; ArenaOverflow when they do not fit.
  streamed = 2,   ///< Bucket by bucket, each as its index slice plus vertex range or as corners, whichever is smaller.
  corners = 3,    ///< Bucket by bucket, always as gathered corners (the plain design: a baseline for tests and benchmarks).
};

/// How the setup stage runs.
struct SetupConfig {
  /// Triangles per bucket; 0 = as many as the arena's largest free block holds. Streamed:
  /// the geometry bucket; resident: the output bucket (boxes, centroids, codes). Under
  /// `automatic` a nonzero value streams. The paper sorts buckets of S_b = 32M keys (§5.1);
  /// setup only needs its bucket to fit.
  std::uint64_t bucket_triangles = 0;
  SetupGeometryMode geometry = SetupGeometryMode::automatic;  ///< Resident, streamed or as corners.
  /// `automatic` keeps the scene resident only when the room left beside it holds outputs
  /// for this many triangles (or all of them): below that, streaming's larger buckets make
  /// far fewer launches for at most 36 more bytes up a triangle.
  std::uint64_t min_resident_bucket = 65536;
  bool boxes = true;      ///< Produce each triangle's box.
  bool centroids = true;  ///< Produce each triangle's centroid.
  /// Morton grid bits an axis (§5: 20; 10 or 16 make coarser codes, see MortonQuantizer).
  std::uint32_t morton_bits_per_axis = ooc::morton_bits_per_axis;
  /// The box the Morton grid spans (§5: the scene's bounding box, which needs no pass of
  /// its own; see `MortonGrid`).
  MortonGrid grid = MortonGrid::scene_bounds;
};

/// Where the setup stage writes its per-triangle results (host arrays of triangle_count
/// entries; a null pointer skips that output, except codes).
struct SetupOutputs {
  Aabb* boxes = nullptr;         ///< Triangle boxes.
  Vec3f* centroids = nullptr;    ///< Triangle centroids.
  std::uint64_t* codes = nullptr;  ///< 60-bit Morton codes (required).
};

/// What the setup stage found.
struct SetupResult {
  Aabb grid = Aabb::empty();             ///< The box the codes quantize (`SetupConfig::grid`).
  bool bounds_pass = false;              ///< Pass 1 ran (the bounds below are its findings).
  Aabb bounds = Aabb::empty();           ///< Bounds of every triangle: pass 1's, else the scene's own.
  Aabb centroid_bounds = Aabb::empty();  ///< Bounds of the centroids: pass 1's, else empty.
  std::uint64_t buckets = 0;             ///< Buckets per pass (resident: output buckets of pass 2).
  std::uint64_t bucket_triangles = 0;    ///< Triangles per bucket.
  bool resident = false;                 ///< The geometry went up once and stayed (else it streamed).
  std::uint64_t indexed_buckets = 0;     ///< Streamed buckets that went up as indices + vertex range (not corners).
};

/// Arena bytes one streamed bucket of `triangles` needs (its geometry at worst, as corners,
/// boxes, centroids, codes, keys).
template <class Device>
std::uint64_t setup_bucket_bytes(std::uint64_t triangles, bool boxes = true, bool centroids = true) {
  using Arena = DeviceArena<Device>;
  return Arena::template footprint<Vec3f>(3 * triangles) + (boxes ? Arena::template footprint<Aabb>(triangles) : 0) +
         (centroids ? Arena::template footprint<Vec3f>(triangles) : 0) +
         Arena::template footprint<std::uint64_t>(triangles) +
         Arena::template footprint<std::uint32_t>(bounds_slot_count);
}

/// A range of vertex ids [begin, end).
struct VertexRange {
  std::uint64_t begin = 0;  ///< First vertex.
  std::uint64_t end = 0;    ///< One past the last vertex.
};

namespace detail {
// Gathers the corners of triangles [first, first + count) into `out` (host, parallel).
inline void gather_corners(const TriangleView& view, std::uint64_t first, std::uint64_t count, Vec3f* out) {
  const std::int64_t n = std::int64_t(count);
#pragma omp parallel for schedule(static)
  for (std::int64_t k = 0; k < n; ++k)
    for (std::uint32_t c = 0; c < 3; ++c) out[3 * k + c] = view.corner(first + std::uint64_t(k), c);
}

// The vertices that triangles [first, first + count) reference, from lowest to highest id
// (host, parallel; min and max do not depend on the order). Throws on an index out of range.
inline VertexRange referenced_vertices(const TriangleView& view, std::uint64_t first, std::uint64_t count) {
  if (count == 0) return {};
  const std::int64_t corners = std::int64_t(3 * count);
  std::uint64_t lo = UINT64_MAX, hi = 0;
#pragma omp parallel for schedule(static) reduction(min : lo) reduction(max : hi)
  for (std::int64_t k = 0; k < corners; ++k) {
    const std::uint64_t v = view.vertex_index(first + std::uint64_t(k) / 3, std::uint32_t(std::uint64_t(k) % 3));
    lo = v < lo ? v : lo;
    hi = v > hi ? v : hi;
  }
  if (hi >= view.vertex_count) throw std::invalid_argument("ooc: compute_scene_setup: a vertex index is out of range");
  return {lo, hi + 1};
}
}  // namespace detail

/// Arena bytes of the outputs for `triangles` (boxes, centroids, codes).
template <class Device>
std::uint64_t setup_output_bytes(std::uint64_t triangles, bool boxes = true, bool centroids = true) {
  using Arena = DeviceArena<Device>;
  return (boxes ? Arena::template footprint<Aabb>(triangles) : 0) +
         (centroids ? Arena::template footprint<Vec3f>(triangles) : 0) +
         Arena::template footprint<std::uint64_t>(triangles);
}

/// Arena bytes of the resident geometry of triangles [0, n) of `view`: its indices, the
/// vertex range they reference (`range`), and the bounds keys.
template <class Device>
std::uint64_t setup_resident_geometry_bytes(const TriangleView& view, const VertexRange& range) {
  using Arena = DeviceArena<Device>;
  return Arena::template footprint<unsigned char>(3 * view.triangle_count * view.index_bytes) +
         Arena::template footprint<float>(3 * (range.end - range.begin)) +
         Arena::template footprint<std::uint32_t>(bounds_slot_count);
}

/// Arena bytes that keep `scene` resident with output buckets of `triangles`.
template <class Device>
std::uint64_t setup_resident_bytes(const Scene& scene, std::uint64_t triangles, bool boxes = true,
                                   bool centroids = true) {
  const TriangleView view = scene.view();
  return setup_resident_geometry_bytes<Device>(view, detail::referenced_vertices(view, 0, view.triangle_count)) +
         setup_output_bytes<Device>(triangles, boxes, centroids);
}

namespace detail {
// The largest count in [1, n] with bytes(count) <= room (bytes grows with count; the
// footprints round each buffer up, so it is not linear); 0 when not even 1 fits.
template <class Bytes>
std::uint64_t largest_fitting(std::uint64_t n, std::uint64_t room, const Bytes& bytes) {
  if (n == 0 || bytes(1) > room) return 0;
  std::uint64_t lo = 1, hi = n;
  while (lo < hi) {
    const std::uint64_t mid = lo + (hi - lo + 1) / 2;
    if (bytes(mid) <= room)
      lo = mid;
    else
      hi = mid - 1;
  }
  return lo;
}
}  // namespace detail

/// Runs the setup stage over `scene` on the arena's device: pass 1 reduces the scene and
/// centroid bounds when the grid needs them (`SetupConfig::grid`: the centroid bounds, or
/// the scene bounds of a scene that does not carry them, a `Scene::bounds` empty or not
/// finite), pass 2 writes boxes, centroids and codes to `outputs` (whose contents are
/// unspecified when it throws). The geometry goes up once when it fits (`SetupGeometryMode`), else bucket by bucket. Bit-identical
/// for any mode, bucket size, arena capacity, thread count and thread order. Throws
/// ArenaOverflow when not even a one-triangle bucket fits (or, `resident`, when the scene
/// does not), and leaves the arena as it found it.
template <class Device>
SetupResult compute_scene_setup(DeviceArena<Device>& arena, const Scene& scene, const SetupOutputs& outputs,
                                const SetupConfig& config = {}) {
  SetupResult result;
  const std::uint64_t n = scene.triangle_count();
  if (outputs.codes == nullptr) throw std::invalid_argument("ooc: compute_scene_setup needs an output for the codes");
  if (n == 0) return result;
  const bool want_boxes = config.boxes && outputs.boxes != nullptr;
  const bool want_centroids = config.centroids && outputs.centroids != nullptr;
  const TriangleView view = scene.view();
  const std::uint64_t index_bytes = view.index_bytes;
  const SetupGeometryMode mode = config.geometry;
  // Pass 1 runs unless the grid is the scene's bounds and the scene carries them (a box
  // that is empty or not finite, which no loader gives, counts as unknown: on a NaN side
  // the grid would put every code in one cell on that axis).
  const Aabb carried = scene.bounds();
  bool known = true;
  for (int a = 0; a < 3; ++a)
    known = known && std::isfinite(carried.lo[a]) && std::isfinite(carried.hi[a]) && carried.lo[a] <= carried.hi[a];
  const bool bounds_pass = config.grid == MortonGrid::centroid_bounds || !known;
  result.bounds_pass = bounds_pass;
  if (!bounds_pass) result.bounds = carried;

  // Resident or streamed: resident when asked, or (automatic, no bucket given) when the
  // indices, their vertex range and outputs for enough triangles fit the largest free block.
  std::uint64_t bucket = config.bucket_triangles;
  VertexRange all{};
  bool resident = false;
  if (mode == SetupGeometryMode::resident || (mode == SetupGeometryMode::automatic && bucket == 0)) {
    all = detail::referenced_vertices(view, 0, n);
    const std::uint64_t geometry_bytes = setup_resident_geometry_bytes<Device>(view, all);
    const std::uint64_t room = arena.largest_free_block();
    const std::uint64_t fitting =
        geometry_bytes > room ? 0 : detail::largest_fitting(n, room - geometry_bytes, [&](std::uint64_t t) {
          return setup_output_bytes<Device>(t, want_boxes, want_centroids);
        });
    if (mode == SetupGeometryMode::resident) {
      const std::uint64_t least = geometry_bytes + setup_output_bytes<Device>(1, want_boxes, want_centroids);
      if (fitting == 0)
        throw ArenaOverflow("ooc: device arena cannot hold the resident scene for setup: needs at least " +
                                std::to_string(least) + " bytes in one free block, the largest is " +
                                std::to_string(room) + " (capacity " + std::to_string(arena.capacity()) + ")",
                            least, arena.free_bytes(), arena.capacity());
      resident = true;
      if (bucket == 0) bucket = fitting;
    } else if (fitting > 0 && fitting >= std::min(n, config.min_resident_bucket)) {
      // Resident only when that moves no more than streaming corners would: a soup whose
      // triangles own their vertices is smaller as corners when one bucket holds them all.
      const std::uint64_t stream = detail::largest_fitting(n, room, [&](std::uint64_t t) {
        return setup_bucket_bytes<Device>(t, want_boxes, want_centroids);
      });
      const std::uint64_t last = stream == 0 ? 0 : n - (n - 1) / stream * stream;
      const std::uint64_t corners_up = 3 * sizeof(Vec3f) * (2 * n - last);
      resident = stream == 0 || 3 * n * index_bytes + 12 * (all.end - all.begin) <= corners_up;
      if (resident) bucket = fitting;
    }
  }
  if (!resident && bucket == 0) {
    bucket = std::max<std::uint64_t>(
        1, detail::largest_fitting(n, arena.largest_free_block(), [&](std::uint64_t t) {
          return setup_bucket_bytes<Device>(t, want_boxes, want_centroids);
        }));
  }
  bucket = std::min(bucket, n);
  const std::uint64_t bucket_count = (n + bucket - 1) / bucket;
  result.bucket_triangles = bucket;
  result.buckets = bucket_count;
  result.resident = resident;

  Device& device = arena.device();
  ArenaScope<Device> scope(arena);
  SetupGeometry geometry{};
  geometry.index_bytes = view.index_bytes;
  // Streamed: one buffer of a bucket's corners holds either form of a bucket.
  DeviceSpan<unsigned char> staging_area{};
  std::vector<Vec3f> staging;
  std::vector<VertexRange> ranges;  // per streamed bucket, from pass 1: its vertex range (empty: as corners)
  if (resident) {
    DeviceSpan<unsigned char> indices = scope.template allocate<unsigned char>(3 * n * index_bytes, "setup.indices");
    DeviceSpan<float> positions = scope.template allocate<float>(3 * (all.end - all.begin), "setup.positions");
    // The indices, read in order, are read where they lie when the device reads host
    // memory; the positions, read at random, go up to the device's large pages (read on
    // a scene's 4 KiB pages, the setup took 5 ms more than their copy, 4M triangles).
    const unsigned char* index_data =
        arena.upload_or_map(indices, 0, static_cast<const unsigned char*>(scene.indices()), indices.size,
                            "setup.indices");
    arena.upload(positions, scene.positions() + 3 * all.begin, "setup.positions");
    geometry = SetupGeometry{nullptr, positions.data, index_data, all.begin, view.index_bytes};
  } else {
    staging_area = scope.template allocate<unsigned char>(3 * bucket * sizeof(Vec3f), "setup.geometry");
    ranges.resize(std::size_t(bucket_count));
  }
  DeviceSpan<std::uint32_t> keys{};
  if (bounds_pass) keys = scope.template allocate<std::uint32_t>(bounds_slot_count, "setup.bounds_keys");

  // Streamed: brings bucket `b` up, as its index slice and vertex range when those are
  // smaller than its corners, else as corners (the bucket's first load decides, a second
  // repeats the choice); returns where the kernels read it.
  auto load_bucket = [&](std::uint64_t b, bool first_pass) {
    const std::uint64_t first = b * bucket, count = std::min(bucket, n - first);
    const std::uint64_t corner_bytes = 3 * count * sizeof(Vec3f);
    const std::uint64_t slice_bytes = 3 * count * index_bytes;
    const std::uint64_t positions_at = (slice_bytes + 15) / 16 * 16;
    VertexRange range = ranges[std::size_t(b)];
    if (first_pass && mode != SetupGeometryMode::corners) {
      range = detail::referenced_vertices(view, first, count);
      if (positions_at + 12 * (range.end - range.begin) > corner_bytes) range = VertexRange{};
      ranges[std::size_t(b)] = range;
      result.indexed_buckets += range.end > range.begin ? 1 : 0;
    }
    if (range.end > range.begin) {
      const DeviceSpan<unsigned char> slice{staging_area.data, slice_bytes};
      const DeviceSpan<float> positions{reinterpret_cast<float*>(staging_area.data + positions_at),
                                        3 * (range.end - range.begin)};
      const unsigned char* indices = arena.upload_or_map(
          slice, 0, static_cast<const unsigned char*>(scene.indices()) + first * 3 * index_bytes, slice_bytes,
          "setup.indices");
      arena.upload(positions, scene.positions() + 3 * range.begin, "setup.positions");
      return SetupGeometry{nullptr, positions.data, indices, range.begin, view.index_bytes};
    }
    staging.resize(std::size_t(3 * bucket));
    detail::gather_corners(view, first, count, staging.data());
    const DeviceSpan<Vec3f> corners{reinterpret_cast<Vec3f*>(staging_area.data), 3 * count};
    arena.upload(corners, staging.data(), "setup.corners");
    return SetupGeometry{corners.data, nullptr, nullptr, 0, view.index_bytes};
  };

  // The outputs of pass 2 (allocated now: they are alive in pass 2 beside everything else).
  // Where the device's kernels write host memory (`DeviceArena::host_output`) they write
  // the caller's arrays instead, the same bytes counted; the buffers are allocated all the
  // same, so that the least arena, and the error below it, are the same on every device.
  DeviceSpan<Aabb> boxes{};
  DeviceSpan<Vec3f> centroids{};
  if (want_boxes) boxes = scope.template allocate<Aabb>(bucket, "setup.boxes");
  if (want_centroids) centroids = scope.template allocate<Vec3f>(bucket, "setup.centroids");
  DeviceSpan<std::uint64_t> codes = scope.template allocate<std::uint64_t>(bucket, "setup.codes");
  // A bucket's output: the host array itself where the kernel can write it, else the buffer,
  // which then comes down.
  auto output = [&](auto* host, auto buffer, std::uint64_t count, const char* label) {
    auto* in_place = arena.host_output(host, count, label).data;
    return in_place != nullptr ? in_place : buffer.data;
  };
  auto download = [&](auto* host, auto buffer, const void* written, std::uint64_t count, const char* label) {
    if (written == buffer.data) arena.download(host, buffer, 0, count, label);
  };
  // Resident, codes alone, and room left for every centroid: pass 1 keeps the centroids on
  // the device and pass 2 quantizes them, instead of reading every triangle's corners
  // again. Only spare room is taken (the plan above is the same either way) and no byte
  // more crosses to the host.
  DeviceSpan<Vec3f> centroid_cache{};
  if (bounds_pass && resident && !want_boxes && !want_centroids &&
      arena.largest_free_block() >= DeviceArena<Device>::template footprint<Vec3f>(n))
    centroid_cache = scope.template allocate<Vec3f>(n, "setup.centroid_cache");

  // Pass 1: scene bounds and centroid bounds.
  auto launch_bounds = [&](const SetupGeometry& g, std::uint64_t count) {
    launch_setup_kernel<SceneBoundsKernel>(device, "setup.bounds",
                                           blocks_for(count, SceneBoundsKernel<SetupForm::corners>::block_items), g,
                                           [&](auto k) {
                                             k.geometry = g;
                                             k.n = count;
                                             k.keys = keys.data;
                                             k.centroids = centroid_cache.data;
                                             return k;
                                           });
  };
  if (bounds_pass) {
    std::uint32_t host_keys[bounds_slot_count];
    for (std::uint32_t& k : host_keys) k = 0xFFFFFFFFu;
    arena.upload(keys, host_keys, "setup.bounds_keys");
    if (resident) {
      launch_bounds(geometry, n);
    } else {
      for (std::uint64_t b = 0; b < bucket_count; ++b) {
        const std::uint64_t count = std::min(bucket, n - b * bucket);
        geometry = load_bucket(b, true);
        launch_bounds(geometry, count);
      }
    }
    arena.download(host_keys, keys, "setup.bounds_keys");
    for (int a = 0; a < 3; ++a) {
      float* lo[2] = {&result.bounds.lo.x, &result.centroid_bounds.lo.x};
      float* hi[2] = {&result.bounds.hi.x, &result.centroid_bounds.hi.x};
      lo[0][a] = float_from_order_key(host_keys[bounds_lo + a]);
      hi[0][a] = -float_from_order_key(host_keys[bounds_neg_hi + a]);
      lo[1][a] = float_from_order_key(host_keys[centroid_lo + a]);
      hi[1][a] = -float_from_order_key(host_keys[centroid_neg_hi + a]);
    }
  }
  result.grid = config.grid == MortonGrid::centroid_bounds ? result.centroid_bounds : result.bounds;

  // Pass 2: boxes, centroids and codes, bucket by bucket. Streamed after pass 1, it starts
  // with pass 1's last bucket, still on the device, then goes from the first; each
  // triangle's results depend on it alone, so the order changes nothing but the traffic.
  const MortonQuantizer quantizer = MortonQuantizer::of(result.grid, config.morton_bits_per_axis);
  for (std::uint64_t step = 0; step < bucket_count; ++step) {
    const std::uint64_t b = resident || !bounds_pass ? step : (step == 0 ? bucket_count - 1 : step - 1);
    const std::uint64_t first = b * bucket, count = std::min(bucket, n - first);
    if (centroid_cache.data != nullptr) {
      std::uint64_t* const out_codes = output(outputs.codes + first, codes, count, "setup.codes");
      device.launch("setup.codes", blocks_for(count, CentroidCodesKernel::block_threads),
                    CentroidCodesKernel{centroid_cache.data + first, count, quantizer, out_codes});
      download(outputs.codes + first, codes, out_codes, count, "setup.codes");
      continue;
    }
    const SetupGeometry g = resident                     ? geometry.from(first)
                            : step == 0 && bounds_pass ? geometry
                                                       : load_bucket(b, !bounds_pass);
    Aabb* const out_boxes = want_boxes ? output(outputs.boxes + first, boxes, count, "setup.boxes") : nullptr;
    Vec3f* const out_centroids =
        want_centroids ? output(outputs.centroids + first, centroids, count, "setup.centroids") : nullptr;
    std::uint64_t* const out_codes = output(outputs.codes + first, codes, count, "setup.codes");
    launch_setup_kernel<TriangleSetupKernel>(
        device, "setup.triangles", blocks_for(count, TriangleSetupKernel<SetupForm::corners>::block_threads), g,
        [&](auto k) {
          k.geometry = g;
          k.n = count;
          k.quantizer = quantizer;
          k.boxes = out_boxes;
          k.centroids = out_centroids;
          k.codes = out_codes;
          return k;
        });
    if (want_boxes) download(outputs.boxes + first, boxes, out_boxes, count, "setup.boxes");
    if (want_centroids) download(outputs.centroids + first, centroids, out_centroids, count, "setup.centroids");
    download(outputs.codes + first, codes, out_codes, count, "setup.codes");
  }
  return result;
}

}  // namespace ooc
