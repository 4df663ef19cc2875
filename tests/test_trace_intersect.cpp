// The ray/triangle and ray/box tests (trace/intersect.hpp): distances and barycentrics
// against a double-precision oracle; the watertight test never lets a ray slip between
// the triangles of a closed mesh (rays from inside aimed exactly at shared vertices and
// edges), while the fast test's misses there are measured and reported; the slab test
// handles zero direction components (±inf, the 0 * inf NaN) and never culls the box of a
// triangle the ray hits.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include <ooc/trace/intersect.hpp>

#include "trace_test_util.hpp"

namespace {

using ooc::Vec3f;

Vec3f lerp3(const Vec3f& a, const Vec3f& b, const Vec3f& c, float u, float v) {
  const float w = 1.0f - u - v;
  return {w * a.x + u * b.x + v * c.x, w * a.y + u * b.y + v * c.y, w * a.z + u * b.z + v * c.z};
}

// Exact-enough oracle: t, u, v of the ray's plane crossing, in double (Cramer's rule).
bool double_hit(const ooc::Ray& r, const Vec3f& a, const Vec3f& b, const Vec3f& c, double& t, double& u, double& v) {
  const ooc_test::PlaneCrossing x = ooc_test::plane_crossing(r, a, b, c);
  if (x.det == 0) return false;
  t = x.t, u = x.u, v = x.v;
  return u >= 0 && v >= 0 && u + v <= 1;
}

}  // namespace

TEST_CASE("intersect: both triangle tests agree with a double-precision oracle inside and outside triangles") {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<float> pos(-10.0f, 10.0f), bary(0.05f, 0.9f);
  int checked = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    const Vec3f a{pos(rng), pos(rng), pos(rng)}, b{pos(rng), pos(rng), pos(rng)}, c{pos(rng), pos(rng), pos(rng)};
    const Vec3f o{pos(rng) * 3, pos(rng) * 3, pos(rng) * 3};
    float u = bary(rng), v = bary(rng);
    const bool inside = u + v < 0.95f;
    if (!inside) {  // a point clearly outside: beyond the edge opposite the first corner
      u += 0.1f;
      v += 0.1f;
    }
    const Vec3f target = lerp3(a, b, c, u, v);
    const ooc::Ray ray{o, 0.0f, {target.x - o.x, target.y - o.y, target.z - o.z}, 1e30f};
    double dt = 0, du = 0, dv = 0;
    const bool expect = double_hit(ray, a, b, c, dt, du, dv);
    // Grazing configurations are ill-conditioned for any oracle: keep the well-posed ones.
    const Vec3f n = ooc::triangle_normal(a, b, c);
    const double cosine = std::fabs(double(n.x) * ray.direction.x + double(n.y) * ray.direction.y +
                                    double(n.z) * ray.direction.z) /
                          std::sqrt((double(n.x) * n.x + double(n.y) * n.y + double(n.z) * n.z) *
                                    (double(ray.direction.x) * ray.direction.x + double(ray.direction.y) * ray.direction.y +
                                     double(ray.direction.z) * ray.direction.z));
    if (cosine < 0.05) continue;
    ++checked;
    const ooc::RayPrecomputed r = ooc::precompute_ray(ray);
    for (ooc::TriangleTest test : {ooc::TriangleTest::watertight, ooc::TriangleTest::fast}) {
      ooc::TriangleHit h{};
      const bool got = ooc::intersect_triangle(test, r, a, b, c, ray.tmin, ray.tmax, h);
      REQUIRE(got == expect);
      if (!got) continue;
      CHECK(std::fabs(h.t - dt) <= 1e-4 * std::fabs(dt));
      CHECK(std::fabs(h.u - du) <= 1e-4);
      CHECK(std::fabs(h.v - dv) <= 1e-4);
      // The range is honoured at both ends.
      CHECK_FALSE(ooc::intersect_triangle(test, r, a, b, c, h.t * 1.001f, ray.tmax, h));
      CHECK_FALSE(ooc::intersect_triangle(test, r, a, b, c, 0.0f, float(dt) * 0.999f, h));
    }
  }
  CHECK(checked > 10000);
}

TEST_CASE("intersect: two-sided, and the reported normal is (b - a) x (c - a)") {
  const Vec3f a{0, 0, 0}, b{1, 0, 0}, c{0, 1, 0};
  for (float dz : {-1.0f, 1.0f}) {
    const ooc::Ray ray{{0.25f, 0.25f, -dz}, 0.0f, {0, 0, dz}, 10.0f};
    const ooc::RayPrecomputed r = ooc::precompute_ray(ray);
    for (ooc::TriangleTest test : {ooc::TriangleTest::watertight, ooc::TriangleTest::fast}) {
      ooc::TriangleHit h;
      REQUIRE(ooc::intersect_triangle(test, r, a, b, c, 0.0f, 10.0f, h));
      CHECK(h.t == 1.0f);
      CHECK(h.u == 0.25f);
      CHECK(h.v == 0.25f);
    }
  }
  const Vec3f n = ooc::triangle_normal(a, b, c);
  CHECK(n.x == 0.0f);
  CHECK(n.y == 0.0f);
  CHECK(n.z == 1.0f);
}

TEST_CASE("intersect: watertight never misses at shared vertices and edges of a closed mesh; the fast test's misses are measured") {
  const ooc_test::Mesh m = ooc_test::icosphere(3, 1.0f, {0.3f, -0.2f, 0.1f});
  // Targets: every vertex, and points on every edge (midpoint and two off-centre points).
  std::vector<Vec3f> targets = m.vertices;
  for (std::uint64_t t = 0; t < m.triangles(); ++t)
    for (int e = 0; e < 3; ++e) {
      const Vec3f p = m.corner(t, e), q = m.corner(t, (e + 1) % 3);
      for (float s : {0.5f, 0.25f, 0.8125f})
        targets.push_back({p.x + s * (q.x - p.x), p.y + s * (q.y - p.y), p.z + s * (q.z - p.z)});
    }
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<float> off(-0.4f, 0.4f);
  std::uint64_t rays = 0, watertight_misses = 0, fast_misses = 0;
  for (int origin = 0; origin < 4; ++origin) {
    const Vec3f o{0.3f + off(rng), -0.2f + off(rng), 0.1f + off(rng)};  // inside the sphere
    for (const Vec3f& target : targets) {
      const ooc::Ray ray{o, 0.0f, {target.x - o.x, target.y - o.y, target.z - o.z}, 1e30f};
      const ooc::RayPrecomputed r = ooc::precompute_ray(ray);
      bool hit_w = false, hit_f = false;
      for (std::uint64_t t = 0; t < m.triangles() && !(hit_w && hit_f); ++t) {
        ooc::TriangleHit h;
        hit_w = hit_w || ooc::intersect_triangle_watertight(r.tri, m.corner(t, 0), m.corner(t, 1), m.corner(t, 2), 0.0f,
                                                             ray.tmax, h);
        hit_f = hit_f || ooc::intersect_triangle_fast(o, ray.direction, m.corner(t, 0), m.corner(t, 1), m.corner(t, 2),
                                                       0.0f, ray.tmax, h);
      }
      ++rays;
      watertight_misses += hit_w ? 0 : 1;
      fast_misses += hit_f ? 0 : 1;
    }
  }
  MESSAGE("rays from inside a closed icosphere (", m.triangles(), " triangles) aimed at its vertices and edges: ", rays,
          " rays, watertight misses ", watertight_misses, ", fast (Moller-Trumbore) misses ", fast_misses, " (",
          100.0 * double(fast_misses) / double(rays), "%)");
  CHECK(watertight_misses == 0);
}

TEST_CASE("intersect: the slab test with zero direction components (inf reciprocals, 0 * inf in a slab plane)") {
  const ooc::Aabb box{{0, 0, 0}, {1, 1, 1}};
  float tn = 0;
  auto hits = [&](Vec3f o, Vec3f d, float tmax = 1e30f) {
    return ooc::intersect_box(ooc::make_box_ray(ooc::Ray{o, 0.0f, d, tmax}), box, 0.0f, tmax, tn);
  };
  // Axis-parallel rays through the box, and beside it.
  CHECK(hits({-1, 0.5f, 0.5f}, {1, 0, 0}));
  CHECK(tn == 1.0f);
  CHECK(hits({2, 0.5f, 0.5f}, {-1, 0, 0}));
  CHECK(tn == 1.0f);
  CHECK_FALSE(hits({-1, 1.5f, 0.5f}, {1, 0, 0}));
  CHECK_FALSE(hits({-1, 0.5f, -0.5f}, {1, 0, 0}));
  CHECK_FALSE(hits({-1, 0.5f, 0.5f}, {-1, 0, 0}));  // points away
  // Rays lying in a face's plane: (bound - origin) = 0 times inf is NaN, which must not cull.
  CHECK(hits({0, -1, 0.5f}, {0, 1, 0}));
  CHECK(hits({1, -1, 0.5f}, {0, 1, 0}));
  CHECK(hits({1, -1, 1}, {0, 1, 0}));  // along an edge
  CHECK(hits({0.5f, 2, 0}, {-0.0f, -1, -0.0f}));  // negative zeros
  // Origin inside, and a segment ending before the box.
  CHECK(hits({0.5f, 0.5f, 0.5f}, {0, 0, 1}));
  CHECK(tn == 0.0f);
  CHECK_FALSE(hits({-1, 0.5f, 0.5f}, {1, 0, 0}, 0.5f));
  // A flat box (a triangle in an axis plane) is hit across it.
  const ooc::Aabb flat{{0, 0, 2}, {1, 1, 2}};
  CHECK(ooc::intersect_box(ooc::make_box_ray(ooc::Ray{{0.5f, 0.5f, 0}, 0.0f, {0, 0, 1}, 1e30f}), flat, 0.0f, 1e30f, tn));
  CHECK(tn == 2.0f);
}

TEST_CASE("intersect: the slab test never culls the box of a triangle the ray hits") {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  std::uint64_t hits = 0;
  for (int trial = 0; trial < 200000; ++trial) {
    // Boxes at varied scales and offsets, some flat (a triangle in an axis plane).
    const float scale = std::ldexp(1.0f, int(u01(rng) * 20) - 8), offset = std::ldexp(1.0f, int(u01(rng) * 16)) - 1;
    auto p = [&] { return Vec3f{offset + scale * u01(rng), offset + scale * u01(rng), offset + scale * u01(rng)}; };
    Vec3f a = p(), b = p(), c = p();
    if (trial % 4 == 0) b.z = c.z = a.z;
    if (trial % 8 == 1) {  // a thin sliver
      b = {a.x + (c.x - a.x) * 0.5f, a.y + (c.y - a.y) * 0.5f, a.z + (c.z - a.z) * 0.5f + scale * 1e-6f};
    }
    const Vec3f target = lerp3(a, b, c, u01(rng) * 0.5f, u01(rng) * 0.5f);
    Vec3f o = p();
    o = {o.x + (o.x - target.x) * 4, o.y + (o.y - target.y) * 4, o.z + (o.z - target.z) * 4};
    Vec3f d{target.x - o.x, target.y - o.y, target.z - o.z};
    if (trial % 16 == 3) d.x = 0.0f;  // axis-parallel components too
    if (trial % 16 == 7) o = {target.x, target.y, o.z}, d = {0.0f, 0.0f, target.z - o.z};
    const ooc::Ray ray{o, 0.0f, d, 1e30f};
    const ooc::RayPrecomputed r = ooc::precompute_ray(ray);
    ooc::TriangleHit h;
    if (!ooc::intersect_triangle_watertight(r.tri, a, b, c, 0.0f, ray.tmax, h)) continue;
    ++hits;
    ooc::Aabb box = ooc::Aabb::empty();
    box.grow(a);
    box.grow(b);
    box.grow(c);
    // Flat boxes have near == far exactly: rounding alone must not cull them.
    float tn;
    const bool box_hit = ooc::intersect_box(r.box, box, 0.0f, ray.tmax, tn);
    CHECK(box_hit);
    if (!box_hit) break;
  }
  CHECK(hits > 150000);
}
