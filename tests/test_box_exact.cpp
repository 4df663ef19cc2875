// The branch-light boxes of the setup and refit kernels (corner_box, box_union), in both
// forms (the SSE2 lanes where the host has them, and the scalar one other back ends use),
// equal Aabb::grow bit for bit — signed zeros, infinities, denormals, and for corners NaN — on
// every combination of awkward coordinates and on random ones: the build's output must
// not change by a bit for them.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/scene.hpp>

namespace {

bool same_bits(const ooc::Aabb& a, const ooc::Aabb& b) { return std::memcmp(&a, &b, sizeof a) == 0; }

// The oracle: the empty box grown by each corner in turn.
ooc::Aabb grown(const ooc::Vec3f& p0, const ooc::Vec3f& p1, const ooc::Vec3f& p2) {
  ooc::Aabb b = ooc::Aabb::empty();
  b.grow(p0);
  b.grow(p1);
  b.grow(p2);
  return b;
}

// Coordinates where a minimum is easy to get wrong by a bit.
std::vector<float> awkward(bool with_nan) {
  const float inf = std::numeric_limits<float>::infinity();
  const float big = std::numeric_limits<float>::max();
  const float tiny = std::numeric_limits<float>::denorm_min();
  std::vector<float> v = {0.0f, -0.0f, 1.0f, -1.0f, inf, -inf, big, -big, tiny, -tiny, 2.5f};
  if (with_nan) {
    v.push_back(std::numeric_limits<float>::quiet_NaN());
    v.push_back(-std::numeric_limits<float>::quiet_NaN());
  }
  return v;
}

}  // namespace

TEST_CASE("boxes: corner_box equals growing the empty box by each corner, NaN and signed zeros included") {
  const std::vector<float> v = awkward(true);
  std::uint64_t mismatches = 0, cases = 0;
  // Each axis gets its own triple, so the three axes see different combinations.
  for (float a : v)
    for (float b : v)
      for (float c : v) {
        const ooc::Vec3f p0{a, b, c}, p1{b, c, a}, p2{c, a, b};
        mismatches += same_bits(ooc::corner_box(p0, p1, p2), grown(p0, p1, p2)) ? 0 : 1;
        mismatches += same_bits(ooc::detail::corner_box_scalar(p0, p1, p2), grown(p0, p1, p2)) ? 0 : 1;
        ++cases;
      }
  CHECK(cases == v.size() * v.size() * v.size());
  CHECK(mismatches == 0);

  std::mt19937 rng(7);
  std::uniform_int_distribution<int> pick(0, int(v.size()) - 1);
  std::uniform_real_distribution<float> real(-4.0f, 4.0f);
  for (int k = 0; k < 20000; ++k) {
    float x[9];
    for (float& f : x) f = (rng() & 3) == 0 ? v[std::size_t(pick(rng))] : real(rng);
    const ooc::Vec3f p0{x[0], x[1], x[2]}, p1{x[3], x[4], x[5]}, p2{x[6], x[7], x[8]};
    mismatches += same_bits(ooc::corner_box(p0, p1, p2), grown(p0, p1, p2)) ? 0 : 1;
    mismatches += same_bits(ooc::detail::corner_box_scalar(p0, p1, p2), grown(p0, p1, p2)) ? 0 : 1;
  }
  CHECK(mismatches == 0);
}

TEST_CASE("boxes: box_union equals growing the empty box by both boxes, for boxes without NaN") {
  const std::vector<float> v = awkward(false);
  std::uint64_t mismatches = 0;
  for (float a : v)
    for (float b : v)
      for (float c : v)
        for (float d : v) {
          const ooc::Aabb x{{a, b, c}, {d, c, b}}, y{{d, a, b}, {c, d, a}};
          ooc::Aabb oracle = ooc::Aabb::empty();
          oracle.grow(x);
          oracle.grow(y);
          mismatches += same_bits(ooc::box_union(x, y), oracle) ? 0 : 1;
          mismatches += same_bits(ooc::detail::box_union_scalar(x, y), oracle) ? 0 : 1;
        }
  CHECK(mismatches == 0);
  // The empty box is the identity, as for grow.
  const ooc::Aabb x{{-0.0f, 0.0f, 1.0f}, {0.0f, -0.0f, 2.0f}};
  CHECK(same_bits(ooc::box_union(ooc::Aabb::empty(), x), x));
  CHECK(same_bits(ooc::box_union(x, ooc::Aabb::empty()), x));
  CHECK(same_bits(ooc::detail::box_union_scalar(ooc::Aabb::empty(), x), x));
  CHECK(same_bits(ooc::detail::box_union_scalar(x, ooc::Aabb::empty()), x));
}

#if OOC_BOX_LANES
TEST_CASE("boxes: store_box writes the box of two lanes as to_box does, and nothing beside it") {
  using namespace ooc::box_lanes;
  const std::vector<float> v = awkward(false);
  std::mt19937 rng(11);
  std::uniform_int_distribution<int> pick(0, int(v.size()) - 1);
  for (int k = 0; k < 1000; ++k) {
    float x[8];
    for (float& f : x) f = v[std::size_t(pick(rng))];
    const __m128 lo = _mm_setr_ps(x[0], x[1], x[2], x[3]), hi = _mm_setr_ps(x[4], x[5], x[6], x[7]);
    ooc::Aabb boxes[3];
    std::memset(boxes, 0xA5, sizeof boxes);
    store_box(boxes[1], lo, hi);
    CHECK(same_bits(boxes[1], to_box(lo, hi)));
    ooc::Aabb guard;
    std::memset(&guard, 0xA5, sizeof guard);
    CHECK(same_bits(boxes[0], guard));
    CHECK(same_bits(boxes[2], guard));
  }
}
#endif
