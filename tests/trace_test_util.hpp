// Helpers of the trace tests: a closed icosphere with shared vertices, random rays into a
// box, brute-force closest hits over every triangle (the tree-free oracle), and Hlbvh
// hierarchies built with the reference builder and layout.
#pragma once

#include <array>
#include <cmath>
#include <cstring>
#include <cstdint>
#include <map>
#include <random>
#include <utility>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/intersect.hpp>
#include <ooc/trace/ray.hpp>
#include <ooc/trace/traverse.hpp>

namespace ooc_test {

/// An indexed triangle mesh in plain vectors.
struct Mesh {
  std::vector<ooc::Vec3f> vertices;
  std::vector<std::uint32_t> indices;  // 3 a triangle
  std::uint64_t triangles() const { return indices.size() / 3; }
  ooc::Vec3f corner(std::uint64_t t, int c) const { return vertices[indices[3 * t + std::uint64_t(c)]]; }
};

/// A closed icosphere of radius `radius` around `center`: an icosahedron subdivided
/// `levels` times, every vertex shared by its triangles (projected onto the sphere, so the
/// coordinates are arbitrary floats and no two faces are coplanar).
inline Mesh icosphere(int levels, float radius = 1.0f, ooc::Vec3f center = {0.0f, 0.0f, 0.0f}) {
  const double p = (1.0 + std::sqrt(5.0)) / 2.0;
  std::vector<std::array<double, 3>> v = {{-1, p, 0}, {1, p, 0}, {-1, -p, 0}, {1, -p, 0}, {0, -1, p}, {0, 1, p},
                                          {0, -1, -p}, {0, 1, -p}, {p, 0, -1}, {p, 0, 1}, {-p, 0, -1}, {-p, 0, 1}};
  std::vector<std::uint32_t> f = {0, 11, 5, 0, 5,  1,  0, 1, 7, 0, 7,  10, 0, 10, 11, 1, 5, 9, 5, 11,
                                  4, 11, 10, 2, 10, 7, 6, 7, 1, 8, 3,  9,  4, 3,  4,  2, 3, 2, 6, 3,
                                  6, 8,  3,  8, 9,  4, 9, 5, 2, 4, 11, 6,  2, 10, 8,  6, 7, 9, 8, 1};
  auto normalize = [](std::array<double, 3> a) {
    const double l = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    return std::array<double, 3>{a[0] / l, a[1] / l, a[2] / l};
  };
  for (auto& a : v) a = normalize(a);
  for (int level = 0; level < levels; ++level) {
    std::map<std::pair<std::uint32_t, std::uint32_t>, std::uint32_t> mid;
    auto midpoint = [&](std::uint32_t a, std::uint32_t b) {
      const auto key = a < b ? std::make_pair(a, b) : std::make_pair(b, a);
      auto it = mid.find(key);
      if (it != mid.end()) return it->second;
      const std::uint32_t at = std::uint32_t(v.size());
      v.push_back(normalize({v[a][0] + v[b][0], v[a][1] + v[b][1], v[a][2] + v[b][2]}));
      mid[key] = at;
      return at;
    };
    std::vector<std::uint32_t> g;
    for (std::size_t t = 0; t < f.size(); t += 3) {
      const std::uint32_t a = f[t], b = f[t + 1], c = f[t + 2];
      const std::uint32_t ab = midpoint(a, b), bc = midpoint(b, c), ca = midpoint(c, a);
      g.insert(g.end(), {a, ab, ca, b, bc, ab, c, ca, bc, ab, bc, ca});
    }
    f.swap(g);
  }
  Mesh m;
  for (const auto& a : v)
    m.vertices.push_back({center.x + radius * float(a[0]), center.y + radius * float(a[1]), center.z + radius * float(a[2])});
  m.indices = f;
  return m;
}

/// The mesh as a scene (positions and 32-bit indices copied).
inline ooc::Scene mesh_scene(const Mesh& m) {
  const ooc::SceneLayout layout = ooc::SceneLayout::make(m.vertices.size(), m.triangles());
  ooc::Scene s = ooc::Scene::allocate(layout);
  float* pos = s.mutable_positions();
  for (std::size_t i = 0; i < m.vertices.size(); ++i) {
    pos[3 * i] = m.vertices[i].x;
    pos[3 * i + 1] = m.vertices[i].y;
    pos[3 * i + 2] = m.vertices[i].z;
  }
  for (std::size_t i = 0; i < m.indices.size(); ++i) s.set_index(ooc::SceneArray::indices, i, m.indices[i]);
  s.set_bounds(s.compute_bounds());
  return s;
}

/// A hierarchy over a scene: the reference tree (leaf size `leaf`) laid out with
/// large-root threshold `threshold`.
inline ooc::Hlbvh build_hlbvh(const ooc::TriangleView& view, std::uint64_t threshold, std::uint32_t leaf = 1) {
  const ooc::ReferenceInput in = ooc::prepare_reference_input(view);
  ooc::ReferenceBuildConfig config;
  config.leaf_size = leaf;
  const ooc::BvhTree tree = ooc::build_reference_tree(in.codes, in.boxes, config);
  const std::vector<std::uint32_t> ids(in.triangles.begin(), in.triangles.end());
  return ooc::layout_hlbvh(tree, view, ids.data(), threshold);
}

/// `n` rays from points of `bounds` grown by half its size each side toward points of
/// `bounds` (mostly hits, some misses), tmin 0, tmax inf.
inline std::vector<ooc::Ray> random_rays(const ooc::Aabb& bounds, std::uint64_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  const ooc::Vec3f size{bounds.hi.x - bounds.lo.x, bounds.hi.y - bounds.lo.y, bounds.hi.z - bounds.lo.z};
  std::vector<ooc::Ray> rays(n);
  for (auto& r : rays) {
    const ooc::Vec3f o{bounds.lo.x + size.x * (2.0f * u01(rng) - 0.5f), bounds.lo.y + size.y * (2.0f * u01(rng) - 0.5f),
                       bounds.lo.z + size.z * (2.0f * u01(rng) - 0.5f)};
    const ooc::Vec3f t{bounds.lo.x + size.x * u01(rng), bounds.lo.y + size.y * u01(rng), bounds.lo.z + size.z * u01(rng)};
    r = ooc::Ray{o, 0.0f, {t.x - o.x, t.y - o.y, t.z - o.z}, __builtin_huge_valf()};
  }
  return rays;
}

/// `n` rays from points of `bounds` grown by half its size each side: odd rays toward a
/// random point of a random triangle of `view`, away from its edges (hits even where
/// triangles are tiny; a target on a free edge would make hit and miss both right), even
/// rays toward a random point of `bounds`.
inline std::vector<ooc::Ray> scene_rays(const ooc::TriangleView& view, const ooc::Aabb& bounds, std::uint64_t n,
                                        std::uint64_t seed) {
  std::vector<ooc::Ray> rays = random_rays(bounds, n, seed);
  std::mt19937_64 rng(seed ^ 0x5bd1e995u);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  for (std::uint64_t i = 1; i < n; i += 2) {
    const std::uint64_t tri = rng() % view.triangle_count;
    float u = u01(rng), v = u01(rng);
    if (u + v > 1.0f) u = 1.0f - u, v = 1.0f - v;
    u = 0.05f + 0.85f * u, v = 0.05f + 0.85f * v;  // weights in [0.05, 0.9]
    const ooc::Vec3f a = view.corner(tri, 0), b = view.corner(tri, 1), c = view.corner(tri, 2);
    const float w = 1.0f - u - v;
    const ooc::Vec3f t{w * a.x + u * b.x + v * c.x, w * a.y + u * b.y + v * c.y, w * a.z + u * b.z + v * c.z};
    const ooc::Vec3f o = rays[i].origin;
    rays[i].direction = {t.x - o.x, t.y - o.y, t.z - o.z};
  }
  return rays;
}

/// The closest hit over every triangle of `h` by brute force, with the same test and the
/// same tie-break as the tracer (smallest t, then smallest sorted position): the oracle
/// that a traversal culls no triangle it should have tested.
inline ooc::Hit brute_force_hit(const ooc::Hlbvh& h, const ooc::TriangleView& view, const ooc::Ray& ray,
                                ooc::TriangleTest test = ooc::TriangleTest::watertight) {
  const ooc::RayPrecomputed r = ooc::precompute_ray(ray);
  ooc::Hit best = ooc::miss_hit(ray.tmax);
  std::uint32_t best_position = ooc::no_hit;
  for (std::uint64_t p = 0; p < h.primitive_count; ++p) {
    const std::uint32_t tri = h.triangle_ids[p];
    const ooc::Vec3f a = view.corner(tri, 0), b = view.corner(tri, 1), c = view.corner(tri, 2);
    ooc::TriangleHit th;
    if (!ooc::intersect_triangle(test, r, a, b, c, ray.tmin, best.t, th)) continue;
    if (th.t < best.t || (th.t == best.t && p < best_position)) {
      best = ooc::Hit{th.t, th.u, th.v, tri, ooc::triangle_normal(a, b, c)};
      best_position = std::uint32_t(p);
    }
  }
  return best;
}

/// A ray's crossing of a triangle's plane in double (Cramer's rule; exact enough that no
/// float scene overflows or underflows it): the independent oracle of the ray/triangle
/// tests. `det` is 0 for a ray in the plane or a degenerate triangle, and then t, u, v are
/// NaN.
struct PlaneCrossing {
  double det = 0, t = 0, u = 0, v = 0;
};

inline PlaneCrossing plane_crossing(const ooc::Ray& r, const ooc::Vec3f& a, const ooc::Vec3f& b,
                                    const ooc::Vec3f& c) {
  const double e1[3] = {double(b.x) - a.x, double(b.y) - a.y, double(b.z) - a.z};
  const double e2[3] = {double(c.x) - a.x, double(c.y) - a.y, double(c.z) - a.z};
  const double d[3] = {r.direction.x, r.direction.y, r.direction.z};
  const double s[3] = {double(r.origin.x) - a.x, double(r.origin.y) - a.y, double(r.origin.z) - a.z};
  const double p[3] = {d[1] * e2[2] - d[2] * e2[1], d[2] * e2[0] - d[0] * e2[2], d[0] * e2[1] - d[1] * e2[0]};
  PlaneCrossing x;
  x.det = e1[0] * p[0] + e1[1] * p[1] + e1[2] * p[2];
  if (x.det == 0.0) {
    x.t = x.u = x.v = std::nan("");
    return x;
  }
  const double q[3] = {s[1] * e1[2] - s[2] * e1[1], s[2] * e1[0] - s[0] * e1[2], s[0] * e1[1] - s[1] * e1[0]};
  x.u = (s[0] * p[0] + s[1] * p[1] + s[2] * p[2]) / x.det;
  x.v = (d[0] * q[0] + d[1] * q[1] + d[2] * q[2]) / x.det;
  x.t = (e2[0] * q[0] + e2[1] * q[1] + e2[2] * q[2]) / x.det;
  return x;
}

/// True when two hits are the same bits.
inline bool same_hit(const ooc::Hit& a, const ooc::Hit& b) { return std::memcmp(&a, &b, sizeof a) == 0; }

}  // namespace ooc_test
