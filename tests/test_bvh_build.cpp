// The out-of-core HLBVH build (bvh/hlbvh_builder.hpp) against its oracles: the layout of the
// in-core reference tree (`layout_hlbvh` of `build_reference_tree`), word for word, for
// arenas from the least that works up to everything, page sizes 256 to 64K, with and
// without stage 1, leaf sizes 1 and 4; the validator; 2N - 1 nodes at leaf size 1;
// duplicate codes, one and two triangles, a flat scene; bit-identical on every device; an
// arena below the minimum names the minimum.
#include <doctest/doctest.h>

#include <cstdint>
#include <algorithm>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>

#include "backends.hpp"
#include "bvh_test_util.hpp"

namespace {

using Device = ooc::CpuSimtDevice;
using ooc_test::layout_difference;

struct Oracle {
  ooc::ReferenceInput input;
  std::vector<std::uint32_t> ids;
  ooc::BvhTree tree;
  ooc::Hlbvh layout;
};

Oracle oracle(const ooc::Scene& scene, std::uint32_t leaf, std::uint64_t threshold) {
  Oracle o;
  o.input = ooc::prepare_reference_input(scene.view());
  o.ids.assign(o.input.triangles.begin(), o.input.triangles.end());
  ooc::ReferenceBuildConfig config;
  config.leaf_size = leaf;
  o.tree = ooc::build_reference_tree(o.input.codes, o.input.boxes, config);
  o.layout = ooc::layout_hlbvh(o.tree, scene.view(), o.ids.data(), threshold);
  return o;
}

ooc::Hlbvh build(Device& device, const ooc::Scene& scene, std::uint64_t arena_bytes, const ooc::HlbvhBuildConfig& config,
                 ooc::HlbvhBuildStats* stats = nullptr) {
  ooc::DeviceArena<Device> arena(device, arena_bytes);
  ooc::Hlbvh h = ooc::build_hlbvh(arena, scene, config, stats);
  CHECK(arena.used() == 0);
  return h;
}

ooc::Scene bunny() { return ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj").scene; }

}  // namespace

TEST_CASE("hlbvh build: the bunny equals the reference layout for every arena, page size, root bits and leaf size") {
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device();
  struct Case {
    std::uint32_t page;
    std::uint32_t root_bits;
    std::uint32_t leaf;
    std::uint64_t arena;
  };
  const Case cases[] = {{16384, 20, 1, 64ull << 20}, {16384, 0, 1, 64ull << 20}, {256, 20, 1, 4ull << 20},
                        {1024, 8, 4, 2ull << 20},    {65536, 20, 1, 64ull << 20}, {4096, 0, 4, 3ull << 20}};
  for (const Case& c : cases) {
    CAPTURE(c.page);
    CAPTURE(c.root_bits);
    CAPTURE(c.leaf);
    CAPTURE(c.arena);
    const Oracle o = oracle(scene, c.leaf, c.page);
    ooc::HlbvhBuildConfig config;
    config.page_elements = c.page;
    config.root_bits = c.root_bits;
    config.leaf_size = c.leaf;
    ooc::HlbvhBuildStats stats;
    const ooc::Hlbvh h = build(device, scene, c.arena, config, &stats);
    CHECK(layout_difference(h, o.layout) == "");
    const ooc::BvhTree tree = ooc::hlbvh_canonical_tree(h);
    CHECK(ooc::same_tree(tree, o.tree));
    CHECK(ooc::tree_checksum(tree) == ooc::tree_checksum(o.tree));
    ooc::ValidateOptions options;
    options.leaf_size = c.leaf;
    options.tight_boxes = true;
    const ooc::BvhValidation report = ooc::validate_tree(tree, o.input.boxes, options);
    CHECK_MESSAGE(report.ok(), report.summary());
    if (c.leaf == 1) CHECK(tree.nodes.size() == 2 * scene.triangle_count() - 1);
    CHECK(stats.large_roots == h.treelets.size());
    CHECK(stats.stages.size() == 7);
  }
}

TEST_CASE("hlbvh build: the gathers' prefetch hints change nothing (a device cache the pools outgrow)") {
  // Stage 3a's VI gather hints only when its pool is larger than the device's cache, which
  // no test scene reaches on the machine's own: a 4 KiB cache turns the hints on (and the
  // radix sort's streaming path), and the tree must still be the reference's.
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device_with_cache(4096);
  for (std::uint32_t page : {1024u, 16384u}) {
    CAPTURE(page);
    const Oracle o = oracle(scene, 1, page);
    ooc::HlbvhBuildConfig config;
    config.page_elements = page;
    for (std::uint64_t arena : {64ull << 20, 6ull << 20}) {
      CAPTURE(arena);
      const ooc::Hlbvh h = build(device, scene, arena, config);
      CHECK(layout_difference(h, o.layout) == "");
    }
  }
}

TEST_CASE("hlbvh build: procedural extremes equal the reference layout") {
  Device device = ooc_test::make_device();
  // Thousands of identical triangles (duplicate codes split by count), a flat scene, a
  // soup, tiny triangles far from the origin, shelves of bunnies.
  for (const char* spec : {"builtin:identical:triangles=5000", "builtin:coplanar:triangles=20000",
                           "builtin:soup:triangles=30000", "builtin:far:triangles=10000",
                           "builtin:shelves:copies=2:shelves=1"}) {
    CAPTURE(spec);
    const ooc::Scene scene = ooc::make_procedural_scene(spec);
    for (std::uint32_t page : {512u, 16384u}) {
      CAPTURE(page);
      const Oracle o = oracle(scene, 1, page);
      ooc::HlbvhBuildConfig config;
      config.page_elements = page;
      const ooc::Hlbvh h = build(device, scene, 32ull << 20, config);
      CHECK(layout_difference(h, o.layout) == "");
      const ooc::BvhTree tree = ooc::hlbvh_canonical_tree(h);
      CHECK(tree.nodes.size() == 2 * scene.triangle_count() - 1);
      ooc::ValidateOptions options;
      options.tight_boxes = true;
      const ooc::BvhValidation report = ooc::validate_tree(tree, o.input.boxes, options);
      CHECK_MESSAGE(report.ok(), report.summary());
    }
  }
}

TEST_CASE("hlbvh build: one triangle, two triangles, none") {
  Device device = ooc_test::make_device();
  for (std::uint64_t n : {1u, 2u, 3u}) {
    CAPTURE(n);
    const ooc::Scene scene = ooc::make_procedural_scene("builtin:soup:triangles=" + std::to_string(n));
    for (std::uint32_t root_bits : {0u, 20u}) {
      const Oracle o = oracle(scene, 1, 16384);
      ooc::HlbvhBuildConfig config;
      config.root_bits = root_bits;
      const ooc::Hlbvh h = build(device, scene, 16ull << 20, config);
      CHECK(layout_difference(h, o.layout) == "");
      CHECK(h.treelets.size() == 1);
      CHECK(ooc::hlbvh_canonical_tree(h).nodes.size() == 2 * n - 1);
    }
  }
  ooc::Scene empty = ooc::Scene::allocate(ooc::SceneLayout::make(0, 0));
  const ooc::Hlbvh h = build(device, empty, 1ull << 20, {});
  CHECK(h.top_links.empty());
  CHECK(h.treelets.empty());
  CHECK(ooc::hlbvh_canonical_tree(h).nodes.empty());
}

TEST_CASE("hlbvh build: bit-identical on every device, thread count and request order") {
  const ooc::Scene scene = bunny();
  ooc::HlbvhBuildConfig config;
  config.page_elements = 1024;
  config.root_bits = 12;
  Device first = ooc_test::make_device();
  const ooc::Hlbvh expected = build(first, scene, 3ull << 20, config);
  for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
    Device device(options);
    for (bool shuffle : {false, true})
      for (ooc::EvictionPolicy eviction : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
        CAPTURE(options.threads);
        CAPTURE(options.shuffle);
        CAPTURE(shuffle);
        ooc::HlbvhBuildConfig c = config;
        c.paging.shuffle_requests = shuffle;
        c.paging.eviction = eviction;
        CHECK(layout_difference(build(device, scene, shuffle ? 3ull << 20 : 48ull << 20, c), expected) == "");
      }
  }
}

TEST_CASE("hlbvh build: kernels that read and write host memory give the layout, rounds and traffic of device buffers") {
  // host_access on: the refit writes the segments in place, the sort sorts the codes
  // where they lie, stages 1 and 3b and the setup read inputs where they lie; off: every
  // one goes through an arena buffer with its upload or download, as on a discrete GPU.
  // In-core (one round) and at a small arena (many rounds, small ones mapped ahead).
  const ooc::Scene scene = bunny();
  ooc::HlbvhBuildConfig config;
  config.page_elements = 1024;
  for (const std::uint64_t arena_bytes : {48ull << 20, 3ull << 20}) {
    CAPTURE(arena_bytes);
    ooc::CpuSimtOptions in_place = ooc_test::make_device().options(), downloads = in_place;
    downloads.host_access = false;
    Device a(in_place), b(downloads);
    ooc::HlbvhBuildStats sa, sb;
    const ooc::Hlbvh ha = build(a, scene, arena_bytes, config, &sa);
    const ooc::Hlbvh hb = build(b, scene, arena_bytes, config, &sb);
    CHECK(layout_difference(ha, hb) == "");
    CHECK(sa.stage3_rounds == sb.stage3_rounds);
    CHECK(sa.traffic().to_device.bytes == sb.traffic().to_device.bytes);
    CHECK(sa.traffic().to_device.transfers == sb.traffic().to_device.transfers);
    CHECK(sa.traffic().to_host.bytes == sb.traffic().to_host.bytes);
    CHECK(sa.traffic().to_host.transfers == sb.traffic().to_host.transfers);
    // What each device saw cross is what the arena counted (the mapped reads and writes
    // included).
    for (const auto& [device, stats] : {std::pair<const Device*, const ooc::HlbvhBuildStats*>{&a, &sa}, {&b, &sb}}) {
      const ooc::TrafficCounts counted = stats->traffic();
      CHECK(device->copy_counts().to_device_bytes == counted.to_device.bytes);
      CHECK(device->copy_counts().to_device_transfers == counted.to_device.transfers);
      CHECK(device->copy_counts().to_host_bytes == counted.to_host.bytes);
      CHECK(device->copy_counts().to_host_transfers == counted.to_host.transfers);
    }
    // And the mapped paths ran. In-core, one round and one bucket each: the codes read by
    // stage 1, 3b and the sort, and the indices by the setup, 36 bytes a triangle; the
    // setup's codes, the sort's pairs and the segments written in place.
    const std::uint64_t n = scene.triangle_count();
    CHECK(b.copy_counts().mapped_to_device_bytes == 0);
    CHECK(b.copy_counts().mapped_to_host_bytes == 0);
    CHECK(a.copy_counts().mapped_to_device_bytes > 0);
    if (arena_bytes == 48ull << 20) {
      CHECK(a.copy_counts().mapped_to_device_bytes == 36 * n);
      CHECK(a.copy_counts().mapped_to_host_bytes == 20 * n + 4 * std::uint64_t(ha.segments.size()));
    }
    // The segments took no arena room (at the small arena the pools take what is left).
    CHECK(sa.peak_arena_bytes <= sb.peak_arena_bytes);
    if (arena_bytes == 48ull << 20) CHECK(sa.peak_arena_bytes < sb.peak_arena_bytes);
  }
}

TEST_CASE("hlbvh build: an arena below the minimum names the minimum, and the minimum works") {
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device();
  ooc::HlbvhBuildConfig config;
  config.page_elements = 2048;
  config.root_bits = 0;
  const Oracle o = oracle(scene, 1, config.page_elements);
  // Find the least arena that builds, by bisection over what the errors say.
  std::uint64_t lo = 64 << 10, hi = 64ull << 20;
  std::uint64_t reported = 0;
  try {
    build(device, scene, lo, config);
    FAIL("a 64 KiB arena built the bunny");
  } catch (const ooc::BuildArenaTooSmall& e) {
    reported = e.needed();
    CHECK(std::string(e.what()).find(std::to_string(e.needed())) != std::string::npos);
  } catch (const std::runtime_error& e) {
    // Setup or sort may refuse first; their messages also carry the minimum.
    CHECK(std::string(e.what()).find("needs") != std::string::npos);
  }
  hi = ooc_test::least_arena_bytes([&](std::uint64_t bytes) { build(device, scene, bytes, config); }, lo, hi, 16 << 10);
  CAPTURE(reported);
  CAPTURE(hi);
  CHECK(layout_difference(build(device, scene, hi, config), o.layout) == "");
}

TEST_CASE("hlbvh build: local indices are 16-bit where a treelet's vertices allow, 32-bit beyond") {
  Device device = ooc_test::make_device();
  // A soup has three vertices a triangle: 30,000 triangles in one treelet need 90,000.
  const ooc::Scene scene = ooc::make_procedural_scene("builtin:soup:triangles=30000");
  for (std::uint64_t threshold : {std::uint64_t(1) << 20, std::uint64_t(4096)}) {
    CAPTURE(threshold);
    const Oracle o = oracle(scene, 1, threshold);
    ooc::HlbvhBuildConfig config;
    config.large_root_threshold = threshold;
    const ooc::Hlbvh h = build(device, scene, 64ull << 20, config);
    CHECK(layout_difference(h, o.layout) == "");
    for (const ooc::TreeletSegment& s : h.treelets) CHECK(s.index_bytes == (s.vertex_count > 65536 ? 4u : 2u));
    CHECK(h.treelets.front().index_bytes == (threshold > 30000 ? 4u : 2u));
    CHECK(ooc::same_tree(ooc::hlbvh_canonical_tree(h), o.tree));
    bool corners = true;  // the local geometry gives the scene's corners, at either width
    for (std::size_t k = 0; k < h.treelets.size(); ++k) {
      const ooc::TreeletView v = h.treelet(k);
      for (std::uint32_t t = 0; t < v.triangle_count; ++t)
        for (std::uint32_t c = 0; c < 3; ++c) {
          const ooc::Vec3f a = v.corner(t, c);
          const ooc::Vec3f e = scene.view().corner(h.triangle_ids[h.treelets[k].first_primitive + t], c);
          corners = corners && a.x == e.x && a.y == e.y && a.z == e.z;
        }
    }
    CHECK(corners);
  }
}

TEST_CASE("hlbvh build: coarser Morton grids equal the reference at the same bits, and cost more SAH") {
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device();
  double previous_sah = 0.0;
  for (std::uint32_t bits : {20u, 16u, 10u, 4u}) {
    CAPTURE(bits);
    Oracle o;
    o.input = ooc::prepare_reference_input(scene.view(), bits);
    o.ids.assign(o.input.triangles.begin(), o.input.triangles.end());
    o.tree = ooc::build_reference_tree(o.input.codes, o.input.boxes);
    o.layout = ooc::layout_hlbvh(o.tree, scene.view(), o.ids.data(), 4096);
    // Every code lies on the coarse grid: its low 3 * (20 - bits) bits are zero.
    const std::uint64_t low = (std::uint64_t(1) << (3 * (20 - bits))) - 1;
    bool on_grid = true;
    for (std::uint64_t c : o.input.codes) on_grid = on_grid && (c & low) == 0;
    CHECK(on_grid);
    ooc::HlbvhBuildConfig config;
    config.morton_bits_per_axis = bits;
    config.page_elements = 4096;
    const ooc::Hlbvh h = build(device, scene, 8ull << 20, config);
    CHECK(layout_difference(h, o.layout) == "");
    const ooc::BvhTree tree = ooc::hlbvh_canonical_tree(h);
    const ooc::BvhValidation report = ooc::validate_tree(tree, o.input.boxes);
    CHECK_MESSAGE(report.ok(), report.summary());
    const double sah = ooc::sah_cost(tree);
    if (bits == 4) CHECK(sah > previous_sah);  // 16 cells an axis: clearly a worse tree
    previous_sah = sah;
  }
}

TEST_CASE("hlbvh build: either Morton grid equals the reference on that grid; a scene without bounds gets the pass") {
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device();
  ooc::Scene unbounded = scene;  // the same storage, its bounds unknown
  unbounded.set_bounds(ooc::Aabb::empty());
  std::uint64_t checksums[2] = {}, one_pass_up = 0;
  for (ooc::MortonGrid grid : {ooc::MortonGrid::scene_bounds, ooc::MortonGrid::centroid_bounds}) {
    CAPTURE(int(grid));
    Oracle o;
    o.input = ooc::prepare_reference_input(scene.view(), ooc::morton_bits_per_axis, grid);
    o.ids.assign(o.input.triangles.begin(), o.input.triangles.end());
    o.tree = ooc::build_reference_tree(o.input.codes, o.input.boxes);
    o.layout = ooc::layout_hlbvh(o.tree, scene.view(), o.ids.data(), 4096);
    ooc::HlbvhBuildConfig config;
    config.morton_grid = grid;
    config.page_elements = 4096;
    for (const ooc::Scene* s : {&scene, static_cast<const ooc::Scene*>(&unbounded)}) {
      ooc::HlbvhBuildStats stats;
      const ooc::Hlbvh h = build(device, *s, 8ull << 20, config, &stats);
      CHECK(layout_difference(h, o.layout) == "");
      // The setup's traffic up: the scene once (resident), plus pass 1's keys only where
      // the grid or an unknown bound needs the pass.
      const bool pass = grid == ooc::MortonGrid::centroid_bounds || s == &unbounded;
      const std::uint64_t up = stats.stages.front().traffic.to_device.bytes;
      if (!pass) one_pass_up = up;
      CHECK(up == one_pass_up + (pass ? 4 * ooc::bounds_slot_count : 0));
    }
    checksums[grid == ooc::MortonGrid::centroid_bounds] = ooc::tree_checksum(o.tree);
  }
  // The grids differ on the bunny: two trees.
  CHECK(checksums[0] != checksums[1]);
}

TEST_CASE("stage 3a: each root numbers its distinct vertices in ascending order, by table and by sort") {
  Device device = ooc_test::make_device();
  ooc::DeviceArena<Device> arena(device, 16ull << 20);
  // Roots whose id ranges (largest less least) lie either side of the table's limit, three
  // words a corner for 1.25 words a range id: 7200 - 1 takes the table, 7200 the sort (1000
  // triangles); one of identical ids; one of
  // ids spread over the 32-bit range; one of a single narrow run.
  std::mt19937 rng(7);
  std::vector<std::vector<ooc::TriangleIndices>> roots;
  auto root_of = [&](std::uint32_t triangles, std::uint32_t lo, std::uint32_t range) {
    std::vector<ooc::TriangleIndices> r(triangles);
    for (auto& t : r)
      for (std::uint32_t& v : t.v) v = lo + std::uint32_t(rng() % (std::uint64_t(range) + 1));
    r.front().v[0] = lo;  // the range's ends are present
    r.back().v[2] = lo + range;
    roots.push_back(r);
  };
  using Dedup = ooc::detail::DedupRootVerticesKernel;
  // 9000 scratch words hold a table of 7200 numbers and 450 groups of 16 marks.
  CHECK(Dedup::table_words(7200) == 9000);
  CHECK(Dedup::numbers_by_table(7200 - 1, 3 * 1000));  // the first root takes the table,
  CHECK(!Dedup::numbers_by_table(7200, 3 * 1000));     // the second the sort
  CHECK(Dedup::numbers_by_table(0, 3 * 7));
  CHECK(!Dedup::numbers_by_table(0xFFFFFFFFu, 3 * 300));
  CHECK(!Dedup::numbers_by_table(0xFFFFFFFFu, 0xFFFFFFFFu));  // range + 1 would wrap
  CHECK(!Dedup::numbers_by_table(0xFFFFFFF0u, 0xFFFFFFFFu));  // so would the marks' groups
  root_of(1000, 5000, 7200 - 1);
  root_of(1000, 5000, 7200);
  root_of(7, 42, 0);
  root_of(300, 0, 0xFFFFFFFFu);
  root_of(2000, 123456, 700);
  root_of(40, 100, 15);  // marks of one whole group
  root_of(40, 100, 16);  // and of two, the second with one mark
  std::vector<std::uint32_t> first_slot{0};
  std::vector<ooc::TriangleIndices> vi;
  for (const auto& r : roots) {
    vi.insert(vi.end(), r.begin(), r.end());
    first_slot.push_back(std::uint32_t(vi.size()));
  }
  const std::uint64_t m = vi.size(), corners = 3 * m, n_roots = roots.size();
  auto first_dev = arena.allocate<std::uint32_t>(n_roots + 1);
  auto vi_dev = arena.allocate<ooc::TriangleIndices>(m);
  auto scratch = arena.allocate<std::uint32_t>(Dedup::scratch_words * corners);
  auto unique = arena.allocate<std::uint32_t>(corners);
  auto local = arena.allocate<std::uint32_t>(corners);
  auto distinct = arena.allocate<std::uint32_t>(n_roots);
  arena.upload(first_dev, first_slot.data(), "first");
  arena.upload(vi_dev, vi.data(), "vi");
  device.launch("dedup", n_roots,
                Dedup{first_dev.data, vi_dev.data, scratch.data, unique.data, local.data, distinct.data});
  std::vector<std::uint32_t> unique_host(corners), local_host(corners), distinct_host(n_roots);
  arena.download(unique_host.data(), unique, "unique");
  arena.download(local_host.data(), local, "local");
  arena.download(distinct_host.data(), distinct, "distinct");
  for (std::size_t r = 0; r < n_roots; ++r) {
    CAPTURE(r);
    // The oracle: the root's ids sorted and made unique; a corner's number is its id's rank.
    std::vector<std::uint32_t> ids;
    for (const auto& t : roots[r]) ids.insert(ids.end(), t.v, t.v + 3);
    std::vector<std::uint32_t> sorted = ids;
    std::stable_sort(sorted.begin(), sorted.end());
    sorted.erase(std::unique(sorted.begin(), sorted.end()), sorted.end());
    REQUIRE(distinct_host[r] == sorted.size());
    const std::size_t base = 3 * std::size_t(first_slot[r]);
    CHECK(std::equal(sorted.begin(), sorted.end(), unique_host.begin() + std::ptrdiff_t(base)));
    bool ranks = true;
    for (std::size_t i = 0; i < ids.size(); ++i)
      ranks = ranks && local_host[base + i] ==
                           std::size_t(std::lower_bound(sorted.begin(), sorted.end(), ids[i]) - sorted.begin());
    CHECK(ranks);
  }
}

TEST_CASE("stage 3b: the split by split bits equals the reference split on every range") {
  // Sorted codes with runs of equal codes, codes that differ in the top bit and in bit 0
  // alone, and clusters: every range of a short array, random ranges of a long one. The
  // bits are exactly a root's bytes and pad (an ASan build catches a read past them).
  std::mt19937_64 rng(11);
  auto codes_of = [&](std::size_t n) {
    std::vector<std::uint64_t> codes(n);
    for (std::size_t i = 0; i < n; ++i) {
      const std::uint64_t kind = rng() % 4;
      codes[i] = kind == 0 ? rng() % 16 : kind == 1 ? (rng() % 4) << 40 : rng() >> 4;
    }
    codes[n / 2] = (std::uint64_t(1) << ooc::morton_code_bits) - 1;
    std::sort(codes.begin(), codes.end());
    return codes;
  };
  auto bits_of = [](const std::vector<std::uint64_t>& codes) {
    std::vector<std::uint8_t> bits(codes.size() + ooc::detail::split_bits_pad, 0xFF);
    for (std::size_t i = 1; i < codes.size(); ++i) bits[i] = ooc::detail::split_bit(codes[i - 1], codes[i]);
    return bits;
  };
  std::uint64_t ranges = 0;
  {
    const std::vector<std::uint64_t> codes = codes_of(80);
    const std::vector<std::uint8_t> bits = bits_of(codes);
    for (std::uint64_t first = 0; first < codes.size(); ++first)
      for (std::uint64_t count = 2; first + count <= codes.size(); ++count, ++ranges)
        REQUIRE(ooc::detail::treelet_split_by_bits(codes.data(), bits.data(), first, count) ==
                ooc::radix_tree_split(codes.data(), first, count));
  }
  {
    const std::vector<std::uint64_t> codes = codes_of(20000);
    const std::vector<std::uint8_t> bits = bits_of(codes);
    for (int k = 0; k < 20000; ++k, ++ranges) {
      const std::uint64_t first = rng() % (codes.size() - 1);
      const std::uint64_t most = codes.size() - first;
      const std::uint64_t count = 2 + rng() % (k % 2 == 0 ? std::min<std::uint64_t>(most - 1, 40) : most - 1);
      REQUIRE(ooc::detail::treelet_split_by_bits(codes.data(), bits.data(), first, count) ==
              ooc::radix_tree_split(codes.data(), first, count));
    }
  }
  // Equal codes split at the middle, and the bits of equal neighbours are no split bit.
  const std::vector<std::uint64_t> same(40, 9);
  const std::vector<std::uint8_t> same_bits = bits_of(same);
  CHECK(ooc::detail::treelet_split_by_bits(same.data(), same_bits.data(), 3, 37) == 3 + 18);
  CHECK(ooc::detail::split_bit(9, 9) == 0xFF);
  CHECK(ooc::detail::split_bit(0, 1) == 0);
  CHECK(ooc::detail::split_bit(0, std::uint64_t(1) << 59) == 59);
  CHECK(ranges > 20000);
}
