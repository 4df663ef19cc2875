/// \file
/// The setup stage of the build ("AABBs & Morton codes setup", Table 3 of §7): the bounds
/// of the scene and of the triangle centroids, then each triangle's box, centroid and
/// 60-bit Morton code. Both passes run on the device bucket by bucket through the arena:
/// the host gathers a bucket's corners (9 floats a triangle, whatever the index width),
/// uploads them, the kernels run, the results come back; so a scene of any size goes
/// through an arena of any capacity that holds one bucket.
#pragma once

#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/scene/aabb.hpp"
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
  return (u & 0x80000000u) ? ~u : (u | 0x80000000u);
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

/// Kernel: reduces the boxes and centroids of `n` triangles (corners, 3 a triangle) into
/// 12 order keys (`BoundsSlot`), one tree reduction per block and one atomic min per
/// block and slot.
struct SceneBoundsKernel {
  static constexpr std::uint32_t block_threads = 256;  ///< Threads per block.
  /// Per-slot partial minima of the block's threads, as order keys (integers, so the
  /// reduction has one total order, signed zeros included).
  struct Shared {
    std::uint32_t key[bounds_slot_count][block_threads];
  };
  const Vec3f* corners;  ///< 3 corners per triangle, in device memory.
  std::uint64_t n;       ///< Triangles.
  std::uint32_t* keys;   ///< 12 keys in device memory, initialised to all-ones.

  /// Runs one block.
  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n) {
        for (std::uint32_t s = 0; s < bounds_slot_count; ++s) shared.key[s][t] = 0xFFFFFFFFu;
        return;
      }
      Aabb box = Aabb::empty();
      for (std::uint32_t c = 0; c < 3; ++c) box.grow(corners[3 * i + c]);
      const Vec3f centroid = triangle_centroid(box);
      for (int a = 0; a < 3; ++a) {
        shared.key[bounds_lo + a][t] = float_order_key(box.lo[a]);
        shared.key[bounds_neg_hi + a][t] = float_order_key(-box.hi[a]);
        shared.key[centroid_lo + a][t] = float_order_key(centroid[a]);
        shared.key[centroid_neg_hi + a][t] = float_order_key(-centroid[a]);
      }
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

/// Kernel: each triangle's box, centroid and Morton code from its corners.
struct TriangleSetupKernel {
  static constexpr std::uint32_t block_threads = 256;  ///< Threads per block.
  const Vec3f* corners;       ///< 3 corners per triangle, in device memory.
  std::uint64_t n;            ///< Triangles.
  MortonQuantizer quantizer;  ///< Of the whole scene's centroid bounds.
  Aabb* boxes;                ///< Out: n boxes (device), or nullptr.
  Vec3f* centroids;           ///< Out: n centroids (device), or nullptr.
  std::uint64_t* codes;       ///< Out: n Morton codes (device).

  /// Runs one block.
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n) return;
      Aabb box = Aabb::empty();
      for (std::uint32_t c = 0; c < 3; ++c) box.grow(corners[3 * i + c]);
      const Vec3f centroid = triangle_centroid(box);
      if (boxes != nullptr) boxes[i] = box;
      if (centroids != nullptr) centroids[i] = centroid;
      codes[i] = morton60(centroid, quantizer);
    });
  }
};

/// How the setup stage runs.
struct SetupConfig {
  /// Triangles per bucket; 0 = as many as the arena's largest free block holds. The paper
  /// sorts buckets of S_b = 32M keys (§5.1); setup only needs its bucket to fit.
  std::uint64_t bucket_triangles = 0;
  bool boxes = true;      ///< Produce each triangle's box.
  bool centroids = true;  ///< Produce each triangle's centroid.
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
  Aabb bounds = Aabb::empty();           ///< Bounds of every triangle.
  Aabb centroid_bounds = Aabb::empty();  ///< Bounds of the centroids (what codes quantize).
  std::uint64_t buckets = 0;             ///< Buckets per pass.
  std::uint64_t bucket_triangles = 0;    ///< Triangles per bucket.
};

/// Arena bytes one bucket of `triangles` needs (corners, boxes, centroids, codes, keys).
template <class Device>
std::uint64_t setup_bucket_bytes(std::uint64_t triangles, bool boxes = true, bool centroids = true) {
  using Arena = DeviceArena<Device>;
  return Arena::template footprint<Vec3f>(3 * triangles) + (boxes ? Arena::template footprint<Aabb>(triangles) : 0) +
         (centroids ? Arena::template footprint<Vec3f>(triangles) : 0) +
         Arena::template footprint<std::uint64_t>(triangles) +
         Arena::template footprint<std::uint32_t>(bounds_slot_count);
}

namespace detail {
// Gathers the corners of triangles [first, first + count) into `out` (host, parallel).
inline void gather_corners(const TriangleView& view, std::uint64_t first, std::uint64_t count, Vec3f* out) {
  const std::int64_t n = std::int64_t(count);
#pragma omp parallel for schedule(static)
  for (std::int64_t k = 0; k < n; ++k)
    for (std::uint32_t c = 0; c < 3; ++c) out[3 * k + c] = view.corner(first + std::uint64_t(k), c);
}
}  // namespace detail

/// Runs the setup stage over `scene` on the arena's device: pass 1 reduces the scene and
/// centroid bounds, pass 2 writes boxes, centroids and codes to `outputs`. Bit-identical
/// for any bucket size, arena capacity, thread count and thread order. Throws
/// ArenaOverflow when not even a one-triangle bucket fits.
template <class Device>
SetupResult compute_scene_setup(DeviceArena<Device>& arena, const Scene& scene, const SetupOutputs& outputs,
                                const SetupConfig& config = {}) {
  SetupResult result;
  const std::uint64_t n = scene.triangle_count();
  if (outputs.codes == nullptr) throw std::invalid_argument("ooc: compute_scene_setup needs an output for the codes");
  if (n == 0) return result;
  const bool want_boxes = config.boxes && outputs.boxes != nullptr;
  const bool want_centroids = config.centroids && outputs.centroids != nullptr;

  // Pick the bucket: the configured size, or the most that the largest free block holds.
  std::uint64_t bucket = config.bucket_triangles;
  if (bucket == 0) {
    // The largest bucket whose buffers fit the largest free block (binary search: the
    // footprint rounds each buffer up, so it is not linear in the triangles).
    const std::uint64_t room = arena.largest_free_block();
    std::uint64_t lo = 1, hi = n;
    while (lo < hi) {
      const std::uint64_t mid = lo + (hi - lo + 1) / 2;
      if (setup_bucket_bytes<Device>(mid, want_boxes, want_centroids) <= room)
        lo = mid;
      else
        hi = mid - 1;
    }
    bucket = lo;
  }
  bucket = std::min(bucket, n);
  result.bucket_triangles = bucket;
  result.buckets = (n + bucket - 1) / bucket;

  Device& device = arena.device();
  DeviceSpan<Vec3f> corners = arena.template allocate<Vec3f>(3 * bucket, "setup.corners");
  DeviceSpan<std::uint32_t> keys = arena.template allocate<std::uint32_t>(bounds_slot_count, "setup.bounds_keys");
  std::vector<Vec3f> staging(std::size_t(3 * bucket));
  const TriangleView view = scene.view();

  // Pass 1: scene bounds and centroid bounds.
  std::uint32_t host_keys[bounds_slot_count];
  for (std::uint32_t& k : host_keys) k = 0xFFFFFFFFu;
  arena.upload(keys, host_keys, "setup.bounds_keys");
  for (std::uint64_t first = 0; first < n; first += bucket) {
    const std::uint64_t count = std::min(bucket, n - first);
    detail::gather_corners(view, first, count, staging.data());
    arena.upload(corners, 0, staging.data(), 3 * count, "setup.corners");
    device.launch("setup.bounds", blocks_for(count, SceneBoundsKernel::block_threads),
                  SceneBoundsKernel{corners.data, count, keys.data});
  }
  arena.download(host_keys, keys, "setup.bounds_keys");
  arena.free(keys);
  for (int a = 0; a < 3; ++a) {
    float* lo[2] = {&result.bounds.lo.x, &result.centroid_bounds.lo.x};
    float* hi[2] = {&result.bounds.hi.x, &result.centroid_bounds.hi.x};
    lo[0][a] = float_from_order_key(host_keys[bounds_lo + a]);
    hi[0][a] = -float_from_order_key(host_keys[bounds_neg_hi + a]);
    lo[1][a] = float_from_order_key(host_keys[centroid_lo + a]);
    hi[1][a] = -float_from_order_key(host_keys[centroid_neg_hi + a]);
  }

  // Pass 2: boxes, centroids and codes, bucket by bucket.
  const MortonQuantizer quantizer = MortonQuantizer::of(result.centroid_bounds);
  DeviceSpan<Aabb> boxes{};
  DeviceSpan<Vec3f> centroids{};
  if (want_boxes) boxes = arena.template allocate<Aabb>(bucket, "setup.boxes");
  if (want_centroids) centroids = arena.template allocate<Vec3f>(bucket, "setup.centroids");
  DeviceSpan<std::uint64_t> codes = arena.template allocate<std::uint64_t>(bucket, "setup.codes");
  for (std::uint64_t first = 0; first < n; first += bucket) {
    const std::uint64_t count = std::min(bucket, n - first);
    detail::gather_corners(view, first, count, staging.data());
    arena.upload(corners, 0, staging.data(), 3 * count, "setup.corners");
    device.launch("setup.triangles", blocks_for(count, TriangleSetupKernel::block_threads),
                  TriangleSetupKernel{corners.data, count, quantizer, want_boxes ? boxes.data : nullptr,
                                      want_centroids ? centroids.data : nullptr, codes.data});
    if (want_boxes) arena.download(outputs.boxes + first, boxes, 0, count, "setup.boxes");
    if (want_centroids) arena.download(outputs.centroids + first, centroids, 0, count, "setup.centroids");
    arena.download(outputs.codes + first, codes, 0, count, "setup.codes");
  }
  arena.free(codes);
  if (want_centroids) arena.free(centroids);
  if (want_boxes) arena.free(boxes);
  arena.free(corners);
  return result;
}

}  // namespace ooc
