// The setup stage: bounds, boxes, centroids and 60-bit Morton codes computed on the device
// bucket by bucket equal a plain serial loop with the scalar reference Morton function,
// bit for bit, for every device option, bucket size, arena capacity and Morton grid (the
// scene's bounds with no pass of their own, or the centroid bounds' pass); extreme inputs
// give clamped codes, never NaN or overflow.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include <ooc/memory.hpp>

#include "backends.hpp"
#include "scene_test_util.hpp"

namespace {

struct Setup {
  ooc::MortonGrid grid;
  ooc::SetupResult result;
  std::vector<ooc::Aabb> boxes;
  std::vector<ooc::Vec3f> centroids;
  std::vector<std::uint64_t> codes;
  ooc::TrafficCounts traffic;
};

template <class Device>
Setup run_setup_mode(Device& device, const ooc::Scene& scene, std::uint64_t arena_bytes, std::uint64_t bucket,
                     ooc::SetupGeometryMode mode, ooc::MortonGrid grid = ooc::MortonGrid::scene_bounds) {
  ooc::DeviceArena<Device> arena(device, arena_bytes);
  Setup s;
  s.grid = grid;
  s.boxes.resize(scene.triangle_count());
  s.centroids.resize(scene.triangle_count());
  s.codes.resize(scene.triangle_count());
  ooc::SetupConfig config;
  config.bucket_triangles = bucket;
  config.geometry = mode;
  config.grid = grid;
  s.result = ooc::compute_scene_setup(arena, scene, ooc::SetupOutputs{s.boxes.data(), s.centroids.data(), s.codes.data()},
                                      config);
  s.traffic = arena.traffic().total();
  CHECK(arena.used() == 0);
  CHECK(arena.peak() <= arena_bytes);
  return s;
}

/// The setup stage in its default (automatic) geometry mode.
template <class Device>
Setup run_setup(Device& device, const ooc::Scene& scene, std::uint64_t arena_bytes, std::uint64_t bucket,
                ooc::MortonGrid grid = ooc::MortonGrid::scene_bounds) {
  return run_setup_mode(device, scene, arena_bytes, bucket, ooc::SetupGeometryMode::automatic, grid);
}

constexpr ooc::MortonGrid both_grids[] = {ooc::MortonGrid::scene_bounds, ooc::MortonGrid::centroid_bounds};

bool same_bits(const void* a, const void* b, std::size_t n) { return std::memcmp(a, b, n) == 0; }

// The serial oracle: boxes from the corners, centroids as box centres, bounds by loops,
// codes by the bit-by-bit reference on the grid's box. The scene bounds are the scene's
// own (equal to the loop's for every scene here), and pass 1 runs for the centroid grid
// alone: without it the centroid bounds stay empty.
void check_against_serial(const ooc::Scene& scene, const Setup& s) {
  const ooc::TriangleView view = scene.view();
  ooc::Aabb bounds = ooc::Aabb::empty(), cbounds = ooc::Aabb::empty();
  std::vector<ooc::Vec3f> centroids;
  std::uint64_t box_mismatch = 0, code_mismatch = 0, out_of_range = 0;
  for (std::uint64_t t = 0; t < view.triangle_count; ++t) {
    ooc::Aabb box = ooc::Aabb::empty();
    for (std::uint32_t c = 0; c < 3; ++c) box.grow(view.corner(t, c));
    bounds.grow(box);
    ooc::Vec3f centre{0.5f * box.lo.x + 0.5f * box.hi.x, 0.5f * box.lo.y + 0.5f * box.hi.y,
                      0.5f * box.lo.z + 0.5f * box.hi.z};
    cbounds.grow(centre);
    centroids.push_back(centre);
    box_mismatch += (same_bits(&box, &s.boxes[t], sizeof box) && same_bits(&centre, &s.centroids[t], sizeof centre)) ? 0 : 1;
  }
  CHECK(box_mismatch == 0);
  CHECK(same_bits(&bounds, &s.result.bounds, sizeof bounds));
  CHECK(s.result.bounds == scene.bounds());
  const bool centroid_grid = s.grid == ooc::MortonGrid::centroid_bounds;
  CHECK(s.result.bounds_pass == centroid_grid);
  if (centroid_grid)
    CHECK(same_bits(&cbounds, &s.result.centroid_bounds, sizeof cbounds));
  else
    CHECK(s.result.centroid_bounds.is_empty());
  const ooc::Aabb grid = centroid_grid ? cbounds : bounds;
  CHECK(same_bits(&grid, &s.result.grid, sizeof grid));
  for (std::uint64_t t = 0; t < view.triangle_count; ++t) {
    code_mismatch += ooc::morton60_reference(centroids[t], grid) == s.codes[t] ? 0 : 1;
    out_of_range += s.codes[t] >> 60;
  }
  CHECK(code_mismatch == 0);
  CHECK(out_of_range == 0);
}

}  // namespace

TEST_CASE("morton: the fast code equals the bit-by-bit reference, and quantization is clamped") {
  // Spread against a bit loop on every single bit and on random cells.
  for (std::uint32_t bit = 0; bit < 20; ++bit) CHECK(ooc::morton_spread20(1u << bit) == (std::uint64_t(1) << (3 * bit)));
  CHECK(ooc::morton_spread20(0xFFFFFFFFu) == 0x0249249249249249ull);  // only the low 20 bits count
  // The host's table against the shifts (CUDA's), on every 20-bit value.
  std::uint64_t spread_mismatch = 0;
  for (std::uint32_t v = 0; v < ooc::morton_cells; ++v)
    spread_mismatch += ooc::morton_spread20(v) == ooc::detail::morton_spread20_bits(v) ? 0 : 1;
  CHECK(spread_mismatch == 0);
  CHECK(ooc::morton60_of_cells(0xFFFFF, 0xFFFFF, 0xFFFFF) == (std::uint64_t(1) << 60) - 1);
  CHECK(ooc::morton60_of_cells(1, 0, 0) == 4);
  CHECK(ooc::morton60_of_cells(0, 1, 0) == 2);
  CHECK(ooc::morton60_of_cells(0, 0, 1) == 1);
  const ooc::Aabb unit{{0, 0, 0}, {1, 1, 1}};
  const ooc::MortonQuantizer q = ooc::MortonQuantizer::of(unit);
  std::uint64_t mismatch = 0;
  for (std::uint64_t i = 0; i < 20000; ++i) {
    ooc::Vec3f c{ooc::detail::procedural_u01(1, i, 0), ooc::detail::procedural_u01(1, i, 1),
                 ooc::detail::procedural_u01(1, i, 2)};
    mismatch += ooc::morton60(c, q) == ooc::morton60_reference(c, unit) ? 0 : 1;
  }
  CHECK(mismatch == 0);
  // Exact cells on the unit box: lo -> 0, hi -> the last cell, 0.5 -> the middle.
  CHECK(q.cell(0.0f, 0) == 0);
  CHECK(q.cell(1.0f, 0) == ooc::morton_cells - 1);
  CHECK(q.cell(0.5f, 0) == ooc::morton_cells / 2);
  CHECK(q.cell(-5.0f, 1) == 0);                           // below: clamped
  CHECK(q.cell(7.0f, 1) == ooc::morton_cells - 1);        // above: clamped
  CHECK(q.cell(std::numeric_limits<float>::quiet_NaN(), 2) == 0);
  // The code's lanes (SSE2 hosts) against `cell` axis by axis at the clamps and special values.
  {
    const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
    const float values[] = {0.0f, -0.0f, 1.0f, 0.5f, -5.0f, 7.0f, nan, inf, -inf, 1e-30f, 0.99999994f,
                            1.0f - 0x1p-20f, 1.0f - 0x1p-21f, std::nextafter(0.5f, 0.0f), 1e30f, -1e30f,
                            2.25f, -0.75f, 6.5f};
    // Grids whose axes differ (a swapped lane shows), a coarse one, a flat axis, NaN bounds.
    const ooc::MortonQuantizer grids[] = {q, ooc::MortonQuantizer::of(unit, 7),
                                          ooc::MortonQuantizer::of(ooc::Aabb{{-1, 2, 0}, {3, 2.5f, 7}}),
                                          ooc::MortonQuantizer::of(ooc::Aabb{{0, 0, 3}, {1, 1, 3}}),
                                          ooc::MortonQuantizer::of(ooc::Aabb{{nan, 0, 0}, {1, nan, 1}})};
    std::uint64_t lane_mismatch = 0;
    for (const ooc::MortonQuantizer& g : grids)
      for (float x : values)
        for (float y : values)
          for (float z : values)
            lane_mismatch += ooc::morton60({x, y, z}, g) == ooc::morton60_of_cells(g.cell(x, 0), g.cell(y, 1), g.cell(z, 2))
                                 ? 0
                                 : 1;
    CHECK(lane_mismatch == 0);
  }
  // Zero extent: every centroid in cell 0 on that axis.
  const ooc::MortonQuantizer flat = ooc::MortonQuantizer::of(ooc::Aabb{{0, 0, 3}, {1, 1, 3}});
  CHECK(flat.scale[2] == 0.0);
  CHECK(flat.cell(3.0f, 2) == 0);
  // All centroids equal: code 0.
  const ooc::Aabb point{{2, 2, 2}, {2, 2, 2}};
  CHECK(ooc::morton60_reference({2, 2, 2}, point) == 0);
  // The widest float range: no overflow (the extent exceeds FLT_MAX), monotone, in range.
  const float big = std::numeric_limits<float>::max();
  const ooc::Aabb huge{{-big, -big, -big}, {big, big, big}};
  const ooc::MortonQuantizer h = ooc::MortonQuantizer::of(huge);
  CHECK(h.cell(-big, 0) == 0);
  CHECK(h.cell(big, 0) == ooc::morton_cells - 1);
  CHECK(h.cell(0.0f, 0) == ooc::morton_cells / 2);
  CHECK(h.cell(1e38f, 0) > h.cell(0.0f, 0));
  CHECK(ooc::morton60({big, big, big}, h) == (std::uint64_t(1) << 60) - 1);
  // Tiny extents near the smallest floats.
  const ooc::Aabb tiny{{1e-45f, 0, 0}, {1e-38f, 1e-38f, 1e-38f}};
  const ooc::MortonQuantizer t = ooc::MortonQuantizer::of(tiny);
  CHECK(t.cell(1e-38f, 0) == ooc::morton_cells - 1);
  CHECK(t.cell(1e-45f, 0) == 0);
}

TEST_CASE("setup: float order keys sort like the floats") {
  const float values[] = {-std::numeric_limits<float>::max(), -1e38f, -1.0f, -1e-45f, -0.0f, 0.0f, 1e-45f, 1.0f,
                          1e38f, std::numeric_limits<float>::max()};
  for (std::size_t i = 0; i + 1 < sizeof values / sizeof values[0]; ++i) {
    CHECK(ooc::float_order_key(values[i]) < ooc::float_order_key(values[i + 1]));
    float back = ooc::float_from_order_key(ooc::float_order_key(values[i]));
    CHECK(same_bits(&back, &values[i], 4));
  }
}

TEST_CASE("setup: device results equal the serial oracle, for every device, bucket and arena") {
  const char* specs[] = {"builtin:soup:triangles=40", "builtin:soup:triangles=1500:seed=4",
                         "builtin:identical:triangles=600", "builtin:coplanar:triangles=777",
                         "builtin:far:triangles=1000"};
  for (const char* spec : specs) {
    CAPTURE(spec);
    ooc::Scene scene = ooc::make_procedural_scene(spec);
    const std::uint64_t n = scene.triangle_count();
    const std::uint64_t everything = ooc::setup_bucket_bytes<ooc::CpuSimtDevice>(n) + 4096;
    for (ooc::MortonGrid grid : both_grids) {
    CAPTURE(int(grid));
    ooc::CpuSimtDevice reference_device = ooc_test::make_device();
    Setup reference = run_setup(reference_device, scene, everything, 0, grid);
    CHECK(reference.result.buckets == 1);
    check_against_serial(scene, reference);
    // Inputs uploaded and outputs downloaded through device buffers (host access off), or
    // read and written where they lie: the same bits and the same traffic, resident and
    // streamed as index slices, and each device's own counts equal to the arena's.
    const std::uint64_t slice_bucket = std::max<std::uint64_t>(n / 3, 1);
    for (const std::uint64_t bucket : {std::uint64_t(0), slice_bucket}) {
      CAPTURE(bucket);
      ooc::CpuSimtOptions buffers = reference_device.options();
      buffers.host_access = false;
      ooc::CpuSimtDevice mapping(reference_device.options()), device(buffers);
      const Setup m = run_setup(mapping, scene, everything, bucket, grid);
      const Setup s = run_setup(device, scene, everything, bucket, grid);
      CHECK(same_bits(s.codes.data(), m.codes.data(), n * 8));
      CHECK(same_bits(m.codes.data(), reference.codes.data(), n * 8));
      CHECK(s.result.indexed_buckets == m.result.indexed_buckets);
      CHECK(s.traffic.to_host == m.traffic.to_host);
      CHECK(s.traffic.to_device == m.traffic.to_device);
      for (const auto& [d, t] : {std::pair<const ooc::CpuSimtDevice*, const Setup*>{&mapping, &m}, {&device, &s}}) {
        CHECK(d->copy_counts().to_host_bytes == t->traffic.to_host.bytes);
        CHECK(d->copy_counts().to_host_transfers == t->traffic.to_host.transfers);
        CHECK(d->copy_counts().to_device_bytes == t->traffic.to_device.bytes);
        CHECK(d->copy_counts().to_device_transfers == t->traffic.to_device.transfers);
      }
      // Mapped: the indices read in place (resident, or an indexed bucket's slice).
      CHECK(device.copy_counts().mapped_to_device_bytes == 0);
      if (m.result.resident || m.result.indexed_buckets > 0) CHECK(mapping.copy_counts().mapped_to_device_bytes > 0);
      if (m.result.resident) CHECK(mapping.copy_counts().mapped_to_device_bytes == 3 * n * scene.index_bytes());
    }
    for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
      ooc::CpuSimtDevice device(options);
      for (std::uint64_t bucket : {std::uint64_t(1), std::uint64_t(255), std::uint64_t(0)}) {
        if (bucket == 1 && n > 64) continue;  // one launch per triangle: small scenes only
        CAPTURE(bucket);
        // Bucket 0 takes what the arena holds: 1/16 of everything.
        const std::uint64_t sixteenth = std::max(everything / 16, ooc::setup_bucket_bytes<ooc::CpuSimtDevice>(8));
        Setup s = run_setup(device, scene, bucket == 0 ? sixteenth : everything, bucket, grid);
        if (bucket == 0) CHECK(s.result.buckets > 1);
        CHECK(same_bits(s.codes.data(), reference.codes.data(), n * 8));
        CHECK(same_bits(s.boxes.data(), reference.boxes.data(), n * sizeof(ooc::Aabb)));
        CHECK(same_bits(s.centroids.data(), reference.centroids.data(), n * sizeof(ooc::Vec3f)));
        CHECK(same_bits(&s.result.centroid_bounds, &reference.result.centroid_bounds, sizeof(ooc::Aabb)));
        if (s.result.buckets > 1) CHECK(s.traffic.to_device.transfers > reference.traffic.to_device.transfers);
      }
    }
    }
  }
}

TEST_CASE("setup: corners at signed zeros, denormals and the float range reduce to the serial bounds") {
  // The bounds pass folds its minima four slots a register where the host has SSE2
  // (integer order keys): coordinates where a minimum is easy to get wrong by a bit.
  const float big = std::numeric_limits<float>::max(), tiny = std::numeric_limits<float>::denorm_min();
  // Sets whose bounds and centroid bounds land on a signed zero, a denormal or the range.
  const std::vector<std::vector<float>> sets = {{0.0f, -0.0f},         {-0.0f, 1.0f},       {0.0f, -1.0f},
                                                {tiny, -tiny, 0.0f},   {-0.0f, tiny, 2.5f}, {big, -big, -0.0f},
                                                {0.0f, -0.0f, tiny, -tiny, 1.0f, -1.0f, 2.5f, big, -big}};
  for (const std::vector<float>& values : sets) {
    const std::uint64_t k = values.size();
    CAPTURE(k);
    // Every ordered triple of values as a vertex, padded to a whole triangle by repeating
    // the first; each triangle three consecutive vertices.
    const std::uint64_t triangles = (k * k * k + 2) / 3, vertices = 3 * triangles;
    ooc::Scene scene = ooc::Scene::allocate(ooc::SceneLayout::make(vertices, triangles));
    float* p = scene.mutable_positions();
    for (std::uint64_t v = 0; v < vertices; ++v) {
      const std::uint64_t w = v < k * k * k ? v : 0;
      p[3 * v] = values[w % k];
      p[3 * v + 1] = values[w / k % k];
      p[3 * v + 2] = values[w / (k * k)];
    }
    std::uint32_t* idx = static_cast<std::uint32_t*>(scene.mutable_indices());
    for (std::uint64_t i = 0; i < 3 * triangles; ++i) idx[i] = std::uint32_t(i);
    scene.set_bounds(scene.compute_bounds());
    ooc::CpuSimtDevice device = ooc_test::make_device();
    // The whole scene a bucket, and a few triangles a bucket.
    for (std::uint64_t bucket : {std::uint64_t(0), std::uint64_t(7)})
      for (ooc::MortonGrid grid : both_grids) {
        CAPTURE(bucket);
        CAPTURE(int(grid));
        const Setup s =
            run_setup(device, scene, ooc::setup_bucket_bytes<ooc::CpuSimtDevice>(triangles) + 4096, bucket, grid);
        check_against_serial(scene, s);
      }
  }
}

TEST_CASE("setup: extreme scenes give codes in range, and an arena too small is an error") {
  ooc_test::TempDir dir;
  // Coordinates at both ends of the float range, signed zeros, subnormals, and a mesh offset by 1e7.
  const std::string text =
      "v -3.4028234e38 0 0\nv 3.4028234e38 1 0\nv 0 -3.4028234e38 3.4028234e38\n"
      "v -0 0 -0\nv 0 -0 0\nv 1e-45 -1e-45 1e-38\n"
      "v 10000000 10000000 10000000\nv 10000001 10000000 10000000\nv 10000000 10000001 10000000\n"
      "f 1 2 3\nf 4 5 6\nf 7 8 9\nf 4 4 4\nf 1 1 1\n";
  ooc::Scene scene = ooc::load_obj(dir.write("extreme.obj", text)).scene;
  ooc::CpuSimtDevice device = ooc_test::make_device();
  for (ooc::MortonGrid grid : both_grids) {
    CAPTURE(int(grid));
    Setup s = run_setup(device, scene, 1 << 20, 0, grid);
    check_against_serial(scene, s);
    for (const ooc::Aabb& b : s.boxes)
      for (int a = 0; a < 3; ++a) CHECK((std::isfinite(b.lo[a]) && std::isfinite(b.hi[a])));
    if (grid == ooc::MortonGrid::centroid_bounds)
      CHECK(s.result.centroid_bounds.lo.x == -std::numeric_limits<float>::max());  // f 1 1 1
    Setup one = run_setup(device, scene, 1 << 20, 1, grid);
    CHECK(same_bits(one.codes.data(), s.codes.data(), s.codes.size() * 8));
  }
  // One triangle does not fit in 256 bytes: the arena says so, whether the kernels write
  // the outputs in place or through buffers.
  ooc::CpuSimtOptions downloads = device.options();
  downloads.host_access = false;
  ooc::CpuSimtDevice download_device(downloads);
  std::vector<std::uint64_t> codes(scene.triangle_count());
  for (ooc::CpuSimtDevice* d : {&device, &download_device}) {
    ooc::DeviceArena<ooc::CpuSimtDevice> small(*d, 256);
    CHECK_THROWS_AS(ooc::compute_scene_setup(small, scene, ooc::SetupOutputs{nullptr, nullptr, codes.data()}),
                    ooc::ArenaOverflow);
  }
}

// ---- How the geometry goes up: resident, streamed (indices + vertex range, or corners), corners.

namespace {

// A w x h grid mesh (2 triangles a cell, row by row) between `pad` unreferenced vertices at
// +-1e30 on each side (a kernel that read one would spoil the bounds); optionally 64-bit
// indices, and optionally the triangles interleaved from both ends, so that every bucket of
// two or more references nearly the whole vertex range.
ooc::Scene grid_scene(std::uint64_t w, std::uint64_t h, std::uint64_t pad, bool wide, bool scatter) {
  const std::uint64_t vertices = w * h + 2 * pad, triangles = 2 * (w - 1) * (h - 1);
  ooc::Scene s = ooc::Scene::allocate(ooc::SceneLayout::make(vertices, triangles, 0, 0, 0, wide));
  float* p = s.mutable_positions();
  for (std::uint64_t v = 0; v < vertices; ++v) {
    const bool before = v < pad, after = v >= pad + w * h;
    const std::uint64_t g = v - pad, x = g % w, y = g / w;
    const float far = before ? 1e30f : -1e30f;
    p[3 * v] = before || after ? far : 0.5f * float(x);
    p[3 * v + 1] = before || after ? -far : 0.25f * float(y) - 3.0f;
    p[3 * v + 2] = before || after ? far : 0.1f * float((x * 7 + y * 3) % 5);
  }
  std::vector<std::uint64_t> corners;
  for (std::uint64_t y = 0; y + 1 < h; ++y)
    for (std::uint64_t x = 0; x + 1 < w; ++x) {
      const std::uint64_t a = pad + y * w + x, b = a + 1, c = a + w, d = c + 1;
      for (std::uint64_t v : {a, b, c, b, d, c}) corners.push_back(v);
    }
  for (std::uint64_t k = 0; k < triangles; ++k) {
    const std::uint64_t t = !scatter ? k : (k % 2 == 0 ? k / 2 : triangles - 1 - k / 2);
    for (std::uint32_t c = 0; c < 3; ++c) s.set_index(ooc::SceneArray::indices, 3 * k + c, corners[3 * t + c]);
  }
  s.set_bounds(s.compute_bounds());
  return s;
}

// Serial oracle of the vertices triangles [first, first + count) reference.
std::pair<std::uint64_t, std::uint64_t> serial_range(const ooc::Scene& scene, std::uint64_t first, std::uint64_t count) {
  std::uint64_t lo = ~std::uint64_t(0), hi = 0;
  for (std::uint64_t i = 3 * first; i < 3 * (first + count); ++i) {
    lo = std::min(lo, scene.index_of(ooc::SceneArray::indices, i));
    hi = std::max(hi, scene.index_of(ooc::SceneArray::indices, i));
  }
  return {lo, hi + 1};
}

// Bytes up of a streamed setup by the rule: with pass 1 (`bounds_pass`), the keys and
// each bucket once in pass 1, as its index slice (16-byte aligned) + vertex range when that
// is at most its corners, else as corners, and again in pass 2, except the last bucket,
// which is still resident; without it, each bucket once in pass 2.
std::uint64_t expected_streamed_up(const ooc::Scene& scene, std::uint64_t bucket, bool corners_only,
                                   std::uint64_t* indexed = nullptr, bool bounds_pass = true) {
  const std::uint64_t n = scene.triangle_count(), ib = scene.index_bytes();
  std::uint64_t up = bounds_pass ? 4 * ooc::bounds_slot_count : 0;
  for (std::uint64_t first = 0; first < n; first += bucket) {
    const std::uint64_t count = std::min(bucket, n - first);
    const auto range = serial_range(scene, first, count);
    const std::uint64_t sliced = (3 * count * ib + 15) / 16 * 16 + 12 * (range.second - range.first);
    const bool as_slice = !corners_only && sliced <= 36 * count;
    if (indexed != nullptr && as_slice) ++*indexed;
    const std::uint64_t bytes = as_slice ? 3 * count * ib + 12 * (range.second - range.first) : 36 * count;
    up += bounds_pass && first + count < n ? 2 * bytes : bytes;
  }
  return up;
}

}  // namespace

TEST_CASE("setup: resident, streamed and corner geometry give the same bits; traffic follows the rule") {
  using Mode = ooc::SetupGeometryMode;
  struct Case {
    const char* name;
    ooc::Scene scene;
  };
  Case cases[] = {{"grid", grid_scene(40, 30, 5, false, false)},
                  {"grid 64-bit", grid_scene(33, 17, 3, true, false)},
                  {"grid scattered", grid_scene(37, 21, 2, false, true)},
                  {"soup", ooc::make_procedural_scene("builtin:soup:triangles=1500:seed=9")},
                  {"identical", ooc::make_procedural_scene("builtin:identical:triangles=600")}};
  for (const Case& c : cases)
    for (ooc::MortonGrid grid : both_grids) {
    CAPTURE(std::string(c.name));
    CAPTURE(int(grid));
    const bool bounds_pass = grid == ooc::MortonGrid::centroid_bounds;
    const std::uint64_t keys_bytes = bounds_pass ? 4 * ooc::bounds_slot_count : 0;
    const ooc::Scene& scene = c.scene;
    const std::uint64_t n = scene.triangle_count();
    const auto all = serial_range(scene, 0, n);
    const std::uint64_t scene_up = keys_bytes + 3 * n * scene.index_bytes() + 12 * (all.second - all.first);
    const std::uint64_t big = std::max(ooc::setup_bucket_bytes<ooc::CpuSimtDevice>(n),
                                       ooc::setup_resident_bytes<ooc::CpuSimtDevice>(scene, n)) + 4096;
    const std::uint64_t small = big / 16;
    ooc::CpuSimtDevice reference_device = ooc_test::make_device();
    const Setup reference = run_setup_mode(reference_device, scene, big, 0, Mode::corners, grid);
    check_against_serial(scene, reference);
    CHECK(reference.result.buckets == 1);
    CHECK(reference.traffic.to_device.bytes == keys_bytes + 36 * n);
    for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
      ooc::CpuSimtDevice device(options);
      for (Mode mode : {Mode::automatic, Mode::resident, Mode::streamed, Mode::corners})
        for (std::uint64_t arena : {big, small})
          for (std::uint64_t bucket : {std::uint64_t(0), std::uint64_t(97)}) {
            if (arena == small && bucket != 0) continue;  // small: the largest bucket that fits
            if (mode == Mode::resident && arena == small) continue;  // does not fit: checked below
            CAPTURE(int(mode));
            CAPTURE(arena);
            CAPTURE(bucket);
            const Setup s = run_setup_mode(device, scene, arena, bucket, mode, grid);
            CHECK(same_bits(s.codes.data(), reference.codes.data(), n * 8));
            CHECK(same_bits(s.boxes.data(), reference.boxes.data(), n * sizeof(ooc::Aabb)));
            CHECK(same_bits(s.centroids.data(), reference.centroids.data(), n * sizeof(ooc::Vec3f)));
            CHECK(same_bits(&s.result.bounds, &reference.result.bounds, sizeof(ooc::Aabb)));
            CHECK(same_bits(&s.result.centroid_bounds, &reference.result.centroid_bounds, sizeof(ooc::Aabb)));
            CHECK(s.result.buckets == (n + s.result.bucket_triangles - 1) / s.result.bucket_triangles);
            // Resident when asked, or automatic with no bucket in an arena that holds it all,
            // where the scene is smaller than its corners (not a soup).
            const bool resident =
                mode == Mode::resident ||
                (mode == Mode::automatic && bucket == 0 && arena == big && scene_up < reference.traffic.to_device.bytes);
            CHECK(s.result.resident == resident);
            // Automatic never moves more than the corner design in the same arena.
            if (mode == Mode::automatic && bucket == 0)
              CHECK(s.traffic.to_device.bytes <=
                    expected_streamed_up(
                        scene, run_setup_mode(device, scene, arena, 0, Mode::corners, grid).result.bucket_triangles,
                        true, nullptr, bounds_pass));
            if (bucket != 0) CHECK(s.result.bucket_triangles == std::min(bucket, n));
            std::uint64_t indexed = 0;
            const std::uint64_t expected =
                resident ? scene_up
                         : expected_streamed_up(scene, s.result.bucket_triangles, mode == Mode::corners, &indexed,
                                                bounds_pass);
            CHECK(s.traffic.to_device.bytes == expected);
            CHECK(s.result.indexed_buckets == indexed);
            // Down: the keys (with pass 1) and each output once.
            CHECK(s.traffic.to_host.bytes == keys_bytes + n * (sizeof(ooc::Aabb) + 12 + 8));
          }
    }
    // The streamed rule's choices, independently: a grid in row order goes up as indices
    // and vertex ranges; a soup (3 vertices of its own a triangle) and the scattered grid
    // as corners, so they never move more than the corner design.
    std::uint64_t indexed = 0;
    const std::uint64_t streamed_up = expected_streamed_up(scene, 97, false, &indexed);
    const std::uint64_t buckets = (n + 96) / 97;
    const std::string name = c.name;
    if (name == "grid" || name == "grid 64-bit") {
      CHECK(indexed >= buckets - 1);
      CHECK(streamed_up < expected_streamed_up(scene, 97, true));
      CHECK(scene_up < reference.traffic.to_device.bytes);
    }
    if (name == "soup") CHECK(indexed == 0);
    if (name == "soup") CHECK(scene_up > reference.traffic.to_device.bytes);
    }
}

TEST_CASE("setup: a scene whose bounds are unknown or not finite gets the bounds pass, and the same codes") {
  using Mode = ooc::SetupGeometryMode;
  const ooc::Scene scene = grid_scene(40, 30, 5, false, false);
  const std::uint64_t n = scene.triangle_count();
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  ooc::Scene unknown[3] = {scene, scene, scene};  // the same storage, other bounds
  unknown[0].set_bounds(ooc::Aabb::empty());
  unknown[1].set_bounds(ooc::Aabb{{nan, 0, 0}, {1, 1, 1}});
  unknown[2].set_bounds(ooc::Aabb{{0, 0, 0}, {inf, 1, 1}});
  const std::uint64_t big = std::max(ooc::setup_bucket_bytes<ooc::CpuSimtDevice>(n),
                                     ooc::setup_resident_bytes<ooc::CpuSimtDevice>(scene, n)) + 4096;
  ooc::CpuSimtDevice device = ooc_test::make_device();
  for (Mode mode : {Mode::automatic, Mode::streamed, Mode::corners})
    for (std::uint64_t arena : {big, big / 16}) {
      CAPTURE(int(mode));
      CAPTURE(arena);
      const Setup known = run_setup_mode(device, scene, arena, 0, mode);
      check_against_serial(scene, known);
      CHECK_FALSE(known.result.bounds_pass);
      for (const ooc::Scene& u : unknown) {
        const Setup s = run_setup_mode(device, u, arena, 0, mode);
        CHECK(s.result.bounds_pass);
        CHECK(same_bits(&s.result.bounds, &known.result.bounds, sizeof(ooc::Aabb)));
        CHECK(same_bits(&s.result.grid, &known.result.grid, sizeof(ooc::Aabb)));
        CHECK(same_bits(s.codes.data(), known.codes.data(), n * 8));
        CHECK(same_bits(s.boxes.data(), known.boxes.data(), n * sizeof(ooc::Aabb)));
      }
    }
}

TEST_CASE("setup: the resident scene at the edge of the arena, and errors") {
  using Mode = ooc::SetupGeometryMode;
  const ooc::Scene scene = grid_scene(23, 19, 4, false, false);
  const std::uint64_t n = scene.triangle_count();
  ooc::CpuSimtDevice device = ooc_test::make_device();
  const Setup reference = run_setup_mode(device, scene, 1 << 20, 0, Mode::corners);
  check_against_serial(scene, reference);
  // Exactly the resident bytes with outputs for all: one resident bucket.
  const std::uint64_t exact = ooc::setup_resident_bytes<ooc::CpuSimtDevice>(scene, n);
  CHECK(exact % 256 == 0);
  Setup s = run_setup_mode(device, scene, exact, 0, Mode::automatic);
  CHECK(s.result.resident);
  CHECK(s.result.buckets == 1);
  CHECK(same_bits(s.codes.data(), reference.codes.data(), n * 8));
  // One alignment unit less: automatic streams (outputs for fewer than all triangles would
  // be left, below min_resident_bucket), resident keeps the scene with output buckets.
  s = run_setup_mode(device, scene, exact - 256, 0, Mode::automatic);
  CHECK_FALSE(s.result.resident);
  CHECK(same_bits(s.codes.data(), reference.codes.data(), n * 8));
  s = run_setup_mode(device, scene, exact - 256, 0, Mode::resident);
  CHECK(s.result.resident);
  CHECK(s.result.buckets > 1);
  CHECK(same_bits(s.codes.data(), reference.codes.data(), n * 8));
  CHECK(same_bits(s.boxes.data(), reference.boxes.data(), n * sizeof(ooc::Aabb)));
  // Room for the resident geometry but not for one triangle's outputs: ArenaOverflow before
  // anything goes up, arena left as it was.
  {
    ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, ooc::setup_resident_bytes<ooc::CpuSimtDevice>(scene, 0));
    std::vector<std::uint64_t> codes(n);
    ooc::SetupConfig config;
    config.geometry = Mode::resident;
    CHECK_THROWS_AS(ooc::compute_scene_setup(arena, scene, ooc::SetupOutputs{nullptr, nullptr, codes.data()}, config),
                    ooc::ArenaOverflow);
    CHECK(arena.used() == 0);
    CHECK(arena.traffic().total().to_device.bytes == 0);
  }
  // An index out of range is refused, and the arena left as it was.
  {
    ooc::Scene bad = grid_scene(5, 4, 0, false, false);
    bad.set_index(ooc::SceneArray::indices, 7, bad.vertex_count());
    for (Mode mode : {Mode::automatic, Mode::streamed}) {
      ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 1 << 20);
      std::vector<std::uint64_t> codes(bad.triangle_count());
      ooc::SetupConfig config;
      config.geometry = mode;
      CHECK_THROWS_AS(ooc::compute_scene_setup(arena, bad, ooc::SetupOutputs{nullptr, nullptr, codes.data()}, config),
                      std::invalid_argument);
      CHECK(arena.used() == 0);
    }
  }
}
