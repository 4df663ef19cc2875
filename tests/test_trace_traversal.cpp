// The out-of-core traversal (trace/hlbvh_tracer.hpp, segment_table.hpp, traverse.hpp):
// closest hits against Embree's rtcIntersect1 on random rays into the bunny, procedural
// scenes and the shared models (hit/miss and triangle agree for >= 99.99% of rays; every
// disagreement is a pair of triangles sharing an edge at equal t within 1e-5 relative);
// (or, in a soup, the nearer hit on an unshared edge); against a brute-force closest hit over every triangle (axis-parallel rays, rays starting
// on a surface); bit-identical hits for every segment budget, thread count and shuffled
// device; no ray through a closed mesh's shared edges and vertices escapes; a budget below
// the largest segment names the minimum.
#include <doctest/doctest.h>

#include <embree3/rtcore.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/hlbvh_tracer.hpp>
#include <ooc/trace/traverse.hpp>

#include "backends.hpp"
#include "embree_tracer.hpp"
#include "embree_trees.hpp"
#include "trace_test_util.hpp"

namespace {

using ooc::Hit;
using ooc::Ray;
using ooc_test::embree_hits;

double exact_t(const ooc::TriangleView& view, std::uint32_t tri, const Ray& r) {
  return ooc_test::plane_crossing(r, view.corner(tri, 0), view.corner(tri, 1), view.corner(tri, 2)).t;
}

/// True when a hit lies on an edge of its triangle (a weight within 1e-5 of zero).
bool on_edge(const Hit& h) { return h.hit() && (h.u <= 1e-5f || h.v <= 1e-5f || 1.0f - h.u - h.v <= 1e-5f); }

bool same_point(const ooc::Vec3f& a, const ooc::Vec3f& b) { return a.x == b.x && a.y == b.y && a.z == b.z; }

/// True when triangles a and b share an edge (two corners at equal positions).
bool share_edge(const ooc::TriangleView& view, std::uint32_t a, std::uint32_t b) {
  int shared = 0;
  for (std::uint32_t i = 0; i < 3; ++i)
    for (std::uint32_t j = 0; j < 3; ++j)
      if (same_point(view.corner(a, i), view.corner(b, j))) {
        ++shared;
        break;
      }
  return shared >= 2;
}

/// True when t values a and b of `ray` on triangle `tri` are equal within 1e-5 relative:
/// relative to the larger of t and the scene's extent in direction units (an origin near a
/// surface has a tiny t whose error is set by the coordinates' rounding, not by t), and
/// divided by the cosine between ray and triangle normal (at least 1e-3): any float test's
/// t error grows as 1 / cos on grazing rays, ours and Embree's alike.
bool same_t(float a, float b, const Ray& ray, const ooc::TriangleView& view, std::uint32_t tri, double extent) {
  const double len = std::sqrt(double(ray.direction.x) * ray.direction.x + double(ray.direction.y) * ray.direction.y +
                               double(ray.direction.z) * ray.direction.z);
  const ooc::Vec3f n = ooc::triangle_normal(view.corner(tri, 0), view.corner(tri, 1), view.corner(tri, 2));
  const double nlen = std::sqrt(double(n.x) * n.x + double(n.y) * n.y + double(n.z) * n.z);
  const double cosine =
      nlen > 0 ? std::fabs(double(n.x) * ray.direction.x + double(n.y) * ray.direction.y + double(n.z) * ray.direction.z) /
                     (nlen * len)
               : 1.0;
  const double scale = std::fabs(b) > extent / len ? std::fabs(b) : extent / len;
  return std::fabs(double(a) - double(b)) <= 1e-5 * scale / std::fmax(cosine, 1e-3);
}

double extent_of(const ooc::TriangleView& view) {
  ooc::Aabb box = ooc::Aabb::empty();
  for (std::uint64_t t = 0; t < view.triangle_count; ++t) box.grow(view.triangle_bounds(t));
  return std::fmax(std::fmax(double(box.hi.x) - box.lo.x, double(box.hi.y) - box.lo.y), double(box.hi.z) - box.lo.z);
}

/// Compares our hits with Embree's: agreement >= 99.99%, every disagreement a shared-edge
/// pair at equal t (1e-5 relative, `same_t`).
void check_against_embree(const ooc::TriangleView& view, const std::vector<Ray>& rays, const std::vector<Hit>& ours,
                          const std::string& what) {
  const std::vector<Hit> ref = embree_hits(view, rays);
  const double extent = extent_of(view);
  std::uint64_t agree = 0, hits = 0, explained = 0, unexplained = 0, grazes = 0;
  for (std::size_t i = 0; i < rays.size(); ++i) {
    const Hit &a = ours[i], &b = ref[i];
    hits += a.hit() ? 1 : 0;
    if (a.hit() == b.hit() && a.triangle == b.triangle) {
      ++agree;
      if (a.hit() && !same_t(a.t, b.t, rays[i], view, a.triangle, extent))
        FAIL_CHECK(what << ": t " << a.t << ", Embree's " << b.t << ", exact " << exact_t(view, a.triangle, rays[i]));
      continue;
    }
    // A shared edge at equal t; or the nearer hit on a free edge of its triangle (a
    // barycentric weight within 1e-5 of zero: a soup's unshared edge, hit and miss both right).
    const bool tie = a.hit() && b.hit() && share_edge(view, a.triangle, b.triangle) &&
                     same_t(a.t, b.t, rays[i], view, a.triangle, extent);
    const Hit& nearer = a.t < b.t ? a : b;
    const bool graze = on_edge(nearer) && !(a.hit() && b.hit() && share_edge(view, a.triangle, b.triangle));
    const bool ok = tie || graze;
    grazes += graze ? 1 : 0;
    explained += ok ? 1 : 0;
    unexplained += ok ? 0 : 1;
    if (!ok && unexplained <= 3) {
      CAPTURE(i);
      CAPTURE(a.triangle);
      CAPTURE(b.triangle);
      CAPTURE(a.t);
      CAPTURE(b.t);
      const double exact_ours = a.hit() ? exact_t(view, a.triangle, rays[i]) : -1.0;
      const double exact_embree = b.hit() ? exact_t(view, b.triangle, rays[i]) : -1.0;
      CAPTURE(exact_ours);
      CAPTURE(exact_embree);
      FAIL_CHECK(what << ": a disagreement with Embree that is not a shared edge at equal t");
    }
  }
  MESSAGE(what, ": ", rays.size(), " rays, ", hits, " hits, agreement with Embree ",
          100.0 * double(agree) / double(rays.size()), "% (", explained - grazes, " shared-edge ties, ", grazes, " free-edge grazes, ", unexplained, " other)");
  CHECK(double(agree) >= 0.9999 * double(rays.size()));
  CHECK(unexplained == 0);
  CHECK(hits > 0);
}

/// Hits through the out-of-core tracer on `device` with a segment pool of `budget` bytes,
/// over `h`'s layout: a `WideHlbvh` (the tracer's default) or the build's `Hlbvh`.
template <class Device, class Hierarchy>
std::vector<Hit> trace_on(Device& device, const Hierarchy& h, const std::vector<Ray>& rays, std::uint64_t budget,
                          ooc::TraceStats* stats = nullptr, ooc::TriangleTest test = ooc::TriangleTest::watertight,
                          std::uint64_t max_batch = 1u << 20, bool preload = true,
                          ooc::ServeOrder order = ooc::ServeOrder::ascending_id,
                          std::uint32_t deferred = ooc::TracerConfig{}.deferred_treelets) {
  // Room for the pool, the top nodes and table, and all rays at once (a shuffled device
  // poisons the whole arena at allocation: no larger than needed).
  using Tracer = ooc::HlbvhTracer<Device, Hierarchy>;
  ooc::DeviceArena<Device> arena(device, Tracer::everything_bytes(h) + 2 * h.structure_bytes() +
                                             1024 * std::uint64_t(rays.size()) + (std::uint64_t(1) << 20));
  ooc::TracerConfig config;
  config.segment_budget_bytes = budget;
  config.triangle_test = test;
  config.max_batch_rays = max_batch;
  config.preload_when_fits = preload;
  config.serve_order = order;
  config.deferred_treelets = deferred;
  Tracer tracer(arena, h, config);
  std::vector<Hit> hits(rays.size());
  tracer.trace(rays.data(), hits.data(), rays.size(), stats);
  return hits;
}

template <class Hierarchy>
std::uint64_t total_treelet_bytes(const Hierarchy& h) { return 4 * h.segments.size(); }

/// The least segment budget of `h`'s layout.
template <class Hierarchy>
std::uint64_t least_budget(const Hierarchy& h) {
  return ooc::SegmentTable<ooc::CpuSimtDevice, Hierarchy>::min_budget_bytes(h);
}

/// Rays that start on a surface (a random point of a random triangle, tmin 0) and
/// axis-parallel rays (two zero direction components; some in the planes of box faces).
std::vector<Ray> special_rays(const ooc::TriangleView& view, const ooc::Aabb& bounds, std::uint64_t n,
                              std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  std::vector<Ray> rays;
  for (std::uint64_t i = 0; i < n; ++i) {
    const std::uint64_t tri = rng() % view.triangle_count;
    const float u = 0.5f * u01(rng), v = 0.5f * u01(rng), w = 1.0f - u - v;
    const ooc::Vec3f a = view.corner(tri, 0), b = view.corner(tri, 1), c = view.corner(tri, 2);
    const ooc::Vec3f p{w * a.x + u * b.x + v * c.x, w * a.y + u * b.y + v * c.y, w * a.z + u * b.z + v * c.z};
    const ooc::Vec3f d{u01(rng) - 0.5f, u01(rng) - 0.5f, u01(rng) - 0.5f};
    if (i % 2 == 0) {
      rays.push_back(Ray{p, 0.0f, d, __builtin_huge_valf()});
    } else {
      // Axis-parallel, from the bounds' face through the surface point (or a vertex).
      const int axis = int(rng() % 3);
      const float sign = (rng() & 1) ? 1.0f : -1.0f;
      ooc::Vec3f o = (i % 4 == 1) ? p : a;
      ooc::Vec3f dir{0.0f, 0.0f, 0.0f};
      if (axis == 0) o.x = sign > 0 ? bounds.lo.x - 1.0f : bounds.hi.x + 1.0f, dir.x = sign;
      if (axis == 1) o.y = sign > 0 ? bounds.lo.y - 1.0f : bounds.hi.y + 1.0f, dir.y = sign;
      if (axis == 2) o.z = sign > 0 ? bounds.lo.z - 1.0f : bounds.hi.z + 1.0f, dir.z = sign;
      rays.push_back(Ray{o, 0.0f, dir, __builtin_huge_valf()});
    }
  }
  return rays;
}

struct Bunny {
  ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  ooc::TriangleView view() const { return loaded.scene.view(); }
};

}  // namespace

TEST_CASE("trace: closest hits agree with Embree on the bunny and procedural scenes, in-core and out of core") {
  const std::vector<std::string> specs = {"bunny", "builtin:shelves:copies=2:shelves=1", "builtin:soup:triangles=20000",
                                          "builtin:far:triangles=20000:offset=1000:size=0.05"};
  for (const std::string& spec : specs) {
    CAPTURE(spec);
    const ooc::LoadedScene loaded =
        ooc::load_scene(spec == "bunny" ? std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj" : spec);
    const ooc::TriangleView view = loaded.scene.view();
    const ooc::Hlbvh h = ooc_test::build_hlbvh(view, 2048);
    const ooc::WideHlbvh wide = ooc::widen_hlbvh(h);
    const std::vector<Ray> rays = ooc_test::scene_rays(view, loaded.scene.bounds(), 20000, 17);
    auto device = ooc_test::make_device();
    ooc::TraceStats stats;
    const std::vector<Hit> ours = trace_on(device, wide, rays, total_treelet_bytes(wide) / 4, &stats);
    MESSAGE(spec, ": ", h.treelets.size(), " treelets, at most ", stats.most_resident, " resident, ", stats.rounds, " rounds, ",
            stats.segment_uploads, " segment uploads");
    check_against_embree(view, rays, ours, spec);
    // The host in-core tracer on the build's binary treelets gives the same bits.
    const ooc::HlbvhInCore in_core(h);
    bool same = true;
    for (std::size_t i = 0; i < rays.size(); ++i) same = same && ooc_test::same_hit(in_core.trace(rays[i]), ours[i]);
    CHECK(same);
  }
}

TEST_CASE("trace: hierarchies with SAH treelets (stage 3b's quality step) agree with Embree and brute force") {
  for (const std::string spec : {"bunny", "builtin:shelves:copies=1:shelves=1"}) {
    CAPTURE(spec);
    const ooc::LoadedScene loaded =
        ooc::load_scene(spec == "bunny" ? std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj" : spec);
    const ooc::TriangleView view = loaded.scene.view();
    for (std::uint32_t leaf : {1u, 4u}) {
      CAPTURE(leaf);
      auto device = ooc_test::make_device();
      ooc::HlbvhBuildConfig config;
      config.treelet_sah_bins = 16;
      config.leaf_size = leaf;
      config.page_elements = 2048;
      ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 64ull << 20);
      const ooc::Hlbvh h = ooc::build_hlbvh(arena, loaded.scene, config);
      const std::vector<Ray> rays = ooc_test::scene_rays(view, loaded.scene.bounds(), 5000, 23);
      const ooc::WideHlbvh wide = ooc::widen_hlbvh(h);
      const std::vector<Hit> ours = trace_on(device, wide, rays, total_treelet_bytes(wide) / 4);
      check_against_embree(view, rays, ours, spec + " (SAH treelets)");
      bool same = true;  // the traversal culls nothing a brute-force search would hit
      for (std::size_t i = 0; i < rays.size(); i += 50)
        same = same && ooc_test::same_hit(ours[i], ooc_test::brute_force_hit(h, view, rays[i]));
      CHECK(same);
    }
  }
}

#ifdef OOC_MODELS_DIR
TEST_CASE("trace: closest hits agree with Embree on every shared model") {
  for (const char* name : {"cow", "fandisk", "spot", "stanford-bunny", "suzanne", "teapot"}) {
    CAPTURE(name);
    const ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_MODELS_DIR) + "/" + name + ".obj");
    const ooc::TriangleView view = loaded.scene.view();
    const ooc::Hlbvh h = ooc_test::build_hlbvh(view, 1024);
    const std::vector<Ray> rays = ooc_test::scene_rays(view, loaded.scene.bounds(), 20000, 23);
    auto device = ooc_test::make_device();
    const ooc::WideHlbvh wide = ooc::widen_hlbvh(h);
    const std::vector<Hit> ours = trace_on(device, wide, rays, std::max(total_treelet_bytes(wide) / 3, 2 * least_budget(wide)));
    check_against_embree(view, rays, ours, name);
  }
}
#endif

TEST_CASE("trace: axis-parallel rays and rays starting on the surface equal a brute-force closest hit") {
  const Bunny b;
  const ooc::TriangleView view = b.view();
  const ooc::Hlbvh h = ooc_test::build_hlbvh(view, 1024);
  const std::vector<Ray> rays = special_rays(view, b.loaded.scene.bounds(), 400, 31);
  auto device = ooc_test::make_device();
  const ooc::WideHlbvh wide = ooc::widen_hlbvh(h);
  for (ooc::TriangleTest test : {ooc::TriangleTest::watertight, ooc::TriangleTest::fast}) {
    const std::vector<Hit> ours = trace_on(device, wide, rays, total_treelet_bytes(wide) / 5, nullptr, test);
    std::uint64_t same = 0, hits = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
      const Hit expect = ooc_test::brute_force_hit(h, view, rays[i], test);
      same += ooc_test::same_hit(expect, ours[i]) ? 1 : 0;
      hits += expect.hit() ? 1 : 0;
    }
    CHECK(same == rays.size());
    CHECK(hits > rays.size() / 2);
  }
}

TEST_CASE("trace: hits are bit-identical for every segment budget, batch size, deferral, thread count and shuffled device") {
  const Bunny b;
  const ooc::TriangleView view = b.view();
  const ooc::Hlbvh binary = ooc_test::build_hlbvh(view, 2048);
  std::vector<Ray> rays = ooc_test::random_rays(b.loaded.scene.bounds(), 500, 41);
  const std::vector<Ray> special = special_rays(view, b.loaded.scene.bounds(), 150, 43);
  rays.insert(rays.end(), special.begin(), special.end());
  std::vector<Hit> expect(rays.size());
  ooc::trace_hlbvh_in_core(binary, rays.data(), expect.data(), rays.size());
  REQUIRE(binary.treelets.size() > 20);
  // The tracer's wide treelets and the build's binary ones, each against the binary
  // in-core walk.
  auto check_layout = [&](const auto& h) {
    const std::uint64_t slot = least_budget(h);  // the largest segment
    struct Case {
      std::uint64_t budget;
      std::uint64_t batch;
      bool preload;
      ooc::ServeOrder order;
      std::uint32_t deferred;  // large roots a ray may pass over in a round
    };
    const auto by_id = ooc::ServeOrder::ascending_id, by_count = ooc::ServeOrder::most_requested;
    const std::uint32_t most = ooc::max_deferred_treelets;
    // Budgets in largest segments ("slots"); smaller segments fit more.
    const std::vector<Case> cases = {{2 * slot + 100, 1u << 20, true, by_id, 8},  // two slots
                                     {0, 1u << 20, true, by_id, 8},               // everything, preloaded
                                     {2 * slot, 1u << 20, true, by_id, 0},        // two slots, suspend at the first
                                     {slot, 999, true, by_id, 1},                 // one slot, batches of 999
                                     {3 * slot, 1000, true, by_count, most},      // three slots, most requested first
                                     {5 * slot, 1000, true, by_id, 0},            // five slots, suspend at the first
                                     {0, 1000, false, by_count, 3}};              // everything, by requests
    // Every device runs the cases of whole batches; the first runs them all.
    bool first = true;
    std::vector<std::uint64_t> rounds(cases.size(), 0);
    for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
      ooc::CpuSimtDevice device(options);
      for (std::size_t k = 0; k < cases.size(); ++k) {
        const Case& c = cases[k];
        if (!first && c.batch != (1u << 20)) continue;
        CAPTURE(options.threads);
        CAPTURE(options.shuffle);
        CAPTURE(c.budget);
        CAPTURE(c.deferred);
        ooc::TraceStats stats;
        const std::vector<Hit> got = trace_on(device, h, rays, c.budget, &stats, ooc::TriangleTest::watertight, c.batch,
                                              c.preload, c.order, c.deferred);
        bool same = true;
        for (std::size_t i = 0; i < rays.size(); ++i) same = same && ooc_test::same_hit(expect[i], got[i]);
        CHECK(same);
        if (c.budget != 0) CHECK(stats.rounds > stats.batches);
        if (c.budget == 0 && c.preload) CHECK(stats.rounds == stats.batches);
        CHECK(stats.segment_bytes_up <= stats.bytes_up);
        if (first) rounds[k] = stats.rounds;
      }
      first = false;
    }
    // With the same budget, passing over missing treelets takes fewer rounds than waiting
    // at the first (a fixed input: the rounds are deterministic).
    MESSAGE("two largest segments: ", rounds[0], " rounds passing over up to 8 treelets, ", rounds[2], " waiting at the first");
    CHECK(rounds[0] < rounds[2]);
  };
  SUBCASE("wide treelets") { check_layout(ooc::widen_hlbvh(binary)); }
  SUBCASE("wide treelets, corners in place") {
    ooc::WidenConfig in_place;
    in_place.corners_in_place = true;
    check_layout(ooc::widen_hlbvh(binary, in_place));
  }
  SUBCASE("binary treelets") { check_layout(binary); }
}

TEST_CASE("trace: the segment table serves requests in rounds and keeps segments across calls") {
  const Bunny b;
  const ooc::WideHlbvh h = ooc::widen_hlbvh(ooc_test::build_hlbvh(b.view(), 1024));
  const std::vector<Ray> rays = ooc_test::random_rays(b.loaded.scene.bounds(), 2000, 3);
  auto device = ooc_test::make_device();
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, std::uint64_t(64) << 20);
  ooc::TracerConfig config;  // everything fits, but no preload: every treelet comes by request
  config.preload_when_fits = false;
  ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, h, config);
  std::vector<Hit> hits(rays.size());
  ooc::TraceStats first, second;
  tracer.trace(rays.data(), hits.data(), rays.size(), &first);
  tracer.trace(rays.data(), hits.data(), rays.size(), &second);
  // Each treelet is uploaded once, as one copy, and only when some ray needed it.
  CHECK(first.segment_uploads <= h.treelets.size());
  CHECK(first.segment_uploads == first.requests);
  CHECK(first.rounds >= 2);
  CHECK(second.segment_uploads == 0);
  CHECK(second.rounds == 1);
  CHECK(tracer.segment_table().resident_segment_bytes() == first.segment_bytes_up);
  CHECK(first.resident_bytes == tracer.resident_bytes());
}

TEST_CASE("trace: a tracer that widens the build's layout lays the corners in place when every treelet then fits") {
  const Bunny b;
  const ooc::Hlbvh h = ooc_test::build_hlbvh(b.view(), 1024);
  const std::vector<Ray> rays = ooc_test::random_rays(b.loaded.scene.bounds(), 2000, 5);
  using Tracer = ooc::HlbvhTracer<ooc::CpuSimtDevice>;
  using Table = ooc::SegmentTable<ooc::CpuSimtDevice, ooc::WideHlbvh>;
  const ooc::WideHlbvh indexed = ooc::widen_hlbvh(h);
  ooc::WidenConfig in_place;
  in_place.corners_in_place = true;
  const std::uint64_t in_place_bytes = Tracer::everything_bytes(ooc::widen_hlbvh(h, in_place));
  REQUIRE(in_place_bytes - Table::unit_bytes >= Tracer::everything_bytes(indexed));
  auto device = ooc_test::make_device();
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, std::uint64_t(64) << 20);
  std::vector<Hit> first;
  auto traced_form = [&](const ooc::TracerConfig& config) {
    Tracer tracer(arena, h, config);
    std::vector<Hit> hits(rays.size());
    ooc::TraceStats stats;
    tracer.trace(rays.data(), hits.data(), rays.size(), &stats);
    if (first.empty()) first = hits;
    CHECK(std::memcmp(hits.data(), first.data(), sizeof(Hit) * hits.size()) == 0);  // the same bits in every form
    const bool laid = tracer.hierarchy().treelets[0].index_bytes == 0;
    for (const ooc::WideTreeletSegment& s : tracer.hierarchy().treelets) CHECK((s.index_bytes == 0) == laid);
    CHECK(tracer.config().leaf_corners == (laid ? ooc::LeafCorners::in_place : ooc::LeafCorners::indexed));
    // A pool that holds the traced form whole uploads it before the first round.
    if (config.segment_budget_bytes == 0 || config.segment_budget_bytes >= Tracer::everything_bytes(tracer.hierarchy()))
      CHECK(stats.requests == 0);
    return laid ? "in place" : "indexed";
  };
  ooc::TracerConfig config;  // automatic, every treelet: 64 MiB holds them in place
  CHECK(std::string(traced_form(config)) == "in place");
  config.segment_budget_bytes = in_place_bytes;  // a pool that holds them in place exactly
  CHECK(std::string(traced_form(config)) == "in place");
  config.segment_budget_bytes = in_place_bytes - Table::unit_bytes;  // one unit short: indexed, all resident
  CHECK(std::string(traced_form(config)) == "indexed");
  config.segment_budget_bytes = 0;
  config.leaf_corners = ooc::LeafCorners::indexed;
  CHECK(std::string(traced_form(config)) == "indexed");
  config.segment_budget_bytes = in_place_bytes / 4;  // asked for: in place out of core
  config.leaf_corners = ooc::LeafCorners::in_place;
  CHECK(std::string(traced_form(config)) == "in place");
  // An arena whose free three quarters hold the indexed form but not the corners in place,
  // with every treelet asked for and with a budget beyond the arena.
  const std::uint64_t small_bytes = (Tracer::everything_bytes(indexed) + in_place_bytes) / 2 * 4 / 3;
  ooc::DeviceArena<ooc::CpuSimtDevice> small(device, small_bytes);
  CHECK(!ooc::corners_in_place_fit<ooc::CpuSimtDevice>(indexed, 0, small.free_bytes()));
  CHECK(!ooc::corners_in_place_fit<ooc::CpuSimtDevice>(indexed, 2 * in_place_bytes, small.free_bytes()));
  CHECK(ooc::corners_in_place_fit<ooc::CpuSimtDevice>(indexed, 0, arena.free_bytes()));
  for (std::uint64_t budget : {std::uint64_t(0), 2 * in_place_bytes}) {
    ooc::TracerConfig c;
    c.segment_budget_bytes = budget;
    const Tracer tracer(small, h, c);
    CHECK(tracer.config().leaf_corners == ooc::LeafCorners::indexed);
  }
}

TEST_CASE("trace: the pool holds segments at their own sizes, each resident one intact where its entry says") {
  const Bunny b;
  const ooc::WideHlbvh h = ooc::widen_hlbvh(ooc_test::build_hlbvh(b.view(), 512));
  const std::vector<Ray> rays = ooc_test::random_rays(b.loaded.scene.bounds(), 3000, 5);
  std::vector<Hit> expect(rays.size());
  ooc::trace_hlbvh_in_core(h, rays.data(), expect.data(), rays.size());
  using Table = ooc::SegmentTable<ooc::CpuSimtDevice, ooc::WideHlbvh>;
  const std::uint64_t largest = Table::min_budget_bytes(h);
  std::uint64_t smallest = largest;
  for (const ooc::WideTreeletSegment& s : h.treelets) smallest = std::min(smallest, Table::units(s) * Table::unit_bytes);
  REQUIRE(4 * smallest < largest);  // unequal sizes, so the pool holds more than budget / largest
  auto device = ooc_test::make_device();
  for (std::uint64_t budget : {largest, 3 * largest + 1000, Table::everything_bytes(h) / 3}) {
    CAPTURE(budget);
    ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, std::uint64_t(64) << 20);
    ooc::TracerConfig config;
    config.segment_budget_bytes = budget;
    ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, h, config);
    std::vector<Hit> hits(rays.size());
    ooc::TraceStats stats;
    for (int call = 0; call < 2; ++call) {
      tracer.trace(rays.data(), hits.data(), rays.size(), &stats);
      bool same = true;
      for (std::size_t i = 0; i < rays.size(); ++i) same = same && ooc_test::same_hit(expect[i], hits[i]);
      CHECK(same);
      // Every resident segment is intact in the pool at its entry's unit (none overwritten
      // by a later one), and the resident bytes fit the pool.
      const Table& table = tracer.segment_table();
      const ooc::SegmentTableView<ooc::WideTreeletSegment> view = table.view();
      std::uint64_t resident = 0, intact = 0;
      for (std::size_t k = 0; k < h.treelets.size(); ++k) {
        const std::uint32_t e = table.entries()[k];
        if (!ooc::page_entry::in_core(e)) continue;
        ++resident;
        const ooc::WideTreeletSegment& s = h.treelets[k];
        const std::uint32_t* at = view.pool + std::uint64_t(ooc::page_entry::slot(e)) * view.stride_words;
        intact += std::memcmp(at, h.segments.data() + s.offset, s.bytes()) == 0 ? 1 : 0;
      }
      CHECK(resident == table.resident_count());
      CHECK(intact == resident);
      CHECK(table.resident_segment_bytes() <= table.pool_bytes());
      if (budget > largest) CHECK(stats.most_resident > budget / largest);
    }
  }
}

TEST_CASE("trace: no ray from inside a closed mesh escapes through its shared edges and vertices") {
  const ooc_test::Mesh m = ooc_test::icosphere(4, 2.0f, {1.0f, 0.5f, -0.25f});
  const ooc::Scene scene = ooc_test::mesh_scene(m);
  const ooc::WideHlbvh h = ooc::widen_hlbvh(ooc_test::build_hlbvh(scene.view(), 512));
  std::vector<Ray> rays;
  const ooc::Vec3f origins[] = {{1.0f, 0.5f, -0.25f}, {1.3f, 0.1f, 0.2f}, {0.2f, 0.9f, -0.5f}};
  for (const ooc::Vec3f& o : origins) {
    for (const ooc::Vec3f& v : m.vertices) rays.push_back(Ray{o, 0.0f, {v.x - o.x, v.y - o.y, v.z - o.z}, 1e30f});
    for (std::uint64_t t = 0; t < m.triangles(); t += 2) {
      const ooc::Vec3f p = m.corner(t, 0), q = m.corner(t, 1);
      const ooc::Vec3f e{0.5f * (p.x + q.x), 0.5f * (p.y + q.y), 0.5f * (p.z + q.z)};
      rays.push_back(Ray{o, 0.0f, {e.x - o.x, e.y - o.y, e.z - o.z}, 1e30f});
    }
  }
  auto device = ooc_test::make_device();
  ooc::TraceStats stats;
  const std::vector<Hit> hits = trace_on(device, h, rays, 3 * least_budget(h), &stats);
  std::uint64_t misses = 0;
  for (const Hit& hit : hits) misses += hit.hit() ? 0 : 1;
  CHECK(misses == 0);
  CHECK(stats.rounds > 1);
}

TEST_CASE("trace: a budget below the largest segment fails with the minimum; empty input traces to misses") {
  const Bunny b;
  const ooc::WideHlbvh h = ooc::widen_hlbvh(ooc_test::build_hlbvh(b.view(), 1024));
  auto device = ooc_test::make_device();
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, std::uint64_t(64) << 20);
  const std::uint64_t least = ooc::SegmentTable<ooc::CpuSimtDevice, ooc::WideHlbvh>::min_budget_bytes(h);
  REQUIRE(least >= h.largest_segment_bytes());
  ooc::TracerConfig config;
  config.segment_budget_bytes = least - 1;
  try {
    ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, h, config);
    FAIL("a budget below the largest segment was accepted");
  } catch (const ooc::TraceError& e) {
    CHECK(std::string(e.what()).find("at least " + std::to_string(least) + " bytes") != std::string::npos);
  }
  CHECK(arena.used() == 0);  // nothing left behind
  // More deferred treelets than a ray's list holds is refused by name.
  {
    ooc::TracerConfig too_many;
    too_many.deferred_treelets = ooc::max_deferred_treelets + 1;
    const std::string named = "deferred_treelets is " + std::to_string(ooc::max_deferred_treelets + 1);
    CHECK_THROWS_WITH_AS(ooc::HlbvhTracer<ooc::CpuSimtDevice>(arena, h, too_many), doctest::Contains(named.c_str()),
                         ooc::TraceError);
  }
  CHECK(arena.used() == 0);
  // A budget of exactly the largest segment works.
  config.segment_budget_bytes = least;
  {
    ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, h, config);
    CHECK(tracer.segment_table().pool_bytes() == least);
  }
  CHECK(arena.used() == 0);
  // An arena with room for the resident data and less than one ray names what one ray
  // needs; with exactly that room it traces.
  std::uint64_t resident = 0, per_ray = 0;
  {
    ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, h, config);
    resident = tracer.resident_bytes();
    per_ray = tracer.bytes_per_ray() + 4 * ooc::DeviceArena<ooc::CpuSimtDevice>::alignment;
  }
  const std::vector<Ray> rays10 = ooc_test::random_rays(b.loaded.scene.bounds(), 10, 1);
  std::vector<Hit> hits10(rays10.size()), expect10(rays10.size());
  ooc::trace_hlbvh_in_core(h, rays10.data(), expect10.data(), rays10.size());
  for (std::uint64_t extra : {per_ray - 1, per_ray}) {
    CAPTURE(extra);
    ooc::DeviceArena<ooc::CpuSimtDevice> small(device, resident + extra);
    ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(small, h, config);
    if (extra < per_ray) {
      try {
        tracer.trace(rays10.data(), hits10.data(), rays10.size());
        FAIL("a batch that cannot hold one ray was accepted");
      } catch (const ooc::TraceError& e) {
        CHECK(std::string(e.what()).find("one ray needs " + std::to_string(per_ray) + " bytes") != std::string::npos);
      }
    } else {
      ooc::TraceStats stats;
      tracer.trace(rays10.data(), hits10.data(), rays10.size(), &stats);
      CHECK(stats.batches == rays10.size());  // one ray a batch
      bool same = true;
      for (std::size_t i = 0; i < rays10.size(); ++i) same = same && ooc_test::same_hit(expect10[i], hits10[i]);
      CHECK(same);
      CHECK(small.peak() <= small.capacity());
    }
  }
  // No triangles: every ray misses.
  const ooc::Hlbvh empty;
  ooc::TracerConfig none;
  ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, empty, none);
  std::vector<Ray> rays = {Ray{{0, 0, 0}, 0.0f, {1, 0, 0}, 5.0f}};
  std::vector<Hit> hits(1);
  tracer.trace(rays.data(), hits.data(), 1);
  CHECK_FALSE(hits[0].hit());
  CHECK(hits[0].t == 5.0f);
}
