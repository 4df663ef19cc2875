/// \file
/// Stage 3a of the out-of-core HLBVH emission (§5.2.3 "Splitting Nodes' Geometry",
/// Figures 7–8): for a round of large roots, each root's triangles are gathered from the
/// global scene arrays through paging and relocated into a compact local index–vertex
/// buffer, each vertex once per root.
///
/// One round, for R roots of M triangles in all (device arrays from the caller's scope):
/// - NodeLength (the roots' counts) goes up; its exclusive scan gives each root's first
///   slot; head flags mark those slots, and NSF holds 1 everywhere but the root's first
///   sorted position at its head; the segmented inclusive scan of NSF is TIP, each slot's
///   sorted position.
/// - STI = the sorted triangle indices at TIP, through paging; VI = their three vertex
///   indices from the scene's index buffer, through paging.
/// - The (root, vertex) keys of Figure 8 are sorted with the corner as value; head flags VH
///   mark each key unlike its predecessor, and their scan SVH numbers the distinct pairs,
///   so a corner's local index is its key's number within its root. The roots' corners are
///   contiguous and in root order already, so the sort is segmented: one block a root sorts
///   the root's vertex ids in the cache (`block_radix_sort`) and scans its own VH, which is
///   the order and the numbers the global sort of (root << 32 | vertex) gives, without its
///   passes through memory. A root whose ids span a range no wider than three words a
///   corner skips the sort: it marks its ids in a table over the range and scans the
///   table, which gives the same numbers. A scan of the roots' distinct counts gives their
///   vertex bases.
/// - The distinct vertices come from the scene's vertex buffer through paging.
/// The result stays in the arena for stage 3b (hlbvh_builder.hpp), which writes it back
/// with the treelets. Kernel-side work is identical on every device, so the local buffers
/// are too: vertices come out by ascending scene id within each root.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/block_radix_sort.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/byte_match.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/device_segmented_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/fill_kernels.hpp"
#include "ooc/memory/paged_array.hpp"
#include "ooc/memory/round_driver.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// Three vertex indices of a triangle, the page element of the paged index buffer (so a
/// triangle never straddles two pages).
struct TriangleIndices {
  std::uint32_t v[3];  ///< Scene vertex ids.
};
static_assert(sizeof(TriangleIndices) == 12, "a triangle's indices are 12 bytes");

/// The device arrays of one round's local geometry (owned by the caller's ArenaScope).
struct RoundGeometry {
  std::uint64_t roots = 0;                     ///< R.
  std::uint64_t triangles = 0;                 ///< M.
  std::uint64_t vertices = 0;                  ///< Distinct (root, vertex) pairs.
  DeviceSpan<std::uint32_t> first_slot{};      ///< R + 1: scan of NodeLength (root r's first triangle slot).
  DeviceSpan<std::uint32_t> vertex_base{};     ///< R + 1: root r's first local vertex.
  DeviceSpan<std::uint32_t> local_indices{};   ///< 3M: per corner, its vertex within its root.
  DeviceSpan<Vec3f> local_vertices{};          ///< Up to 3M: the vertices, root by root.
  std::vector<std::uint32_t> host_vertex_base;  ///< The same as `vertex_base`, on the host.
};

/// What stage 3a moved and ran.
struct GeometrySplitStats {
  std::uint64_t paging_runs = 0;     ///< Round-driver runs (three a round).
  std::uint64_t paging_rounds = 0;   ///< Their launches.
  std::uint64_t pages_uploaded = 0;  ///< Pages of order, indices and vertices.
};

namespace detail {

/// Heads and NSF for root r: a head at its first slot, holding the root's first sorted position.
struct MarkRootHeadsKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const std::uint32_t* first_slot;      ///< Scan of NodeLength.
  const std::uint32_t* root_first;      ///< Each root's first sorted position.
  std::uint32_t* heads;                 ///< M flags, zero-filled.
  std::uint32_t* nsf;                   ///< M values, one-filled.
  std::uint64_t roots;                  ///< R.
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t r = block.global_thread(t);
      if (r >= roots) return;
      heads[first_slot[r]] = 1;
      nsf[first_slot[r]] = root_first[r];
    });
  }
};

/// Slots ahead that VI's gather hints when its pool outgrows the device's cache.
inline constexpr std::uint32_t vi_prefetch_ahead = 32;

/// out[k] = src[index[k]], through paging: STI from the sorted ids at TIP, and VI from
/// the index buffer at STI.
template <class T>
struct PagedGatherKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const std::uint32_t* index;  ///< Where each slot reads.
  PagedView<T> src;            ///< The paged host array.
  T* out;                      ///< One value a slot.
  std::uint32_t* status;       ///< Round-driver flags.
  std::uint64_t slots;         ///< Slots.
  /// How many slots ahead a thread hints its source (`PagedView::prefetch`; 0: none). A
  /// scattered gather — VI, the sorted triangles' rows of the index buffer — waits on
  /// nearly every read, which a hint a quarter of a block ahead overlaps (4M triangles,
  /// in-core: `stage3a.vi.round` 29 ms, 14.5 ms with 32); a sequential one (STI) needs none.
  std::uint32_t prefetch_ahead = 0;
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t k = block.global_thread(t);
      if (prefetch_ahead != 0 && k + prefetch_ahead < slots) src.prefetch(block, index[k + prefetch_ahead]);
      if (k >= slots || status[k] == 0) return;
      T value;
      if (!src.read(block, index[k], std::uint32_t(k), value)) return;
      out[k] = value;
      status[k] = 0;
    });
  }
};

/// Bit k set where `marks[k]` (k < 16) is 1: the set ids of a group of 16 marks, in order.
OOC_HD inline std::uint32_t mark_mask(const std::uint8_t* marks) { return byte_match_mask(marks, 1); }

/// Kernel: the vertex deduplication of one root a block (Figure 8's keys, sort, VH and
/// SVH, segmented by root). Block r numbers its root's distinct scene vertex ids in
/// ascending order: each corner's local index is its id's number, the distinct ids go in
/// order to the front of the root's run of `unique`, and `distinct[r]` is their count.
///
/// Two ways give the same numbers. When the root's id range (largest less least, plus one)
/// fits its scratch (`numbers_by_table`), the block marks the ids present in a byte a
/// range id, scans the marks (the range's VH and SVH) into a table of numbers over the
/// range, and reads each corner's number from the table: two passes over the corners
/// (mark, read) and three over the marks (clear, count, number), against a sort's two to
/// four passes of count and scatter. The marks are counted and numbered 16 at a time, a
/// set-bit mask of them (`detail::mark_mask`): the number pass loops over the ids present
/// only, where a branch on each mark had been mispredicted at about every other id (4M
/// triangles in-core, 2.1 ids of range a corner: the dedup 28-30 -> 24-25 ms).
/// Otherwise it sorts the ids less the least as keys, with the corners as values
/// (`block_radix_sort`, in the cache), marks each key unlike its predecessor (VH) and
/// scans the marks (SVH), as Figure 8 does.
struct DedupRootVerticesKernel {
  static constexpr std::uint32_t block_threads = detail::radix_block_threads;  ///< Threads per block.
  /// Shared storage: the sort's counters, the VH scan, each thread's id range.
  struct Shared {
    BlockRadixSortStorage<block_threads> sort;           ///< The sort's counters.
    BlockScanStorage<std::uint32_t, block_threads> scan;  ///< Heads a thread, then its first number.
    std::uint32_t lo[block_threads];                     ///< Least id of the thread's corners.
    std::uint32_t hi[block_threads];                     ///< Largest id of the thread's corners.
  };
  /// Scratch words a corner: the sort's keys, values and values' double buffer, or the
  /// table and the marks.
  static constexpr std::uint32_t scratch_words = 3;
  /// Words of the table and marks over an id range of `size` ids: a number a word, then a
  /// mark a byte in whole groups of 16.
  OOC_HD static constexpr std::uint64_t table_words(std::uint64_t size) { return size + 4 * ((size + 15) / 16); }
  /// True when a root of `corners` corners whose ids span `range` (largest less least)
  /// numbers them through the table: its table and marks fit the root's scratch (and
  /// their sizes 32-bit words).
  OOC_HD static constexpr bool numbers_by_table(std::uint32_t range, std::uint32_t corners) {
    return range < 0xFFFFFFF0u && table_words(std::uint64_t(range) + 1) <= std::uint64_t(scratch_words) * corners;
  }
  const std::uint32_t* first_slot;  ///< R + 1: root r's triangles are slots [first_slot[r], first_slot[r + 1]).
  const TriangleIndices* vi;        ///< M: each slot's scene vertex ids.
  std::uint32_t* scratch;           ///< 3 * 3M: root r's three words a corner from 9 * first_slot[r].
  std::uint32_t* unique;            ///< 3M: the sort's key double buffer, then each root's distinct ids first.
  std::uint32_t* local_indices;     ///< Out, 3M: per corner, its vertex within its root.
  std::uint32_t* distinct;          ///< Out, R: each root's distinct vertices.

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t r = block.index();
    const std::uint64_t slot0 = first_slot[r], base = 3 * slot0;
    const std::uint32_t m = std::uint32_t(3 * (first_slot[r + 1] - slot0));
    // The root's corners' ids, three a triangle (TriangleIndices is three packed words).
    const std::uint32_t* ids = reinterpret_cast<const std::uint32_t*>(vi + slot0);
    std::uint32_t* work = scratch + scratch_words * base;
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, m);
      std::uint32_t lo = 0xFFFFFFFFu, hi = 0;
      for (std::uint64_t i = s.begin; i < s.end; ++i) {
        lo = ids[i] < lo ? ids[i] : lo;
        hi = ids[i] > hi ? ids[i] : hi;
      }
      shared.lo[t] = lo;
      shared.hi[t] = hi;
    });
    std::uint32_t lo = 0xFFFFFFFFu, hi = 0;
    for (std::uint32_t t = 0; t < block_threads; ++t) {
      lo = shared.lo[t] < lo ? shared.lo[t] : lo;
      hi = shared.hi[t] > hi ? shared.hi[t] : hi;
    }
    const std::uint32_t range = hi - lo;
    if (numbers_by_table(range, m))
      number_by_table(block, shared, ids, lo, range + 1, work, r, base, m);
    else
      number_by_sort(block, shared, ids, lo, range, work, r, base, m);
  }

 private:
  template <class Block>
  OOC_HD void number_by_table(Block& block, Shared& shared, const std::uint32_t* ids, std::uint32_t lo,
                              std::uint32_t size, std::uint32_t* table, std::uint64_t r, std::uint64_t base,
                              std::uint32_t m) const {
    // The marks after the table, in whole groups of 16 (the last one's tail stays clear).
    const std::uint32_t groups = (size + 15) / 16;
    std::uint8_t* marks = reinterpret_cast<std::uint8_t*>(table + size);
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, groups);
      for (std::uint64_t i = 16 * s.begin; i < 16 * s.end; ++i) marks[i] = 0;
    });
    // Threads mark the same byte only with the same value.
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, m);
      for (std::uint64_t i = s.begin; i < s.end; ++i) marks[ids[i] - lo] = 1;
    });
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, groups);
      std::uint32_t heads = 0;
      for (std::uint64_t g = s.begin; g < s.end; ++g) heads += count_set_bits32(mark_mask(marks + 16 * g));
      shared.scan.items[t] = heads;
    });
    const std::uint32_t total = block_exclusive_scan(block, shared.scan, Plus{}, 0u);
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, groups);
      std::uint32_t number = shared.scan.items[t];  // SVH: distinct ids before the share
      for (std::uint64_t g = s.begin; g < s.end; ++g)
        for (std::uint32_t mask = mark_mask(marks + 16 * g); mask != 0; mask &= mask - 1) {
          const std::uint32_t id = std::uint32_t(16 * g) + count_trailing_zeros32(mask);
          unique[base + number] = id + lo;
          table[id] = number++;
        }
      if (t == 0) distinct[r] = total;
    });
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, m);
      for (std::uint64_t i = s.begin; i < s.end; ++i) local_indices[base + i] = table[ids[i] - lo];
    });
  }

  template <class Block>
  OOC_HD void number_by_sort(Block& block, Shared& shared, const std::uint32_t* ids, std::uint32_t lo,
                             std::uint32_t range, std::uint32_t* work, std::uint64_t r, std::uint64_t base,
                             std::uint32_t m) const {
    std::uint32_t* k = work;
    std::uint32_t* v = work + m;
    // The keys are the ids less the root's least one: the sort then runs over the bits of
    // the root's id range alone.
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, m);
      for (std::uint64_t i = s.begin; i < s.end; ++i) {
        k[i] = ids[i] - lo;
        v[i] = std::uint32_t(i);
      }
    });
    // Every bit up to the range's top may vary.
    const std::uint32_t varying = range == 0 ? 0u : 0xFFFFFFFFu >> (count_leading_zeros64(range) - 32);
    block_radix_sort(block, shared.sort, k, v, unique + base, work + 2 * m, m, false, 0, 32, varying);
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, m);
      std::uint32_t heads = 0;
      for (std::uint64_t i = s.begin; i < s.end; ++i) heads += (i == 0 || k[i] != k[i - 1]) ? 1u : 0u;
      shared.scan.items[t] = heads;
    });
    const std::uint32_t total = block_exclusive_scan(block, shared.scan, Plus{}, 0u);
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, m);
      std::uint32_t number = shared.scan.items[t];  // SVH: distinct keys before the share
      for (std::uint64_t i = s.begin; i < s.end; ++i) {
        if (i == 0 || k[i] != k[i - 1]) unique[base + number++] = k[i] + lo;
        local_indices[base + v[i]] = number - 1;
      }
      if (t == 0) distinct[r] = total;
    });
  }
};

/// Kernel: the distinct vertices of one root a block, through paging: root r's i-th
/// distinct id (`unique`) loads into vertex slot `vertex_base[r] + i`, which is also the
/// thread of the paging run (one a vertex slot, not one a corner: the run's flags are a
/// sixth as many on a closed mesh).
struct LoadLocalVerticesKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const std::uint32_t* first_slot;   ///< R + 1 (see DedupRootVerticesKernel).
  const std::uint32_t* unique;       ///< 3M: each root's distinct ids first.
  const std::uint32_t* vertex_base;  ///< R + 1: each root's first vertex slot.
  PagedView<Vec3f> positions;        ///< The scene's vertex buffer.
  Vec3f* local_vertices;             ///< Out: the round's vertices, root by root.
  std::uint32_t* status;             ///< Round-driver flags, one a vertex slot.
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    const std::uint64_t r = block.index();
    const std::uint32_t* ids = unique + 3 * std::uint64_t(first_slot[r]);
    const std::uint64_t v0 = vertex_base[r], d = vertex_base[r + 1] - v0;
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, d);
      for (std::uint64_t i = s.begin; i < s.end; ++i) {
        const std::uint64_t j = v0 + i;
        if (status[j] == 0) continue;
        if (!positions.read(block, ids[i], std::uint32_t(j), local_vertices[j])) continue;
        status[j] = 0;
      }
    });
  }
};

}  // namespace detail

/// The scene's arrays stage 3a pages from (host memory; the scene keeps them).
struct GeometrySources {
  const std::uint32_t* order = nullptr;          ///< Scene triangle at each sorted position (N).
  std::uint64_t triangles = 0;                   ///< N.
  const TriangleIndices* indices = nullptr;      ///< The scene's index buffer (32-bit indices).
  const Vec3f* positions = nullptr;              ///< The scene's vertex buffer.
  std::uint64_t vertices = 0;                    ///< Vertices.
};

/// Page slots of a paged array of `size` elements of `element_bytes` in `pool_bytes`: at
/// least one, at most its pages.
inline std::uint64_t geometry_pool_slots(std::uint64_t pool_bytes, std::uint64_t size, std::uint64_t element_bytes,
                                         std::uint32_t page_elements) {
  const std::uint64_t pages = (size + page_elements - 1) / page_elements;
  std::uint64_t slots = pool_bytes / (std::uint64_t(page_elements) * element_bytes);
  slots = slots < 1 ? 1 : slots;
  return slots < pages ? slots : (pages > 0 ? pages : 1);
}

namespace detail {
/// Temporary bytes of the round's scans.
inline std::uint64_t geometry_temp_bytes(std::uint64_t m, std::uint64_t r) {
  return std::max<std::uint64_t>(device_scan_temp_bytes<std::uint32_t>(r), device_segmented_scan_temp_bytes<std::uint32_t>(m));
}
}  // namespace detail

/// Arena bytes of what a stage 3a round of M triangles over R roots leaves for stage 3b:
/// the roots' slots and vertex bases, the local indices and (at most one a corner) vertices.
template <class Device>
std::uint64_t geometry_kept_bytes(std::uint64_t m, std::uint64_t r) {
  using Arena = DeviceArena<Device>;
  return 2 * Arena::template footprint<std::uint32_t>(r + 1) + Arena::template footprint<std::uint32_t>(3 * m) +
         Arena::template footprint<Vec3f>(3 * m);
}

/// Arena bytes a stage 3a round of M triangles over R roots takes at its peak, beside the
/// pools: what it keeps and its temporaries (root firsts, heads, TIP, STI, VI, the sort's
/// keys and values with their double buffers, the distinct counts, scan space, the round
/// driver's flags).
template <class Device>
std::uint64_t geometry_round_bytes(std::uint64_t m, std::uint64_t r) {
  using Arena = DeviceArena<Device>;
  const std::uint64_t corners = 3 * m;
  return geometry_kept_bytes<Device>(m, r) + Arena::template footprint<std::uint32_t>(r) +
         3 * Arena::template footprint<std::uint32_t>(m) + Arena::template footprint<TriangleIndices>(m) +
         Arena::template footprint<std::uint32_t>(detail::DedupRootVerticesKernel::scratch_words * corners) +
         Arena::template footprint<std::uint32_t>(corners) + Arena::template footprint<std::uint32_t>(r) +
         Arena::template footprint<unsigned char>(detail::geometry_temp_bytes(m, r)) +
         RoundDriver<Device>::arena_bytes(corners);
}

/// The three paged arrays stage 3a gathers from — the sorted triangle order, the index
/// buffer, the vertex buffer — alive for all of stage 3, their pages kept resident from
/// round to round with LRU eviction: consecutive rounds cover neighbouring Morton ranges,
/// which mostly reference the same pages.
template <class Device>
struct GeometryPools {
  PagedArray<std::uint32_t, Device> order;        ///< Scene triangle at each sorted position.
  PagedArray<TriangleIndices, Device> indices;    ///< The index buffer.
  PagedArray<Vec3f, Device> positions;            ///< The vertex buffer.

  /// Pools of `slots[0..2]` slots (see `geometry_pool_slots`) over `src`.
  GeometryPools(DeviceArena<Device>& arena, const GeometrySources& src, const std::uint64_t slots[3],
                std::uint32_t page_elements)
      : order(arena, const_cast<std::uint32_t*>(src.order), src.triangles, slots[0], page_elements, "order"),
        indices(arena, const_cast<TriangleIndices*>(src.indices), src.triangles, slots[1], page_elements, "indices"),
        positions(arena, const_cast<Vec3f*>(src.positions), src.vertices, slots[2], page_elements, "positions") {
    order.keep_resident(true);
    indices.keep_resident(true);
    positions.keep_resident(true);
  }
};

/// The slots of each of the three pools when `pool_bytes` are split among them in
/// proportion to their arrays' bytes (at least one slot each).
inline void geometry_pool_split(const GeometrySources& src, std::uint64_t pool_bytes, std::uint32_t page_elements,
                                std::uint64_t slots[3]) {
  const double bytes[3] = {4.0 * double(src.triangles), 12.0 * double(src.triangles), 12.0 * double(src.vertices)};
  const double total = bytes[0] + bytes[1] + bytes[2];
  const std::uint64_t element[3] = {4, 12, 12}, size[3] = {src.triangles, src.triangles, src.vertices};
  for (int a = 0; a < 3; ++a) {
    const double share = total > 0 ? double(pool_bytes) * bytes[a] / total : 0.0;
    slots[a] = geometry_pool_slots(std::uint64_t(share), size[a], element[a], page_elements);
  }
}

/// Arena bytes of the three pools with `pool_bytes` split among them (tables included).
template <class Device>
std::uint64_t geometry_pools_bytes(const GeometrySources& src, std::uint64_t pool_bytes, std::uint32_t page_elements) {
  std::uint64_t slots[3];
  geometry_pool_split(src, pool_bytes, page_elements, slots);
  return PagedArray<std::uint32_t, Device>::arena_bytes(src.triangles, page_elements, slots[0]) +
         PagedArray<TriangleIndices, Device>::arena_bytes(src.triangles, page_elements, slots[1]) +
         PagedArray<Vec3f, Device>::arena_bytes(src.vertices, page_elements, slots[2]);
}

/// Stage 3a for one round: the roots `root_first[r]`, `root_count[r]` (host, sorted
/// positions, r < R, together M triangles) get their local geometry in `scope`, gathered
/// through `pools`. Throws ArenaOverflow when the round does not fit.
template <class Device>
RoundGeometry split_round_geometry(DeviceArena<Device>& arena, ArenaScope<Device>& scope, GeometryPools<Device>& pools,
                                   const std::vector<std::uint32_t>& root_first,
                                   const std::vector<std::uint32_t>& root_count, const PagingConfig& paging,
                                   GeometrySplitStats& stats) {
  RoundGeometry g;
  const std::uint64_t r = root_first.size();
  std::uint64_t m = 0;
  for (std::uint32_t c : root_count) m += c;
  g.roots = r;
  g.triangles = m;
  if (r == 0) return g;
  Device& device = arena.device();
  auto counted = arena.counted_device("stage3a.scan");
  const std::uint64_t corners = 3 * m;

  // NodeLength and its scan; heads and NSF; TIP by the segmented scan.
  // What stage 3b reads stays in the caller's scope; the rest is freed on return, so 3b
  // gets that room back (allocated after the kept arrays, it frees as one block).
  g.first_slot = scope.template allocate<std::uint32_t>(r + 1, "stage3a.first_slot");
  g.vertex_base = scope.template allocate<std::uint32_t>(r + 1, "stage3a.vertex_base");
  g.local_indices = scope.template allocate<std::uint32_t>(corners, "stage3a.local_indices");
  g.local_vertices = scope.template allocate<Vec3f>(corners, "stage3a.local_vertices");
  ArenaScope<Device> temporaries(arena);
  auto first_dev = temporaries.template allocate<std::uint32_t>(r, "stage3a.root_first");
  auto heads = temporaries.template allocate<std::uint32_t>(m, "stage3a.heads");
  auto tip = temporaries.template allocate<std::uint32_t>(m, "stage3a.tip");
  auto sti = temporaries.template allocate<std::uint32_t>(m, "stage3a.sti");
  auto vi = temporaries.template allocate<TriangleIndices>(m, "stage3a.vi");
  auto scratch = temporaries.template allocate<std::uint32_t>(detail::DedupRootVerticesKernel::scratch_words * corners,
                                                              "stage3a.dedup_scratch");
  auto unique = temporaries.template allocate<std::uint32_t>(corners, "stage3a.unique");
  auto distinct = temporaries.template allocate<std::uint32_t>(r, "stage3a.distinct");
  const std::uint64_t temp_bytes = detail::geometry_temp_bytes(m, r);
  auto temp = temporaries.template allocate<unsigned char>(temp_bytes, "stage3a.temp");

  arena.upload(first_dev, 0, root_first.data(), r, "stage3a.root_first");
  arena.upload(g.vertex_base, 0, root_count.data(), r, "stage3a.node_length");  // NodeLength, scanned below
  const std::uint32_t total = device_exclusive_sum(counted, g.vertex_base.data, g.first_slot.data, r, temp.data, temp_bytes);
  if (total != m) throw std::logic_error("ooc: stage 3a: the roots' lengths do not add up");
  arena.upload(g.first_slot, r, &total, 1, "stage3a.first_slot");  // the end of the last root
  device.launch("stage3a.fill", blocks_for(m, FillKernel<std::uint32_t>::block_threads),
                FillKernel<std::uint32_t>{heads.data, m, 0u});
  device.launch("stage3a.fill", blocks_for(m, FillKernel<std::uint32_t>::block_threads),
                FillKernel<std::uint32_t>{tip.data, m, 1u});
  device.launch("stage3a.heads", blocks_for(r, detail::MarkRootHeadsKernel::block_threads),
                detail::MarkRootHeadsKernel{g.first_slot.data, first_dev.data, heads.data, tip.data, r});
  device_segmented_inclusive_scan(counted, tip.data, heads.data, tip.data, m, Plus{}, std::uint32_t(0), temp.data,
                                  temp_bytes);

  // STI and VI through paging.
  RoundDriver<Device> driver(arena, paging);
  auto account = [&](const PagingStats& run) {
    ++stats.paging_runs;
    stats.paging_rounds += run.rounds;
    stats.pages_uploaded += run.pages_uploaded;
  };
  {
    auto& order = pools.order;
    account(driver.run(
        "stage3a.sti", m,
        [&](const PagingRound& round) {
          device.launch(round.label, blocks_for(m, detail::PagedGatherKernel<std::uint32_t>::block_threads),
                        detail::PagedGatherKernel<std::uint32_t>{tip.data, order.view(), sti.data, round.status.data, m});
        },
        order));
  }
  {
    auto& indices = pools.indices;
    // Hints pay where the pool outgrows the device's cache (an arena that holds the
    // scene); a pool that fits it has its pages at hand, and the hints cost their reads
    // (1/16 of the 4M shelves: `stage3a.vi.round` 21-26 ms without, 30-31 ms with).
    const bool scattered = indices.slots() * indices.page_elements() * sizeof(TriangleIndices) > device.cache_bytes();
    const std::uint32_t ahead = scattered ? detail::vi_prefetch_ahead : 0u;
    account(driver.run(
        "stage3a.vi", m,
        [&](const PagingRound& round) {
          device.launch(round.label, blocks_for(m, detail::PagedGatherKernel<TriangleIndices>::block_threads),
                        detail::PagedGatherKernel<TriangleIndices>{sti.data, indices.view(), vi.data,
                                                                   round.status.data, m, ahead});
        },
        indices));
  }

  // Per-root vertex deduplication (sorted keys, VH, SVH), then the roots' vertex bases.
  device.launch("stage3a.dedup", r,
                detail::DedupRootVerticesKernel{g.first_slot.data, vi.data, scratch.data, unique.data,
                                                g.local_indices.data, distinct.data});
  const std::uint32_t vertices =
      device_exclusive_sum(counted, distinct.data, g.vertex_base.data, r, temp.data, temp_bytes);
  arena.upload(g.vertex_base, r, &vertices, 1, "stage3a.vertex_base");  // the end of the last root
  g.vertices = vertices;
  {
    auto& positions = pools.positions;
    account(driver.run(
        "stage3a.vertices", vertices,
        [&](const PagingRound& round) {
          device.launch(round.label, r,
                        detail::LoadLocalVerticesKernel{g.first_slot.data, unique.data, g.vertex_base.data,
                                                        positions.view(), g.local_vertices.data, round.status.data});
        },
        positions));
  }
  g.host_vertex_base.resize(r + 1);
  arena.download(g.host_vertex_base.data(), g.vertex_base, "stage3a.vertex_base");
  return g;
}

}  // namespace ooc
