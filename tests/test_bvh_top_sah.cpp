// The top-level SAH step (bvh/top_sah.hpp): every top node's split against a brute-force
// search over the same treelets (every axis, every split of the centre order, boxes
// recomputed from scratch for each); the treelets themselves untouched (same segment
// words, each with the same triangles); the validator over the reordered triangles; a
// lower SAH cost than the Morton top; bit-identical on every device, arena and request
// order; closest hits equal brute force's.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstdlib>
#include <cstdint>
#include <numeric>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace.hpp>

#include "backends.hpp"
#include "bvh_test_util.hpp"
#include "trace_test_util.hpp"

namespace {

using Device = ooc::CpuSimtDevice;
using ooc_test::layout_difference;

ooc::Hlbvh build(Device& device, const ooc::Scene& scene, std::uint64_t arena_bytes, const ooc::HlbvhBuildConfig& config) {
  ooc::DeviceArena<Device> arena(device, arena_bytes);
  return ooc::build_hlbvh(arena, scene, config);
}

// The treelets under top node `node`, left to right.
void treelets_under(const ooc::Hlbvh& h, std::uint32_t node, std::vector<std::uint32_t>& out) {
  const ooc::NodeLink link = h.top_links[node];
  if (link.is_treelet()) {
    out.push_back(link.index);
    return;
  }
  treelets_under(h, link.index, out);
  treelets_under(h, link.index + 1, out);
}

// The brute-force best split of `set` (treelets): for every axis, the set in the order of
// the root boxes' centres (ties by treelet), every split, both sides' boxes built anew;
// the cost area(left) * triangles(left) + area(right) * triangles(right); the minimum,
// among equal costs the one nearest the middle, then the first over axes 0..2 and splits
// left to right. Returns the left side, sorted.
std::vector<std::uint32_t> best_left(const ooc::Hlbvh& h, std::vector<std::uint32_t> set) {
  auto centre = [&](std::uint32_t t, int a) {
    const ooc::Aabb b = h.treelet(t).boxes[0];
    return 0.5 * (double(b.lo[a]) + double(b.hi[a]));
  };
  auto side_cost = [&](const std::vector<std::uint32_t>& s, std::size_t begin, std::size_t end) {
    ooc::Aabb box = ooc::Aabb::empty();
    double triangles = 0.0;
    for (std::size_t i = begin; i < end; ++i) {
      box.grow(h.treelet(s[i]).boxes[0].lo);
      box.grow(h.treelet(s[i]).boxes[0].hi);
      triangles += double(h.treelets[s[i]].triangle_count);
    }
    return ooc::sah::half_area(box) * triangles;
  };
  double best = 0.0;
  long long best_off_middle = 0;
  std::vector<std::uint32_t> left;
  bool found = false;
  for (int a = 0; a < 3; ++a) {
    std::vector<std::uint32_t> s = set;
    std::sort(s.begin(), s.end());
    std::stable_sort(s.begin(), s.end(), [&](std::uint32_t x, std::uint32_t y) { return centre(x, a) < centre(y, a); });
    for (std::size_t i = 1; i < s.size(); ++i) {
      const double cost = side_cost(s, 0, i) + side_cost(s, i, s.size());
      const long long off_middle = std::llabs(2 * (long long)i - (long long)s.size());
      if (!found || cost < best || (cost == best && off_middle < best_off_middle)) {
        found = true;
        best = cost;
        best_off_middle = off_middle;
        left.assign(s.begin(), s.begin() + std::ptrdiff_t(i));
      }
    }
  }
  std::sort(left.begin(), left.end());
  return left;
}

// Every inner top node splits its treelets as the brute-force search does.
void check_top_splits(const ooc::Hlbvh& h) {
  for (std::uint32_t node = 0; node < h.top_links.size(); ++node) {
    const ooc::NodeLink link = h.top_links[node];
    if (!link.is_inner()) continue;
    std::vector<std::uint32_t> left, all;
    treelets_under(h, link.index, left);
    treelets_under(h, node, all);
    std::sort(left.begin(), left.end());
    CAPTURE(node);
    CHECK(left == best_left(h, all));
  }
}

// The SAH top against the Morton top of the same build: the same segment words, each
// treelet with the same triangles, a valid tree over a permutation of the triangles, a
// lower cost.
void check_against_morton(const ooc::Hlbvh& top_sah, const ooc::Hlbvh& morton, const ooc::Scene& scene,
                          std::uint32_t leaf) {
  REQUIRE(top_sah.treelets.size() == morton.treelets.size());
  CHECK(top_sah.segments == morton.segments);
  CHECK(top_sah.top_links.size() == 2 * morton.treelets.size() - 1);
  std::vector<std::size_t> morton_at_offset(morton.treelets.size());
  std::iota(morton_at_offset.begin(), morton_at_offset.end(), std::size_t(0));
  std::uint64_t next_first = 0;
  for (const ooc::TreeletSegment& s : top_sah.treelets) {
    CHECK(s.first_primitive == next_first);  // numbered by first primitive, no gaps
    next_first += s.triangle_count;
    const auto same = std::find_if(morton.treelets.begin(), morton.treelets.end(),
                                   [&](const ooc::TreeletSegment& m) { return m.offset == s.offset; });
    REQUIRE(same != morton.treelets.end());
    CHECK(same->triangle_count == s.triangle_count);
    CHECK(std::equal(top_sah.triangle_ids.begin() + std::ptrdiff_t(s.first_primitive),
                     top_sah.triangle_ids.begin() + std::ptrdiff_t(s.first_primitive + s.triangle_count),
                     morton.triangle_ids.begin() + std::ptrdiff_t(same->first_primitive)));
  }
  CHECK(ooc_test::hlbvh_invalidity(top_sah, scene, leaf) == "");
  CHECK(ooc::sah_cost(ooc::hlbvh_canonical_tree(top_sah)) < ooc::sah_cost(ooc::hlbvh_canonical_tree(morton)));
}

ooc::Scene bunny() { return ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj").scene; }

}  // namespace

TEST_CASE("SAH top: every split is the brute-force best; treelets untouched; valid and cheaper than the Morton top") {
  Device device = ooc_test::make_device();
  struct Case {
    const char* spec;
    std::uint32_t leaf, page, bins;
  };
  const std::string bunny_path = std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj";
  const Case cases[] = {{bunny_path.c_str(), 1, 1024, 0},
                        {bunny_path.c_str(), 4, 4096, 16},
                        {"builtin:shelves:copies=2:shelves=1", 1, 4096, 0},
                        {"builtin:soup:triangles=20000", 4, 1024, 8},
                        {"builtin:coplanar:triangles=10000", 1, 256, 0},
                        {"builtin:identical:triangles=3000", 1, 256, 0}};
  for (const Case& c : cases) {
    CAPTURE(c.spec);
    CAPTURE(c.leaf);
    CAPTURE(c.bins);
    const ooc::Scene scene = ooc::load_scene(c.spec).scene;
    ooc::HlbvhBuildConfig config;
    config.leaf_size = c.leaf;
    config.page_elements = c.page;
    config.treelet_sah_bins = c.bins;
    const ooc::Hlbvh morton = build(device, scene, 64ull << 20, config);
    config.top_sah = true;
    const ooc::Hlbvh h = build(device, scene, 64ull << 20, config);
    CHECK(h.treelets.size() > 2);
    check_top_splits(h);
    if (std::string(c.spec).find("identical") == std::string::npos) {
      check_against_morton(h, morton, scene, c.leaf);
    } else {
      // One box for every treelet: every split costs the same, so the top halves (depth
      // ceil(log2 k)) instead of peeling one treelet a level.
      CHECK(h.segments == morton.segments);
      std::uint32_t depth_bound = 0;
      while ((std::size_t(1) << depth_bound) < h.treelets.size()) ++depth_bound;
      CHECK(ooc::hlbvh_depths(h).top == depth_bound);
    }
  }
}

TEST_CASE("SAH top: one treelet leaves the hierarchy as it was; the tracer's hits equal brute force's") {
  Device device = ooc_test::make_device();
  const ooc::Scene scene = bunny();
  ooc::HlbvhBuildConfig config;
  config.large_root_threshold = scene.triangle_count();  // the whole scene one treelet
  const ooc::Hlbvh morton = build(device, scene, 64ull << 20, config);
  config.top_sah = true;
  CHECK(layout_difference(build(device, scene, 64ull << 20, config), morton) == "");

  config.large_root_threshold = 0;
  config.page_elements = 1024;
  const ooc::Hlbvh h = build(device, scene, 64ull << 20, config);
  const ooc::TriangleView view = scene.view();
  const ooc::HlbvhInCore tracer(h);
  const std::vector<ooc::Ray> rays = ooc_test::scene_rays(view, scene.bounds(), 2000, 11);
  int hits = 0;
  for (const ooc::Ray& ray : rays) {
    const ooc::Hit got = tracer.trace(ray);
    CHECK(ooc_test::same_hit(got, ooc_test::brute_force_hit(h, view, ray)));
    hits += got.triangle != ooc::no_hit ? 1 : 0;
  }
  CHECK(hits > 500);
}

TEST_CASE("SAH top: bit-identical on every device, thread count, arena, page size and request order") {
  const ooc::Scene scene = bunny();
  ooc::HlbvhBuildConfig config;
  config.large_root_threshold = 2048;
  config.top_sah = true;
  config.leaf_size = 2;
  Device first = ooc_test::make_device();
  const ooc::Hlbvh expected = build(first, scene, 64ull << 20, config);
  for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
    Device device(options);
    for (std::uint32_t page : {256u, 2048u}) {
      CAPTURE(options.threads);
      CAPTURE(options.shuffle);
      CAPTURE(page);
      ooc::HlbvhBuildConfig c = config;
      c.page_elements = page;
      c.paging.shuffle_requests = page == 256;
      CHECK(layout_difference(build(device, scene, page == 256 ? 3ull << 20 : 48ull << 20, c), expected) == "");
    }
  }
}
