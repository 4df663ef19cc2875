// Stage 3b's SAH quality step (bvh/treelet_sah.hpp) against its oracles: the host
// reference `rebuild_treelets_sah` laid out by `layout_hlbvh`, word for word and triangle
// order included, for bin counts, leaf sizes, thresholds, page sizes and arenas; the
// validator (every triangle in one leaf, tight boxes) over the permuted triangles; a lower
// SAH cost than the radix treelets; a bounded depth where SAH would peel one triangle a
// level; bit-identical on every device; the arena minimum with the step's bytes.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>

#include "backends.hpp"
#include "bvh_test_util.hpp"
#include "trace_test_util.hpp"

namespace {

using Device = ooc::CpuSimtDevice;
using ooc_test::layout_difference;

struct SahOracle {
  ooc::SahTreeletTree rebuilt;
  ooc::Hlbvh layout;
  double radix_sah = 0.0;
};

// The reference radix tree, its treelets rebuilt by SAH, laid out.
SahOracle sah_oracle(const ooc::Scene& scene, std::uint32_t leaf, std::uint64_t threshold, std::uint32_t bins,
                     std::uint32_t radix_below = 0) {
  const ooc::ReferenceInput in = ooc::prepare_reference_input(scene.view());
  ooc::ReferenceBuildConfig config;
  config.leaf_size = leaf;
  const ooc::BvhTree radix = ooc::build_reference_tree(in.codes, in.boxes, config);
  const std::vector<std::uint32_t> ids(in.triangles.begin(), in.triangles.end());
  SahOracle o;
  o.radix_sah = ooc::sah_cost(radix);
  o.rebuilt =
      ooc::rebuild_treelets_sah(radix, scene.view(), ids.data(), threshold, bins, in.codes.data(), radix_below);
  o.layout = ooc::layout_hlbvh(o.rebuilt.tree, scene.view(), o.rebuilt.triangle_ids.data(), threshold);
  return o;
}

ooc::Hlbvh build(Device& device, const ooc::Scene& scene, std::uint64_t arena_bytes, const ooc::HlbvhBuildConfig& config) {
  ooc::DeviceArena<Device> arena(device, arena_bytes);
  ooc::Hlbvh h = ooc::build_hlbvh(arena, scene, config);
  CHECK(arena.used() == 0);
  return h;
}

ooc::Scene bunny() { return ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj").scene; }

}  // namespace

TEST_CASE("SAH treelets: the bunny equals the host reference for bins, leaf sizes, thresholds, pages and arenas") {
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device();
  struct Case {
    std::uint32_t bins, leaf, page;
    std::uint64_t threshold, arena;
  };
  const Case cases[] = {{16, 1, 16384, 0, 64ull << 20},
                        {8, 4, 1024, 0, 3ull << 20},
                        {2, 1, 256, 0, 4ull << 20},
                        {64, 8, 16384, 1u << 17, 64ull << 20}};
  for (const Case& c : cases) {
    CAPTURE(c.bins);
    CAPTURE(c.leaf);
    CAPTURE(c.page);
    CAPTURE(c.threshold);
    CAPTURE(c.arena);
    const std::uint64_t threshold = c.threshold == 0 ? c.page : c.threshold;
    const SahOracle o = sah_oracle(scene, c.leaf, threshold, c.bins);
    ooc::HlbvhBuildConfig config;
    config.treelet_sah_bins = c.bins;
    config.leaf_size = c.leaf;
    config.page_elements = c.page;
    config.large_root_threshold = c.threshold;
    const ooc::Hlbvh h = build(device, scene, c.arena, config);
    CHECK(layout_difference(h, o.layout) == "");
    CHECK(ooc::same_tree(ooc::hlbvh_canonical_tree(h), o.rebuilt.tree));
    CHECK(ooc_test::hlbvh_invalidity(h, scene, c.leaf) == "");
    // The step reorders the triangles and lowers the cost.
    const double sah = ooc::sah_cost(ooc::hlbvh_canonical_tree(h));
    CHECK(sah < o.radix_sah);
    if (c.leaf == 1) CHECK(ooc::hlbvh_canonical_tree(h).nodes.size() == 2 * scene.triangle_count() - 1);
  }
}

TEST_CASE("SAH treelets: procedural extremes equal the reference and validate") {
  Device device = ooc_test::make_device();
  // Identical triangles (every centroid in one bin: splits by count), a flat scene, a
  // soup, tiny triangles far away, bunnies on shelves; 1 to 3 triangles.
  for (const char* spec : {"builtin:identical:triangles=3000", "builtin:coplanar:triangles=10000",
                           "builtin:soup:triangles=10000", "builtin:far:triangles=10000",
                           "builtin:shelves:copies=1:shelves=1", "builtin:soup:triangles=1",
                           "builtin:soup:triangles=2", "builtin:soup:triangles=3"}) {
    CAPTURE(spec);
    const ooc::Scene scene = ooc::make_procedural_scene(spec);
    for (std::uint32_t leaf : {1u, 4u}) {
      CAPTURE(leaf);
      const SahOracle o = sah_oracle(scene, leaf, 4096, 16);
      ooc::HlbvhBuildConfig config;
      config.treelet_sah_bins = 16;
      config.leaf_size = leaf;
      config.page_elements = 4096;
      const ooc::Hlbvh h = build(device, scene, 32ull << 20, config);
      CHECK(layout_difference(h, o.layout) == "");
      CHECK(ooc_test::hlbvh_invalidity(h, scene, leaf) == "");
    }
  }
}

TEST_CASE("SAH treelets: a treelet that SAH would peel one triangle a level stays within the level bound") {
  // Triangles at x = 2^k, k = -100..127, binned in 2 bins: the farthest alone is always
  // the upper bin, so without the bound the treelet would be 228 levels deep.
  ooc_test::Mesh m;
  for (int k = -100; k <= 127; ++k) {
    const float x = std::ldexp(1.0f, k);
    const std::uint32_t v = std::uint32_t(m.vertices.size());
    m.vertices.push_back({x, 0.0f, 0.0f});
    m.vertices.push_back({x, 1.0f, 0.0f});
    m.vertices.push_back({x, 0.0f, 1.0f});
    m.indices.insert(m.indices.end(), {v, v + 1, v + 2});
  }
  const ooc::Scene scene = ooc_test::mesh_scene(m);
  Device device = ooc_test::make_device();
  const SahOracle o = sah_oracle(scene, 1, 4096, 2);
  ooc::HlbvhBuildConfig config;
  config.treelet_sah_bins = 2;
  const ooc::Hlbvh h = build(device, scene, 16ull << 20, config);
  CHECK(layout_difference(h, o.layout) == "");
  CHECK(ooc_test::hlbvh_invalidity(h, scene, 1) == "");
  REQUIRE(h.treelets.size() == 1);
  // Depth of the treelet, from its BFS links.
  const ooc::TreeletView v = h.treelet(0);
  std::vector<std::uint32_t> depth(v.node_count, 0);
  std::uint32_t deepest = 0;
  for (std::uint32_t i = 0; i < v.node_count; ++i) {
    if (!v.links[i].is_inner()) continue;
    depth[v.links[i].index] = depth[v.links[i].index + 1] = depth[i] + 1;
    deepest = std::max(deepest, depth[i] + 1);
  }
  CHECK(deepest < ooc::treelet_max_levels);
  CHECK(deepest > 80);  // SAH did peel: the bound, not a balanced split, ended it
}

TEST_CASE("SAH treelets over radix levels: equal the host reference; all radix levels give the radix treelets") {
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device();
  ooc::HlbvhBuildConfig radix_config;
  radix_config.page_elements = 4096;
  const ooc::Hlbvh radix = build(device, scene, 64ull << 20, radix_config);
  const double radix_sah = ooc::sah_cost(ooc::hlbvh_canonical_tree(radix));
  double sah_everywhere = 0.0;
  struct Case {
    std::uint32_t bins, leaf, radix_below;
    std::uint64_t arena;
  };
  // Below 3: every node SAH (count >= 2); 4097: every treelet node radix.
  const Case cases[] = {{16, 1, 0, 64ull << 20},  {16, 1, 2, 64ull << 20},  {16, 1, 64, 64ull << 20},
                        {8, 4, 256, 3ull << 20},  {2, 1, 5, 4ull << 20},    {16, 1, 4097, 64ull << 20},
                        {16, 4, 4097, 64ull << 20}};
  for (const Case& c : cases) {
    CAPTURE(c.bins);
    CAPTURE(c.leaf);
    CAPTURE(c.radix_below);
    CAPTURE(c.arena);
    const SahOracle o = sah_oracle(scene, c.leaf, 4096, c.bins, c.radix_below);
    ooc::HlbvhBuildConfig config = radix_config;
    config.treelet_sah_bins = c.bins;
    config.treelet_radix_below = c.radix_below;
    config.leaf_size = c.leaf;
    const ooc::Hlbvh h = build(device, scene, c.arena, config);
    CHECK(layout_difference(h, o.layout) == "");
    CHECK(ooc_test::hlbvh_invalidity(h, scene, c.leaf) == "");
    const double sah = ooc::sah_cost(ooc::hlbvh_canonical_tree(h));
    if (c.radix_below > 4096) {
      // No node of a treelet is big enough for SAH: the paper's radix treelets, word for word.
      ooc::HlbvhBuildConfig same = radix_config;
      same.leaf_size = c.leaf;
      CHECK(layout_difference(h, c.leaf == 1 ? radix : build(device, scene, 64ull << 20, same)) == "");
      continue;
    }
    if (c.leaf != 1) continue;
    CHECK(sah < radix_sah);
    if (c.radix_below > 2) continue;
    if (sah_everywhere == 0.0) sah_everywhere = sah;
    CHECK(sah == sah_everywhere);  // no node below 2 splits: 0 and 2 are one setting
  }
}

TEST_CASE("SAH treelets: bit-identical on every device, thread count, arena and request order") {
  const ooc::Scene scene = bunny();
  ooc::HlbvhBuildConfig config;
  config.page_elements = 1024;
  config.treelet_sah_bins = 16;
  config.leaf_size = 4;
  Device first = ooc_test::make_device();
  const ooc::Hlbvh expected = build(first, scene, 64ull << 20, config);
  ooc::HlbvhBuildConfig hybrid = config;
  hybrid.treelet_radix_below = 32;
  const ooc::Hlbvh expected_hybrid = build(first, scene, 64ull << 20, hybrid);
  for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
    Device device(options);
    for (bool shuffle : {false, true}) {
      CAPTURE(options.threads);
      CAPTURE(options.shuffle);
      CAPTURE(shuffle);
      ooc::HlbvhBuildConfig c = config;
      c.paging.shuffle_requests = shuffle;
      CHECK(layout_difference(build(device, scene, shuffle ? 3ull << 20 : 48ull << 20, c), expected) == "");
      c.treelet_radix_below = 32;
      CHECK(layout_difference(build(device, scene, shuffle ? 3ull << 20 : 48ull << 20, c), expected_hybrid) == "");
    }
  }
}

TEST_CASE("SAH treelets: the arena minimum counts the step's bytes; bad bin counts are refused") {
  const ooc::Scene scene = bunny();
  Device device = ooc_test::make_device();
  ooc::HlbvhBuildConfig config;
  config.page_elements = 4096;
  config.root_bits = 0;
  std::uint64_t radix_least = 0, sah_least = 0;
  for (std::uint32_t bins : {0u, 16u}) {
    config.treelet_sah_bins = bins;
    (bins == 0 ? radix_least : sah_least) = ooc_test::least_arena_bytes(
        [&](std::uint64_t bytes) { build(device, scene, bytes, config); }, 1 << 20, 16ull << 20, 64 << 10);
  }
  CHECK(sah_least >= radix_least);
  config.treelet_sah_bins = 16;
  config.treelet_radix_below = 32;  // uploads the codes as well
  const std::uint64_t hybrid_least = ooc_test::least_arena_bytes(
      [&](std::uint64_t bytes) { build(device, scene, bytes, config); }, 1 << 20, 16ull << 20, 64 << 10);
  CHECK(hybrid_least >= sah_least);
  CHECK(layout_difference(build(device, scene, hybrid_least, config),
                          sah_oracle(scene, 1, 4096, 16, 32).layout) == "");
  config.treelet_radix_below = 0;
  config.treelet_sah_bins = 16;
  try {  // below the least, the error names what it needs
    build(device, scene, sah_least - (128 << 10), config);
    FAIL("an arena below the least built");
  } catch (const std::runtime_error& e) {
    CHECK(std::string(e.what()).find("needs") != std::string::npos);
  }
  const SahOracle o = sah_oracle(scene, 1, 4096, 16);
  CHECK(layout_difference(build(device, scene, sah_least, config), o.layout) == "");
  for (std::uint32_t bad : {1u, ooc::treelet_sah_max_bins + 1}) {
    config.treelet_sah_bins = bad;
    CHECK_THROWS_AS(build(device, scene, 64ull << 20, config), std::invalid_argument);
  }
}
