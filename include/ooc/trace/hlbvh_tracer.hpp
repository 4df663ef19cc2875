/// \file
/// The out-of-core closest-hit traversal of §6 on a device: the top nodes uploaded once and
/// resident for the tracer's life (8-wide by default, trace/wide_bvh.hpp); every treelet a segment of a
/// `SegmentTable` paged into a pool of a byte budget; two stacks per ray, the top
/// stack kept in device memory across rounds and the treelet stack local to the kernel.
///
/// A trace runs in rounds. Each round one kernel launch continues every active ray from
/// its top stack (traverse.hpp); a ray that reaches a large root whose treelet is not in
/// the pool raises the treelet's request bit and passes over it (up to
/// `TracerConfig::deferred_treelets` of them), then stops for this round, still active,
/// with those large roots back on its top stack. Between rounds the host serves the requests
/// that fit (segment_table.hpp: ascending treelet id, FIFO by place), one copy a segment
/// (a round's copies in one batch),
/// and updates the table. Every active ray ends a round with a request raised, so a round
/// that raises none ends the batch: every top stack is empty. Each round with requests
/// serves at least one, whose rays advance, so rounds are bounded; `max_rounds` is a last
/// resort. Hits are bit-identical for any budget, placement, thread count, request
/// order and deferral: the closest hit is the minimum of (t, sorted position) over the
/// triangles hit.
///
/// Rays go to the device in batches that fit the arena beside the tracer's resident data
/// (`TracerConfig::max_batch_rays` at most): a ray, its best hit (32 bytes each), its top
/// stack (4 bytes an entry, `top_stack_entries`: what the top walk pushes plus
/// `deferred_treelets`) and its stack size. Hits come back
/// with the sorted position mapped to the scene triangle id on the host (`triangle_ids`
/// is not needed on the device).
#pragma once

#include <algorithm>
#include <cstdint>
#include <memory>
#include <type_traits>
#include <utility>
#include <stdexcept>
#include <string>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/size.hpp"
#include "ooc/memory/traffic.hpp"
#include "ooc/trace/intersect.hpp"
#include "ooc/trace/ray.hpp"
#include "ooc/trace/segment_table.hpp"
#include "ooc/trace/traverse.hpp"
#include "ooc/trace/wide_bvh.hpp"

namespace ooc {

/// How a tracer that widens the build's layout itself lays the leaves (WidenConfig).
enum class LeafCorners : std::uint32_t {
  /// In place when every treelet then fits the pool (`corners_in_place_fit`), indexed
  /// otherwise: the faster walk where it costs no traffic.
  automatic = 0,
  indexed = 1,   ///< Local indices and vertices (about 12 bytes a triangle).
  in_place = 2,  ///< The corners in place (36 bytes a triangle; trace/leaf_corners.hpp).
};

/// Options of the out-of-core tracer.
struct TracerConfig {
  /// Arena bytes of the treelet pool (§6's segment pool). 0: room for every treelet (in-core).
  /// At least the largest segment (rounded to 256 bytes), else TraceError.
  std::uint64_t segment_budget_bytes = 0;
  TriangleTest triangle_test = TriangleTest::watertight;  ///< Ray/triangle test (watertight by default).
  ServeOrder serve_order = ServeOrder::ascending_id;     ///< Which requests a round serves first.
  std::uint64_t max_rounds = 1u << 20;                    ///< Last-resort cap on rounds of one batch.
  std::uint64_t max_batch_rays = 1u << 20;                ///< Most rays on the device at once.
  /// When the pool holds every treelet, upload them all before the first round (one round a
  /// batch instead of one per treelet a ray meets in turn).
  bool preload_when_fits = true;
  /// Large roots a ray may pass over in a round when their treelets are not resident (their
  /// requests raised), going on with the rest of its top stack before it suspends; 0
  /// suspends at the first, as §6 gives it. Passing over uses each round's resident
  /// treelets fully, so a small budget needs fewer rounds and uploads; hits are the same
  /// bits either way. Costs 4 device bytes a ray each; at most `max_deferred_treelets`,
  /// and lowered to what the stacks leave beside a top walk that needs more than
  /// `max_traversal_stack` - 8 entries (`hlbvh_depths`).
  std::uint32_t deferred_treelets = 8;
  /// The leaves' form when the tracer widens an `Hlbvh` itself (the hits are the same bits
  /// in every form); a wide tracer's `config()` reports the form it traces (`indexed` or
  /// `in_place`), whoever chose it.
  LeafCorners leaf_corners = LeafCorners::automatic;
};

/// True when every treelet of `w` with its corners in place (`lay_corners_in_place`) fits
/// the pool of a tracer on `Device`: `pool_bytes`, or with 0 (every treelet) three
/// quarters of the arena's `free_bytes`, a quarter left for the rays, and never more than
/// those three quarters (a budget beyond the arena would not hold them).
template <class Device>
bool corners_in_place_fit(const WideHlbvh& w, std::uint64_t pool_bytes, std::uint64_t free_bytes) {
  using Table = SegmentTable<Device, WideHlbvh>;
  std::uint64_t units = 0;
  for (const WideTreeletSegment& s : corners_in_place_segments(w)) units += Table::units(s);
  const std::uint64_t room = free_bytes / 4 * 3;
  return units * Table::unit_bytes <= (pool_bytes != 0 && pool_bytes < room ? pool_bytes : room);
}

/// What one `trace` call did.
struct TraceStats {
  std::uint64_t rays = 0;              ///< Rays traced.
  std::uint64_t batches = 0;           ///< Ray batches.
  std::uint64_t rounds = 0;            ///< Traversal launches, over all batches.
  std::uint64_t requests = 0;          ///< Treelet requests raised (a treelet counts once a round).
  std::uint64_t segment_uploads = 0;   ///< Segments copied to the device.
  std::uint64_t segment_bytes_up = 0;  ///< Their bytes.
  std::uint64_t bytes_up = 0;          ///< Every byte host -> device (rays, tables, segments).
  std::uint64_t bytes_down = 0;        ///< Every byte device -> host (tables, hits).
  std::uint64_t resident_bytes = 0;    ///< Device bytes the tracer holds for its life (top nodes, table, pool).
  std::uint64_t batch_bytes = 0;       ///< Device bytes of one batch's ray buffers.
  std::uint64_t most_resident = 0;     ///< Most treelets resident at once (after a serve).
};

namespace detail {

/// Starts every ray of a batch: the root on its top stack, a miss as its best hit.
struct TraceInitKernel {
  static constexpr std::uint32_t block_threads = 256;
  const Ray* rays;
  Hit* best;
  std::uint32_t* stack_size;
  std::uint32_t* stacks;
  std::uint32_t stack_stride;
  std::uint32_t root_count;  // 1, or 0 for an empty hierarchy
  std::uint32_t root_entry;  // the top walk's entry of the root
  std::uint64_t n;
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n) return;
      best[i] = miss_hit(rays[i].tmax);
      stack_size[i] = root_count;
      stacks[i * stack_stride] = root_entry;
    });
  }
};

/// One round: continues every active ray from its top stack until done or suspended.
template <TriangleTest Test, class Segment, class TopView>
struct TraceRoundKernel {
  static constexpr std::uint32_t block_threads = 64;
  using View = decltype(segment_view(nullptr, Segment{}));  // the treelets' layout
  TopView top;
  SegmentTableView<Segment> segments;
  const Ray* rays;
  Hit* best;
  std::uint32_t* stack_size;
  std::uint32_t* stacks;
  std::uint32_t stack_stride;
  std::uint32_t deferred_treelets;  // capacity of each ray's passed-over list
  std::uint64_t n;
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    // Blocks take ray blocks in a scattered order (a multiplicative permutation by a
    // prime above any grid size): a back end that hands each worker a contiguous range of
    // blocks then still gets costly and cheap image regions mixed. Rays within a block stay
    // adjacent (coherent). Each ray's result depends on that ray alone.
    const std::uint64_t ray_block = std::uint64_t(block.index()) * 2654435761ull % block.grid_blocks();
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = ray_block * block_threads + t;
      if (i >= n) return;
      std::uint32_t sp = stack_size[i];
      if (sp == 0) return;
      // The top stack comes from device memory; its boxes are tested again when popped.
      std::uint32_t stack[max_traversal_stack];
      float stack_t[max_traversal_stack];
      std::uint32_t* saved = stacks + i * stack_stride;
      for (std::uint32_t s = 0; s < sp; ++s) {
        stack[s] = saved[s];
        stack_t[s] = untested_entry;
      }
      const Ray ray = rays[i];
      Hit hit = best[i];
      const RayPrecomputed r = precompute_ray(ray);
      const SegmentTableView<Segment>& table = segments;
      std::uint32_t deferred_nodes[max_deferred_treelets];
      DeferredTreelets deferred{deferred_nodes, deferred_treelets, 0};
      // Done (sp == 0) or suspended on missing treelets (their requests raised).
      top.template walk<Test, View>(
          stack, stack_t, sp, r, ray.tmin, hit, deferred,
          [&](std::uint32_t k, View& view, std::uint32_t& first) { return table.find(block, k, view, first); });
      OOC_ASSERT(sp <= stack_stride);
      best[i] = hit;
      stack_size[i] = sp;
      for (std::uint32_t s = 0; s < sp; ++s) saved[s] = stack[s];
    });
  }
};

}  // namespace detail

/// The out-of-core tracer over one hierarchy on one arena (see the file comment):
/// `Hierarchy` a `WideHlbvh` (the default: the top tree and treelets walked 8-wide,
/// trace/wide_bvh.hpp) or
/// an `Hlbvh` (the build's binary layout walked as it is). Both give the same hits, bit
/// for bit. A hierarchy passed in must outlive the tracer; its resident data stays on the
/// arena until then.
template <class Device, class Hierarchy = WideHlbvh>
class HlbvhTracer {
 public:
  /// Uploads the top nodes and the segment descriptors, takes the pool of
  /// `config.segment_budget_bytes`; throws TraceError (a budget below the largest segment: the message
  /// names the least), ArenaOverflow, or std::length_error (a hierarchy too deep).
  HlbvhTracer(DeviceArena<Device>& arena, const Hierarchy& h, TracerConfig config = {})
      : HlbvhTracer(arena, nullptr, &h, config) {}
  /// A temporary hierarchy would not outlive the tracer.
  HlbvhTracer(DeviceArena<Device>& arena, const Hierarchy&& h, TracerConfig config = {}) = delete;
  /// A wide tracer over the build's layout: widens `h` into a copy it owns, its leaves as
  /// `config.leaf_corners` says (host memory: `structure_bytes()` of the copy, held for the
  /// tracer's life, and while the corners are laid in place the indexed form beside it; a
  /// caller that no longer needs `h` can widen it with `widen_hlbvh`, drop it, and lay the
  /// corners with `lay_corners_in_place` itself instead).
  template <class H = Hierarchy, std::enable_if_t<std::is_same_v<H, WideHlbvh>, int> = 0>
  HlbvhTracer(DeviceArena<Device>& arena, const Hlbvh& h, TracerConfig config = {})
      : HlbvhTracer(arena, std::make_unique<const WideHlbvh>(widen_for(arena, h, config)), nullptr, config) {}
  HlbvhTracer(const HlbvhTracer&) = delete;
  HlbvhTracer& operator=(const HlbvhTracer&) = delete;
  /// Returns the top nodes to the arena (the table returns its own).
  ~HlbvhTracer() {
    if constexpr (std::is_same_v<Hierarchy, WideHlbvh>) {
      arena_.free(top_nodes_);
    } else {
      arena_.free(top_links_);
      arena_.free(top_boxes_);
    }
  }

  /// The hierarchy traced (the owned wide copy when built from an Hlbvh).
  const Hierarchy& hierarchy() const { return h_; }

  /// The options.
  const TracerConfig& config() const { return config_; }
  /// The segment table (pool, residency).
  const SegmentTable<Device, Hierarchy>& segment_table() const { return table_; }
  /// Device bytes held for the tracer's life: top nodes, segment descriptors, table, pool.
  std::uint64_t resident_bytes() const {
    return DeviceArena<Device>::template footprint<Aabb>(top_boxes_.size) +
           DeviceArena<Device>::template footprint<NodeLink>(top_links_.size) +
           DeviceArena<Device>::template footprint<WideNode>(top_nodes_.size) + table_.device_bytes();
  }
  /// Device bytes one ray's buffers take in a batch.
  std::uint64_t bytes_per_ray() const {
    return sizeof(Ray) + sizeof(Hit) + 4 + 4 * std::uint64_t(top_stack_entries(depths_, config_.deferred_treelets));
  }
  /// Segment budget that holds every treelet (what `segment_budget_bytes = 0` takes).
  static std::uint64_t everything_bytes(const Hierarchy& h) { return SegmentTable<Device, Hierarchy>::everything_bytes(h); }

  /// Closest hits of `rays[0, n)` into `hits[0, n)` (host arrays), in batches; `stats`
  /// (optional) gets this call's figures. Treelets stay resident from call to call.
  void trace(const Ray* rays, Hit* hits, std::uint64_t n, TraceStats* stats = nullptr) {
    TraceStats s;
    s.rays = n;
    s.most_resident = table_.resident_count();
    s.resident_bytes = resident_bytes();
    const TrafficCounts before = arena_.traffic().total();
    const std::uint64_t batch = batch_rays(n);
    const std::uint32_t stride = top_stack_entries(depths_, config_.deferred_treelets);
    Device& device = arena_.device();
    for (std::uint64_t start = 0; start < n; start += batch) {
      const std::uint64_t m = n - start < batch ? n - start : batch;
      ArenaScope<Device> scope(arena_);
      DeviceSpan<Ray> d_rays = scope.template allocate<Ray>(m, "trace.rays");
      DeviceSpan<Hit> d_best = scope.template allocate<Hit>(m, "trace.hits");
      DeviceSpan<std::uint32_t> d_size = scope.template allocate<std::uint32_t>(m, "trace.top_stack_size");
      DeviceSpan<std::uint32_t> d_stacks = scope.template allocate<std::uint32_t>(m * stride, "trace.top_stacks");
      s.batch_bytes = d_rays.bytes() + d_best.bytes() + d_size.bytes() + d_stacks.bytes();
      ++s.batches;
      arena_.upload(d_rays, rays + start, "trace.rays");
      device.launch("trace.init", blocks_for(m, detail::TraceInitKernel::block_threads),
                    detail::TraceInitKernel{d_rays.data, d_best.data, d_size.data, d_stacks.data, stride,
                                            top_is_empty(h_) ? 0u : 1u, top_device_view().root_entry, m});
      for (std::uint64_t round = 0;; ++round) {
        if (round >= config_.max_rounds)
          throw TraceError("ooc: trace: batch of " + std::to_string(m) + " rays stopped after " +
                           std::to_string(round) + " rounds (max_rounds) with requests still open");
        launch_round(d_rays, d_best, d_size, d_stacks, stride, m);
        ++s.rounds;
        const SegmentServe served = table_.serve();
        s.requests += served.requests;
        s.segment_uploads += served.served;
        s.segment_bytes_up += served.bytes;
        s.most_resident = std::max<std::uint64_t>(s.most_resident, table_.resident_count());
        if (served.requests == 0) break;
        OOC_ASSERT(served.served > 0);  // the first request fits: every round with requests advances
      }
      arena_.download(hits + start, d_best, "trace.hits");
    }
    // Sorted positions to scene triangle ids.
    for (std::uint64_t i = 0; i < n; ++i)
      if (hits[i].triangle != no_hit) hits[i].triangle = h_.triangle_ids[hits[i].triangle];
    const TrafficCounts moved = arena_.traffic().total() - before;
    s.bytes_up = moved.to_device.bytes;
    s.bytes_down = moved.to_host.bytes;
    if (stats != nullptr) *stats = s;
  }

 private:
  /// `h` widened with its leaves as `config.leaf_corners` says, for a tracer on `arena`.
  static WideHlbvh widen_for(const DeviceArena<Device>& arena, const Hlbvh& h, const TracerConfig& config) {
    WidenConfig widen;
    widen.corners_in_place = config.leaf_corners == LeafCorners::in_place;
    WideHlbvh w = widen_hlbvh(h, widen);
    if (config.leaf_corners == LeafCorners::automatic &&
        corners_in_place_fit<Device>(w, config.segment_budget_bytes, arena.free_bytes()))
      w = lay_corners_in_place(std::move(w));
    return w;
  }
  HlbvhTracer(DeviceArena<Device>& arena, std::unique_ptr<const Hierarchy> owned, const Hierarchy* given,
              TracerConfig config)
      : arena_(arena), owned_(std::move(owned)), h_(given != nullptr ? *given : *owned_), depths_(checked_depths(h_)),
        config_(checked_config(config, depths_)),
        table_(arena, h_, config.segment_budget_bytes == 0 ? everything_bytes(h_) : config.segment_budget_bytes,
               config.serve_order) {
    if constexpr (std::is_same_v<Hierarchy, WideHlbvh>) {
      config_.leaf_corners = !h_.treelets.empty() && h_.treelets[0].index_bytes == 0 ? LeafCorners::in_place
                                                                                     : LeafCorners::indexed;
      top_nodes_ = arena_.template allocate<WideNode>(h_.top_nodes.size(), "trace.top_nodes");
      arena_.upload(top_nodes_, h_.top_nodes.data(), "trace.top_nodes");
    } else {
      top_boxes_ = arena_.template allocate<Aabb>(h_.top_boxes.size(), "trace.top_boxes");
      try {
        top_links_ = arena_.template allocate<NodeLink>(h_.top_links.size(), "trace.top_links");
      } catch (...) {
        arena_.free(top_boxes_);
        throw;
      }
      arena_.upload(top_boxes_, h_.top_boxes.data(), "trace.top_nodes");
      arena_.upload(top_links_, h_.top_links.data(), "trace.top_nodes");
    }
    if (config_.preload_when_fits) table_.preload_if_all_fit();
  }
  /// The options with `deferred_treelets` checked and lowered to the stacks' room.
  static TracerConfig checked_config(TracerConfig c, const HlbvhDepths& d) {
    if (c.deferred_treelets > max_deferred_treelets)
      throw TraceError("ooc: trace: deferred_treelets is " + std::to_string(c.deferred_treelets) + ", at most " +
                       std::to_string(max_deferred_treelets));
    const std::uint32_t room = max_traversal_stack - top_stack_entries(d);
    c.deferred_treelets = c.deferred_treelets < room ? c.deferred_treelets : room;
    return c;
  }
  static HlbvhDepths checked_depths(const Hierarchy& h) {
    if (h.primitive_count >= no_hit)
      throw TraceError("ooc: trace: " + std::to_string(h.primitive_count) +
                       " triangles exceed the 32-bit sorted positions of the traversal");
    const HlbvhDepths d = hlbvh_depths(h);
    check_stack_depths(d);
    return d;
  }

  /// Rays of one batch: as many as fit the arena's largest free block (4 buffers, each
  /// rounded up to the alignment), at most `max_batch_rays`.
  std::uint64_t batch_rays(std::uint64_t n) const {
    const std::uint64_t slack = 4 * DeviceArena<Device>::alignment;
    const std::uint64_t largest = arena_.largest_free_block();
    const std::uint64_t fit = largest > slack ? (largest - slack) / bytes_per_ray() : 0;
    std::uint64_t batch = n < config_.max_batch_rays ? n : config_.max_batch_rays;
    batch = batch < fit ? batch : fit;
    if (n > 0 && batch == 0)
      throw TraceError("ooc: trace: the arena has " + std::to_string(largest) +
                       " bytes in its largest free block beside the tracer's resident data; one ray needs " +
                       std::to_string(bytes_per_ray() + slack) + " bytes");
    return batch > 0 ? batch : 1;
  }

  using TopView = decltype(top_view(std::declval<const Hierarchy&>()));
  /// The device copy's view of the top tree.
  TopView top_device_view() const {
    if constexpr (std::is_same_v<Hierarchy, WideHlbvh>)
      return WideTopView{top_nodes_.data};
    else
      return BinaryTopView{top_boxes_.data, top_links_.data};
  }

  void launch_round(DeviceSpan<Ray> rays, DeviceSpan<Hit> best, DeviceSpan<std::uint32_t> size,
                    DeviceSpan<std::uint32_t> stacks, std::uint32_t stride, std::uint64_t m) {
    Device& device = arena_.device();
    if (config_.triangle_test == TriangleTest::watertight) {
      using K = detail::TraceRoundKernel<TriangleTest::watertight, typename Hierarchy::Segment, TopView>;
      device.launch("trace.round", blocks_for(m, K::block_threads),
                    K{top_device_view(), table_.view(), rays.data, best.data, size.data, stacks.data,
                      stride, config_.deferred_treelets, m});
    } else {
      using K = detail::TraceRoundKernel<TriangleTest::fast, typename Hierarchy::Segment, TopView>;
      device.launch("trace.round", blocks_for(m, K::block_threads),
                    K{top_device_view(), table_.view(), rays.data, best.data, size.data, stacks.data,
                      stride, config_.deferred_treelets, m});
    }
  }

  DeviceArena<Device>& arena_;
  std::unique_ptr<const Hierarchy> owned_;  ///< The wide copy, when built from an Hlbvh.
  const Hierarchy& h_;
  HlbvhDepths depths_;
  TracerConfig config_;
  SegmentTable<Device, Hierarchy> table_;
  DeviceSpan<Aabb> top_boxes_{};       ///< Binary top nodes' boxes (an Hlbvh).
  DeviceSpan<NodeLink> top_links_{};   ///< Their links.
  DeviceSpan<WideNode> top_nodes_{};   ///< Wide top nodes (a WideHlbvh).
};

}  // namespace ooc
