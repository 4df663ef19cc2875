/// \file
/// The out-of-core HLBVH build (§5), end to end through one bounded arena: setup (boxes'
/// centroids and 60-bit Morton codes), the out-of-core sort (§5.1), stage 1 (the root
/// treelet, §5.2.1), stage 2 (the mid levels, §5.2.2), stage 3 in rounds of large roots —
/// 3a, their geometry relocated into local buffers, and 3b, their treelets emitted one
/// block a root and refit (§5.2.3) — and the refit of the top nodes. The result is the
/// layout of hlbvh.hpp, equal word for word to `layout_hlbvh` of the in-core reference
/// tree (DESIGN.md "One tree"), whatever the arena, page size, thread count or request
/// order. (The reference takes the Morton grid's scene bounds from the triangles; the
/// build takes the bounds the scene carries, which are those for every loaded scene. A
/// caller who sets other bounds gets another valid tree.)
///
/// Stage 3's rounds run 3a and 3b back to back on the same roots: 3b reads 3a's local
/// geometry where it lies in the arena, and the round's treelets and geometry come back
/// as one copy of compact segments. The paper writes 3a's buffers back and uploads them
/// again for 3b; keeping them saves both copies and changes nothing in the result.
#pragma once

#include <algorithm>
#include <chrono>
#include <cstring>
#include <functional>
#include <cstdint>
#include <numeric>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/block_descriptor.hpp"
#include "ooc/bvh/geometry_split.hpp"
#include "ooc/bvh/hlbvh.hpp"
#include "ooc/bvh/mid_levels.hpp"
#include "ooc/bvh/root_treelet.hpp"
#include "ooc/bvh/top_refit.hpp"
#include "ooc/bvh/top_sah.hpp"
#include "ooc/bvh/treelet_emission.hpp"
#include "ooc/bvh/treelet_sah.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/host_allocator.hpp"
#include "ooc/memory/paged_array.hpp"
#include "ooc/memory/round_driver.hpp"
#include "ooc/memory/size.hpp"
#include "ooc/memory/traffic.hpp"
#include "ooc/scene/scene.hpp"
#include "ooc/scene/setup_kernels.hpp"
#include "ooc/sort/out_of_core_sort.hpp"

namespace ooc {

/// One stage's figures, as Table 3 breaks the build down.
struct BuildStageFigures {
  std::string name;       ///< setup, sort, stage1, stage2, stage3a, stage3b, refit.
  double seconds = 0.0;   ///< Wall time.
  TrafficCounts traffic;  ///< Bytes and transfers each way.
  std::uint64_t rounds = 0;  ///< Kernel rounds (buckets, levels, paging rounds, root rounds).
};

/// How the build runs; defaults from the paper.
struct HlbvhBuildConfig {
  /// Most triangles a leaf (1: the paper's node counts, 2N - 1).
  std::uint32_t leaf_size = 1;
  /// Morton grid bits an axis (§5: 20; 16 or 10 quantize coarser: faster to sort and emit
  /// on clustered scenes, a worse tree; issue 8).
  std::uint32_t morton_bits_per_axis = ooc::morton_bits_per_axis;
  /// The box the Morton grid spans (§5: the scene's bounding box, `Scene::bounds`, which
  /// the setup stage then needs no pass of its own for; see `MortonGrid`).
  MortonGrid morton_grid = MortonGrid::scene_bounds;
  /// Stage 1's code bits (§5.2.1: 20); 0 skips stage 1 (Table 2, last column). Lowered
  /// to what the arena holds when the block descriptor does not fit (`HlbvhBuildStats::root_bits`).
  std::uint32_t root_bits = 20;
  /// Elements a page of every paged array, and the sort's sample stride (§7: 16K).
  std::uint32_t page_elements = default_page_elements;
  /// Large-root threshold (§5.2.2); 0 = the page size. Larger treelets give the SAH
  /// step (`treelet_sah_bins`) more of the tree; the tracer pages bigger segments.
  std::uint64_t large_root_threshold = 0;
  /// The in-core quality step of stage 3b (issue 8, treelet_sah.hpp): 0 emits the
  /// paper's radix treelets; 2 to `treelet_sah_max_bins` builds each treelet by binned
  /// SAH with that many bins an axis, reordering the triangles inside the large root.
  std::uint32_t treelet_sah_bins = 0;
  /// With the SAH step: nodes of fewer triangles split by the radix rule over their Morton
  /// codes instead of by SAH (0: SAH down to the leaves). Binning costs a pass over a
  /// node's triangles a level, the radix rule a binary search; Morton splits of small
  /// nodes cost little SAH (docs/TRADEOFFS.md measures the trade).
  std::uint32_t treelet_radix_below = 0;
  /// The top-level quality step (issue 8, top_sah.hpp): false keeps stages 1–2's Morton
  /// top; true rebuilds the nodes above the large roots by SAH over the treelets, in place
  /// of the top refit (host work of the order of the large roots, nothing through the arena).
  bool top_sah = false;
  /// Pairs a sort bucket (§5.1: 32M, clamped to the arena).
  std::uint64_t sort_bucket_pairs = 32ull << 20;
  /// Fraction of the free arena (beyond stage 3's least) stage 3a's three paged arrays
  /// get for page slots, split in proportion to their bytes; the rest holds the rounds.
  /// Their pages stay resident from round to round (LRU).
  double stage3_pool_fraction = 0.5;
  /// How the round driver pages.
  PagingConfig paging = {};
  /// Called on the host after each stage with its figures (a progress display); may be empty.
  std::function<void(const BuildStageFigures&)> progress;
};

/// What the build did.
struct HlbvhBuildStats {
  std::vector<BuildStageFigures> stages;  ///< In order.
  std::uint64_t triangles = 0;            ///< N.
  std::uint64_t top_nodes = 0;            ///< Nodes of stages 1–2 (large roots included).
  std::uint64_t stage1_nodes = 0;         ///< Root-treelet nodes stage 1 emitted.
  std::uint32_t root_bits = 0;            ///< Bits stage 1 analysed (the configured ones, fewer when its descriptor did not fit).
  std::uint64_t large_roots = 0;          ///< Treelets.
  std::uint64_t stage3_rounds = 0;        ///< Rounds of large roots.
  std::uint64_t threshold = 0;            ///< Large-root threshold used.
  std::uint64_t peak_arena_bytes = 0;     ///< Peak arena use during the build.
  OutOfCoreSortStats sort;                ///< The sort's own figures.
  MidLevelStats stage2;                   ///< Stage 2's.
  GeometrySplitStats stage3a;             ///< Stage 3a's paging.

  /// Seconds of every stage.
  double seconds() const {
    double s = 0;
    for (const auto& st : stages) s += st.seconds;
    return s;
  }
  /// Traffic of every stage.
  TrafficCounts traffic() const {
    TrafficCounts t;
    for (const auto& st : stages) t += st.traffic;
    return t;
  }
};

namespace detail {

/// Stage-3 rounds whose segments are fewer words than this are small: their download
/// is mapped ahead (`touch_host_pages`). A larger one goes in one copy split over the
/// workers, which map their own pages and zero them in cache: touched first, the in-core
/// build's single 293 MiB download took 40 ms more, its pages zeroed out to memory and
/// then written again.
inline constexpr std::uint64_t small_round_words = std::uint64_t(2) << 20;
/// Most words of the segments' room mapped ahead of a small round (32 MiB, a few tens of
/// rounds; cold builds at 1/16 of the scene's bytes, 4M triangles: stage 3b 0.36-0.44 s
/// with 8 MiB ahead, 0.30-0.32 s with 32 MiB). What the estimate overshoots stays mapped,
/// unused.
inline constexpr std::uint64_t segment_touch_ahead_words = std::uint64_t(8) << 20;

inline double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

/// Free arena bytes a stage-3 round of M triangles in R roots takes, pools beside; `sah`
/// for the SAH step's treelets, `codes` when 3b uploads the round's Morton codes (the
/// radix treelets, and the SAH step's radix levels).
template <class Device>
std::uint64_t stage3_round_bytes(std::uint64_t m, std::uint64_t r, bool sah, bool codes) {
  // 3a's temporaries are gone when 3b allocates: the peak is the larger of the two.
  const std::uint64_t emission =
      emission_round_bytes<Device>(m, r, codes) +
      (sah ? treelet_sah_round_bytes<Device>(m, codes) : split_bits_bytes<Device>(m, r));
  return std::max(geometry_round_bytes<Device>(m, r), geometry_kept_bytes<Device>(m, r) + emission) +
         4 * DeviceArena<Device>::alignment;
}

}  // namespace detail

/// Least free arena bytes stage 3 needs when its largest large root has `largest`
/// triangles (`sah`: with the SAH step; `codes`: 3b uploads the Morton codes, see
/// `detail::stage3_round_bytes`).
template <class Device>
std::uint64_t stage3_min_arena_bytes(const GeometrySources& src, std::uint64_t largest, std::uint32_t page_elements,
                                     bool sah = false, bool codes = true) {
  return detail::stage3_round_bytes<Device>(largest, 1, sah, codes) +
         geometry_pools_bytes<Device>(src, 0, page_elements);
}

/// Builds the HLBVH of `scene` through `arena` (see the file comment). Everything taken
/// from the arena goes back before it returns. Throws BuildArenaTooSmall (stage 1 and
/// later) or SortArenaTooSmall with the bytes a stage needs when the arena
/// cannot hold it, std::invalid_argument on a scene the build cannot number (more than
/// 2^32 - 1 triangles or vertices) or bad options.
template <class Device>
Hlbvh build_hlbvh(DeviceArena<Device>& arena, const Scene& scene, const HlbvhBuildConfig& config = {},
                  HlbvhBuildStats* stats_out = nullptr) {
  HlbvhBuildStats stats;
  const std::uint64_t n = scene.triangle_count();
  stats.triangles = n;
  if (config.leaf_size == 0) throw std::invalid_argument("ooc: build: leaf size must be at least 1");
  if (n > 0xFFFFFFFFull || scene.vertex_count() > 0xFFFFFFFFull || scene.index_bytes() != 4)
    throw std::invalid_argument("ooc: build: " + std::to_string(n) + " triangles and " +
                                std::to_string(scene.vertex_count()) +
                                " vertices; the build numbers both with 32 bits (at most 4294967295)");
  const std::uint32_t sah_bins = config.treelet_sah_bins;
  if (sah_bins == 1 || sah_bins > treelet_sah_max_bins)
    throw std::invalid_argument("ooc: build: " + std::to_string(sah_bins) + " SAH bins; 0 (off) or 2 to " +
                                std::to_string(treelet_sah_max_bins));
  const bool sah = sah_bins != 0;
  const bool round_codes = !sah || config.treelet_radix_below > 0;
  const std::uint32_t p = config.page_elements;
  if (p == 0 || (p & (p - 1)) != 0)
    throw std::invalid_argument("ooc: build: page size " + std::to_string(p) + " is not a power of two");
  const std::uint64_t threshold =
      std::max<std::uint64_t>(config.large_root_threshold == 0 ? p : config.large_root_threshold, config.leaf_size);
  stats.threshold = threshold;
  arena.reset_peak();  // the build's own peak (`peak_arena_bytes`)
  auto stage = [&](const char* name) {
    BuildStageFigures s;
    s.name = name;
    return s;
  };
  // Every stage's figures go to the statistics and, as they complete, to `progress`.
  struct Recorder {
    std::vector<BuildStageFigures>& stages;
    const std::function<void(const BuildStageFigures&)>& progress;
    void push_back(const BuildStageFigures& s) {
      stages.push_back(s);
      if (progress) progress(s);
    }
  } recorded{stats.stages, config.progress};

  Hlbvh h;
  h.primitive_count = n;
  h.leaf_size = config.leaf_size;
  if (n == 0) {
    for (const char* name : {"setup", "sort", "stage1", "stage2", "stage3a", "stage3b", "refit"})
      recorded.push_back(stage(name));
    if (stats_out != nullptr) *stats_out = stats;
    return h;
  }
  // Host arrays that a stage fills whole before anything reads them are not zero-filled.
  // An arena that cannot hold them fills them by many small downloads: then they are
  // mapped first, in parallel (`touch_host_pages`; one copy split over the workers maps
  // its own pages as it goes, and zeroes them in cache).
  HostVector<std::uint64_t> codes(n);
  h.triangle_ids.resize(n);
  if (n * sizeof(std::uint64_t) > arena.free_bytes()) {
    touch_host_pages(codes.data(), n * sizeof(std::uint64_t));
    touch_host_pages(h.triangle_ids.data(), n * sizeof(std::uint32_t));
  }
  {
    // Setup: the codes alone (boxes are refit from the local geometry in stage 3b).
    BuildStageFigures s = stage("setup");
    const TrafficCounts before = arena.traffic().total();
    const auto start = std::chrono::steady_clock::now();
    SetupConfig setup_config;
    setup_config.boxes = false;
    setup_config.centroids = false;
    setup_config.morton_bits_per_axis = config.morton_bits_per_axis;
    setup_config.grid = config.morton_grid;
    const SetupResult setup =
        compute_scene_setup(arena, scene, SetupOutputs{nullptr, nullptr, codes.data()}, setup_config);
    s.seconds = detail::seconds_since(start);
    s.traffic = arena.traffic().total() - before;
    const std::uint64_t passes = setup.bounds_pass ? 2 : 1;  // pass 1 (when the grid needs it) and pass 2
    s.rounds = setup.resident ? passes - 1 + setup.buckets : passes * setup.buckets;
    recorded.push_back(s);
  }
  {
    BuildStageFigures s = stage("sort");
    const auto start = std::chrono::steady_clock::now();
    HostVector<std::uint64_t> scratch_codes(n);
    HostVector<std::uint32_t> scratch_ids(n);
    OutOfCoreSortConfig sort_config;
    sort_config.bucket_pairs = config.sort_bucket_pairs;
    sort_config.sample_stride = p;
    sort_config.values_are_positions = true;  // the triangle ids start as 0..n-1
    stats.sort = out_of_core_sort(arena, codes.data(), h.triangle_ids.data(), n, scratch_codes.data(),
                                  scratch_ids.data(), sort_config);
    s.seconds = detail::seconds_since(start);
    s.traffic = stats.sort.traffic;
    s.rounds = stats.sort.buckets + stats.sort.in_core_merges + stats.sort.sampled_rounds;
    recorded.push_back(s);
  }

  // Stage 1: the root treelet (or the root alone).
  RootTreelet treelet;
  {
    BuildStageFigures s = stage("stage1");
    const auto start = std::chrono::steady_clock::now();
    // The descriptor reserves every cell its levels may need; when that does not fit,
    // stage 1 analyses fewer bits (stage 2 emits the levels it leaves). The emission's
    // need is known once the descriptor is filled: if that does not fit, one bit less.
    BlockDescriptorConfig descriptor;
    descriptor.root_bits = std::min(config.root_bits, morton_code_bits);
    while (descriptor.root_bits > 0 && block_descriptor_min_arena_bytes<Device>(n, descriptor) > arena.free_bytes())
      --descriptor.root_bits;
    const TrafficCounts before = arena.traffic().total();
    while (descriptor.root_bits > 0) {
      try {
        RootTreeletStats st;
        treelet = emit_root_treelet(arena, codes.data(), n, descriptor, &st);
        s.rounds += st.buckets + st.levels;
        break;
      } catch (const Stage1ArenaTooSmall&) {
        --descriptor.root_bits;
      }
    }
    s.traffic = arena.traffic().total() - before;
    stats.root_bits = descriptor.root_bits;
    if (descriptor.root_bits == 0) {
      treelet.nodes.assign(1, TreeletNode{0, n, codes[0], codes[n - 1], bvh_no_node, bvh_no_node});
      treelet.leaves.assign(1, 0);
    }
    stats.stage1_nodes = treelet.nodes.size();
    s.seconds = detail::seconds_since(start);
    recorded.push_back(s);
  }
  // Stage 2: the mid levels.
  TopTree top;
  {
    BuildStageFigures s = stage("stage2");
    const auto start = std::chrono::steady_clock::now();
    MidLevelConfig mid;
    mid.page_elements = p;
    mid.threshold = threshold;
    mid.leaf_size = config.leaf_size;
    mid.paging = config.paging;
    top = emit_mid_levels(arena, codes.data(), n, treelet, mid, &stats.stage2);
    s.seconds = detail::seconds_since(start);
    s.traffic = stats.stage2.traffic;
    s.rounds = stats.stage2.rounds;
    recorded.push_back(s);
  }
  treelet = RootTreelet{};

  // The top tree in plain BFS order; treelets numbered by their first primitive.
  std::vector<std::uint32_t> bfs{0};
  for (std::size_t q = 0; q < bfs.size(); ++q) {
    const TreeletNode& node = top.nodes[bfs[q]];
    if (node.count > threshold) {
      h.top_links.push_back({std::uint32_t(bfs.size()), 0});
      bfs.push_back(node.left);
      bfs.push_back(node.right);
    } else {
      h.top_links.push_back({0, hlbvh_treelet_link});
    }
  }
  std::vector<std::uint32_t> roots;  // top-tree (BFS) index of each large root
  for (std::uint32_t i = 0; i < h.top_links.size(); ++i)
    if (h.top_links[i].is_treelet()) roots.push_back(i);
  std::sort(roots.begin(), roots.end(),
            [&](std::uint32_t a, std::uint32_t b) { return top.nodes[bfs[a]].first < top.nodes[bfs[b]].first; });
  const std::uint64_t k_roots = roots.size();
  std::vector<std::uint32_t> root_first(k_roots), root_count(k_roots);
  std::uint64_t largest = 0;
  for (std::uint32_t k = 0; k < k_roots; ++k) {
    h.top_links[roots[k]].index = k;
    const TreeletNode& node = top.nodes[bfs[roots[k]]];
    root_first[k] = std::uint32_t(node.first);
    root_count[k] = std::uint32_t(node.count);
    largest = std::max<std::uint64_t>(largest, node.count);
    if (node.first != (k == 0 ? 0 : std::uint64_t(root_first[k - 1]) + root_count[k - 1]))
      throw std::logic_error("ooc: build: the large roots do not tile the primitives");
  }
  stats.top_nodes = h.top_links.size();
  stats.large_roots = k_roots;
  top = TopTree{};

  // Stage 3: rounds of large roots, 3a then 3b on each.
  GeometrySources src;
  src.order = h.triangle_ids.data();
  src.triangles = n;
  src.indices = static_cast<const TriangleIndices*>(scene.indices());
  src.positions = reinterpret_cast<const Vec3f*>(scene.positions());
  src.vertices = scene.vertex_count();
  BuildStageFigures s3a = stage("stage3a"), s3b = stage("stage3b");
  std::vector<Aabb> root_boxes(k_roots);
  h.treelets.resize(k_roots);
  {
    const std::uint64_t free = arena.free_bytes();
    const std::uint64_t least = stage3_min_arena_bytes<Device>(src, largest, p, sah, round_codes);
    if (least > free)
      throw BuildArenaTooSmall("ooc: stage 3 needs " + std::to_string(least) + " free arena bytes (" +
                                   format_bytes(least) + ") for its largest large root of " +
                                   std::to_string(largest) + " triangles, given " + std::to_string(free) + " (" +
                                   format_bytes(free) + "); a smaller --page or threshold makes smaller roots",
                               least, free);
    const std::uint64_t pool_budget = std::uint64_t(double(free - least) * config.stage3_pool_fraction);
    std::uint64_t slots[3];
    geometry_pool_split(src, pool_budget, p, slots);
    PagingConfig pool_paging = config.paging;
    pool_paging.eviction = EvictionPolicy::lru;  // pages stay from round to round
    GeometryPools<Device> pools(arena, src, slots, p);
    const std::uint64_t room = arena.free_bytes();
    // At most 2c - 1 nodes (8 words each), 3 index words and 3 vertices (9 words) a
    // triangle: the segments' room, sized up front (not written: `HostAllocator`) so that
    // they never move, and cut to the words used after the last round.
    h.segments.resize(28 * n);
    std::uint64_t used_words = 0, touched_words = 0;  // the room's words written, mapped
    std::vector<std::uint32_t> first_r, count_r, node_count, round_order, round_ids;
    std::vector<std::uint64_t> segment_offset;
    for (std::uint64_t r0 = 0; r0 < k_roots;) {
      // The round: as many roots as fit (at least one: `least` showed it does).
      std::uint64_t r1 = r0 + 1, m = root_count[r0];
      while (r1 < k_roots &&
             detail::stage3_round_bytes<Device>(m + root_count[r1], r1 + 1 - r0, sah, round_codes) <= room)
        m += root_count[r1++];
      const std::uint64_t r = r1 - r0;
      ++stats.stage3_rounds;
      first_r.assign(root_first.begin() + r0, root_first.begin() + r1);
      count_r.assign(root_count.begin() + r0, root_count.begin() + r1);
      ArenaScope<Device> scope(arena);

      // 3a: the local geometry.
      TrafficCounts before = arena.traffic().total();
      auto start = std::chrono::steady_clock::now();
      const RoundGeometry g = split_round_geometry(arena, scope, pools, first_r, count_r, pool_paging, stats.stage3a);
      s3a.seconds += detail::seconds_since(start);
      s3a.traffic += arena.traffic().total() - before;
      ++s3a.rounds;

      // 3b: the treelets, refit, written compactly, one copy back.
      before = arena.traffic().total();
      start = std::chrono::steady_clock::now();
      auto ranges = scope.template allocate<NodeLink>(2 * m, "stage3b.ranges");
      auto links = scope.template allocate<NodeLink>(2 * m, "stage3b.links");
      auto levels = scope.template allocate<std::uint32_t>(r * treelet_level_words, "stage3b.levels");
      auto counts = scope.template allocate<std::uint32_t>(r, "stage3b.node_count");
      // The SAH kernel partitions the codes in place; the radix emission only reads them.
      DeviceSpan<std::uint64_t> round_codes_span{};
      const std::uint64_t* emit_codes = nullptr;
      if (round_codes) {
        round_codes_span = scope.template allocate<std::uint64_t>(m, "stage3b.codes");
        if (sah)
          arena.upload(round_codes_span, 0, codes.data() + first_r[0], m, "stage3b.codes");
        else
          emit_codes = arena.upload_or_map(round_codes_span, 0, codes.data() + first_r[0], m, "stage3b.codes");
      }
      if (sah) {
        auto boxes = scope.template allocate<Aabb>(m, "stage3b.sah_boxes");
        auto side_boxes = scope.template allocate<Aabb>(m, "stage3b.sah_side_boxes");
        auto order = scope.template allocate<std::uint32_t>(m, "stage3b.sah_order");
        auto scratch = scope.template allocate<std::uint32_t>(3 * m, "stage3b.sah_scratch");
        DeviceSpan<std::uint64_t> side_codes{};
        if (round_codes) side_codes = scope.template allocate<std::uint64_t>(m, "stage3b.sah_side_codes");
        arena.device().launch(
            "stage3b.sah", r,
            SahTreeletsKernel{g.first_slot.data, g.local_indices.data, g.local_vertices.data, g.vertex_base.data,
                              boxes.data, side_boxes.data, order.data, scratch.data, ranges.data, links.data,
                              levels.data, counts.data, config.leaf_size, sah_bins, config.treelet_radix_below,
                              round_codes_span.data, side_codes.data});
        // The triangles' new order inside each root, applied to the host's map. (Stage
        // 3a's resident pages of that map keep the old order of this round's positions;
        // later rounds never read them.)
        round_order.resize(m);
        arena.download(round_order.data(), order, "stage3b.sah_order");
        const std::uint32_t* ids = h.triangle_ids.data() + first_r[0];
        round_ids.assign(ids, ids + m);
        for (std::uint64_t j = 0; j < r; ++j) {
          const std::uint64_t s0 = first_r[j] - first_r[0];
          for (std::uint64_t q = s0; q < s0 + count_r[j]; ++q)
            h.triangle_ids[first_r[0] + q] = round_ids[s0 + round_order[q]];
        }
      } else {
        auto split_bits = scope.template allocate<std::uint8_t>(split_bits_base(m, r), "stage3b.split_bits");
        arena.device().launch("stage3b.emit", r,
                              EmitTreeletsKernel{emit_codes, g.first_slot.data, ranges.data, links.data,
                                                 levels.data, counts.data, config.leaf_size, split_bits.data});
      }
      node_count.resize(r);
      arena.download(node_count.data(), counts, "stage3b.node_count");
      // The exact sizes' prefix scan gives each segment its place.
      segment_offset.resize(r);
      std::uint64_t words = 0;
      for (std::uint64_t j = 0; j < r; ++j) {
        TreeletSegment& seg = h.treelets[r0 + j];
        seg.first_primitive = first_r[j];
        seg.node_count = node_count[j];
        seg.triangle_count = count_r[j];
        seg.vertex_count = g.host_vertex_base[j + 1] - g.host_vertex_base[j];
        seg.index_bytes = treelet_index_bytes(seg.vertex_count);
        seg.offset = used_words + words;
        segment_offset[j] = words;
        words += seg.words();
      }
      auto offsets = scope.template allocate<std::uint64_t>(r, "stage3b.segment_offset");
      arena.upload(offsets, 0, segment_offset.data(), r, "stage3b.segment_offset");
      const std::uint64_t at = used_words;
      if (at + words > h.segments.size()) throw std::logic_error("ooc: build: the segments outgrew their room");
      if (words < detail::small_round_words && at + words > touched_words) {
        // A small round: map its room and the next rounds' (at the words a triangle so
        // far, at most `segment_touch_ahead_words` ahead) in parallel, since its refit or
        // download alone would fault it a page at a time. Never below `at`: written segments.
        const std::uint64_t done = std::uint64_t(first_r.back()) + count_r.back();
        const double ahead = double(at + words) / double(done) * double(n - done);
        const std::uint64_t from = std::max(touched_words, at);
        const std::uint64_t until = std::min<std::uint64_t>(
            h.segments.size(),
            at + words + std::min<std::uint64_t>(std::uint64_t(ahead), detail::segment_touch_ahead_words));
        touch_host_pages(h.segments.data() + from, (until - from) * sizeof(std::uint32_t));
        touched_words = until;
      }
      // The refit writes the segments where they stay, where the device writes host
      // memory (their room is still planned in the round, so the rounds are the same);
      // else into the arena, and they come down in one copy.
      DeviceSpan<std::uint32_t> out = arena.host_output(h.segments.data() + at, words, "stage3b.segments");
      const bool written_in_place = out.data != nullptr;
      if (!written_in_place) out = scope.template allocate<std::uint32_t>(words, "stage3b.segments");
      arena.device().launch("stage3b.refit", r,
                            RefitTreeletsKernel{g.first_slot.data, links.data, levels.data, g.local_indices.data,
                                                g.local_vertices.data, g.vertex_base.data, offsets.data, out.data});
      if (!written_in_place) arena.download(h.segments.data() + at, out, "stage3b.segments");
      used_words = at + words;
      for (std::uint64_t j = 0; j < r; ++j)
        std::memcpy(&root_boxes[r0 + j], h.segments.data() + h.treelets[r0 + j].offset, sizeof(Aabb));
      s3b.seconds += detail::seconds_since(start);
      s3b.traffic += arena.traffic().total() - before;
      ++s3b.rounds;
      r0 = r1;
    }
    h.segments.resize(used_words);
  }
  recorded.push_back(s3a);
  recorded.push_back(s3b);
  {
    BuildStageFigures s = stage("refit");
    const auto start = std::chrono::steady_clock::now();
    if (config.top_sah && h.treelets.size() > 1) {
      rebuild_top_sah(h);  // its boxes are the treelet roots' unions: nothing to refit
      stats.top_nodes = h.top_links.size();
    } else {
      const std::uint64_t need = top_refit_arena_bytes<Device>(h.top_links.size(), k_roots, p);
      if (need > arena.free_bytes())
        throw BuildArenaTooSmall("ooc: the top refit needs " + std::to_string(need) + " free arena bytes (" +
                                     format_bytes(need) + "), given " + std::to_string(arena.free_bytes()),
                                 need, arena.free_bytes());
      TopRefitStats st;
      refit_top_nodes(arena, h.top_links, root_boxes, h.top_boxes, p, config.paging, &st);
      s.traffic = st.traffic;
      s.rounds = st.rounds;
    }
    s.seconds = detail::seconds_since(start);
    recorded.push_back(s);
  }
  stats.peak_arena_bytes = arena.peak();
  if (stats_out != nullptr) *stats_out = stats;
  return h;
}

}  // namespace ooc
