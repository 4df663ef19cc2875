// The extremes suite (issue 8, point 3): scenes whose numbers push float arithmetic to its
// limits, each through the whole pipeline. The bunny scaled by 2^100 (~1.3e30: every
// product of two coordinates overflows float) and by 2^-100 (~7.9e-31: every such product
// underflows), the bunny offset by 1e7, huge and tiny triangles in one scene, a coplanar
// scene, thousands of identical triangles, points and segments among normal triangles, a
// closed mesh, rays parallel to the axes and grazing faces, a camera inside geometry. For
// each:
// - the out-of-core build (a 4 MiB arena, 1024-element pages: many treelets and rounds)
//   validates with tight boxes and equals the in-core reference layout word for word;
// - the out-of-core tracer's closest hits agree with Embree's (robust mode), and every
//   disagreement is classified as rounding (see `Explained` and docs/NUMERICS.md); the
//   scaled bunnies are compared with Embree on the unscaled bunny and unscaled rays: a
//   power-of-two scale is exact, so the exact answers (triangle, t, u, v) are the same;
// - a 32x24, 2 spp render through the out-of-core tracer has no NaN or infinite pixel.
#include <doctest/doctest.h>

#include <embree3/rtcore.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <map>
#include <random>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/camera.hpp>
#include <ooc/trace/hlbvh_tracer.hpp>
#include <ooc/trace/image.hpp>
#include <ooc/trace/path_tracer.hpp>

#include "backends.hpp"
#include "bvh_test_util.hpp"
#include "embree_tracer.hpp"
#include "embree_trees.hpp"
#include "trace_test_util.hpp"

namespace {

using Device = ooc::CpuSimtDevice;
using ooc::Hit;
using ooc::Ray;
using ooc::Vec3f;
using ooc_test::Mesh;
using ooc_test::embree_hits;
using ooc_test::layout_difference;

constexpr std::uint64_t arena_bytes = 4ull << 20;  // small: the bunny's build takes many rounds
constexpr std::uint32_t page_elements = 1024;      // small: many treelets

// ---------------------------------------------------------------------------------------
// Scenes

Mesh bunny_mesh() {
  const ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  const ooc::TriangleView view = loaded.scene.view();
  Mesh m;
  m.vertices.resize(view.vertex_count);
  for (std::uint64_t v = 0; v < view.vertex_count; ++v) m.vertices[v] = view.vertex(v);
  m.indices.resize(3 * view.triangle_count);
  for (std::uint64_t t = 0; t < view.triangle_count; ++t)
    for (std::uint32_t c = 0; c < 3; ++c) m.indices[3 * t + c] = std::uint32_t(view.vertex_index(t, c));
  return m;
}

/// Every vertex v -> v * scale + offset, in float (as a user's transform would round).
Mesh transformed(Mesh m, float scale, Vec3f offset = {0.0f, 0.0f, 0.0f}) {
  for (Vec3f& v : m.vertices) v = {v.x * scale + offset.x, v.y * scale + offset.y, v.z * scale + offset.z};
  return m;
}

/// Appends triangle (a, b, c) with three vertices of its own.
void add_triangle(Mesh& m, Vec3f a, Vec3f b, Vec3f c) {
  const std::uint32_t at = std::uint32_t(m.vertices.size());
  m.vertices.insert(m.vertices.end(), {a, b, c});
  m.indices.insert(m.indices.end(), {at, at + 1, at + 2});
}

/// A closed cube [-1, 1]^3, each face a k x k grid of quads (two triangles each), every
/// vertex shared: axis-aligned faces, coplanar triangles, shared edges on grid lines.
Mesh grid_cube(int k) {
  Mesh m;
  std::map<std::array<int, 3>, std::uint32_t> ids;
  auto vertex = [&](int i, int j, int l) {
    const std::array<int, 3> key = {i, j, l};
    auto it = ids.find(key);
    if (it != ids.end()) return it->second;
    const std::uint32_t at = std::uint32_t(m.vertices.size());
    m.vertices.push_back({2.0f * float(i) / float(k) - 1.0f, 2.0f * float(j) / float(k) - 1.0f,
                          2.0f * float(l) / float(k) - 1.0f});
    ids[key] = at;
    return at;
  };
  for (int axis = 0; axis < 3; ++axis)
    for (int side = 0; side < 2; ++side)
      for (int a = 0; a < k; ++a)
        for (int b = 0; b < k; ++b) {
          auto at = [&](int p, int q) {
            int c[3];
            c[axis] = side * k;
            c[(axis + 1) % 3] = p;
            c[(axis + 2) % 3] = q;
            return vertex(c[0], c[1], c[2]);
          };
          const std::uint32_t v00 = at(a, b), v10 = at(a + 1, b), v01 = at(a, b + 1), v11 = at(a + 1, b + 1);
          m.indices.insert(m.indices.end(), {v00, v10, v11, v00, v11, v01});
        }
  return m;
}

Mesh procedural_mesh(const std::string& spec) {
  const ooc::Scene s = ooc::make_procedural_scene(spec);
  const ooc::TriangleView view = s.view();
  Mesh m;
  for (std::uint64_t v = 0; v < view.vertex_count; ++v) m.vertices.push_back(view.vertex(v));
  for (std::uint64_t t = 0; t < view.triangle_count; ++t)
    for (std::uint32_t c = 0; c < 3; ++c) m.indices.push_back(std::uint32_t(view.vertex_index(t, c)));
  return m;
}

ooc::Aabb mesh_bounds(const Mesh& m) {
  ooc::Aabb box = ooc::Aabb::empty();
  for (const Vec3f& v : m.vertices) box.grow(v);
  return box;
}

// ---------------------------------------------------------------------------------------
// Build

struct Oracle {
  ooc::ReferenceInput input;
  ooc::BvhTree tree;
  ooc::Hlbvh layout;
};

Oracle oracle(const ooc::Scene& scene, std::uint32_t leaf, std::uint64_t threshold) {
  Oracle o;
  o.input = ooc::prepare_reference_input(scene.view());
  const std::vector<std::uint32_t> ids(o.input.triangles.begin(), o.input.triangles.end());
  ooc::ReferenceBuildConfig config;
  config.leaf_size = leaf;
  o.tree = ooc::build_reference_tree(o.input.codes, o.input.boxes, config);
  o.layout = ooc::layout_hlbvh(o.tree, scene.view(), ids.data(), threshold);
  return o;
}

bool finite_box(const ooc::Aabb& b) {
  return std::isfinite(b.lo.x) && std::isfinite(b.lo.y) && std::isfinite(b.lo.z) && std::isfinite(b.hi.x) &&
         std::isfinite(b.hi.y) && std::isfinite(b.hi.z);
}

/// The out-of-core build of `scene` through a small arena: checked against the reference
/// layout, the validator (tight boxes) and for non-finite boxes, with the paper's radix
/// treelets (returned for tracing) and with the SAH step.
ooc::Hlbvh checked_build(const ooc::Scene& scene, std::uint32_t leaf = 1) {
  const Oracle o = oracle(scene, leaf, page_elements);
  Device device = ooc_test::make_device();
  ooc::HlbvhBuildConfig config;
  config.page_elements = page_elements;
  config.leaf_size = leaf;
  ooc::HlbvhBuildStats stats;
  ooc::DeviceArena<Device> arena(device, arena_bytes);
  ooc::Hlbvh h = ooc::build_hlbvh(arena, scene, config, &stats);
  CHECK(arena.used() == 0);
  CHECK(arena.peak() <= arena.capacity());
  CHECK(layout_difference(h, o.layout) == "");
  const ooc::BvhTree tree = ooc::hlbvh_canonical_tree(h);
  CHECK(ooc::same_tree(tree, o.tree));
  ooc::ValidateOptions options;
  options.leaf_size = leaf;
  options.tight_boxes = true;
  const ooc::BvhValidation report = ooc::validate_tree(tree, o.input.boxes, options);
  CHECK_MESSAGE(report.ok(), report.summary());
  std::uint64_t nonfinite = 0;
  for (const ooc::BvhNode& node : tree.nodes) nonfinite += finite_box(node.box) ? 0 : 1;
  CHECK(nonfinite == 0);

  // The same with stage 3b's SAH step, down to the leaves and over radix levels below 64
  // triangles: its reference, the validator over the permuted triangles, finite boxes
  // (its areas are in double: no overflow at 1e30).
  const std::vector<std::uint32_t> ids(o.input.triangles.begin(), o.input.triangles.end());
  for (std::uint32_t radix_below : {0u, 64u}) {
    CAPTURE(radix_below);
    const ooc::SahTreeletTree sah = ooc::rebuild_treelets_sah(o.tree, scene.view(), ids.data(), page_elements, 16,
                                                              o.input.codes.data(), radix_below);
    config.treelet_sah_bins = 16;
    config.treelet_radix_below = radix_below;
    const ooc::Hlbvh hs = ooc::build_hlbvh(arena, scene, config);
    CHECK(layout_difference(hs, ooc::layout_hlbvh(sah.tree, scene.view(), sah.triangle_ids.data(), page_elements)) ==
          "");
    const ooc::BvhTree sah_tree = ooc::hlbvh_canonical_tree(hs);
    const ooc::TriangleView view = scene.view();
    const ooc::BvhValidation sah_report = ooc::validate_tree(
        sah_tree, [&](std::uint64_t i) { return view.triangle_bounds(hs.triangle_ids[i]); }, options);
    CHECK_MESSAGE(sah_report.ok(), sah_report.summary());
    nonfinite = 0;
    for (const ooc::BvhNode& node : sah_tree.nodes) nonfinite += finite_box(node.box) ? 0 : 1;
    CHECK(nonfinite == 0);
  }
  return h;
}

// ---------------------------------------------------------------------------------------
// Trace

/// Closest hits of `rays` through the out-of-core tracer of `h`'s layout, with a quarter
/// of the treelet bytes as its pool (at least the least budget), so that treelets come
/// and go.
template <class Hierarchy>
std::vector<Hit> trace_ooc_layout(const Hierarchy& h, const std::vector<Ray>& rays) {
  Device device = ooc_test::make_device();
  ooc::DeviceArena<Device> arena(device, 64ull << 20);
  ooc::TracerConfig config;
  const std::uint64_t least = ooc::SegmentTable<Device, Hierarchy>::min_budget_bytes(h);
  config.segment_budget_bytes = std::max<std::uint64_t>(4 * h.segments.size() / 4, least);
  ooc::HlbvhTracer<Device, Hierarchy> tracer(arena, h, config);
  std::vector<Hit> hits(rays.size());
  ooc::TraceStats stats;
  tracer.trace(rays.data(), hits.data(), rays.size(), &stats);
  if (h.treelets.size() > 4) CHECK(stats.rounds > stats.batches);  // out of core indeed
  return hits;
}

/// `trace_ooc_layout` on the tracer's 8-wide form of `h`, checked against the same on the
/// build's binary form and on the wide form with the leaves' corners in place (the same
/// bits: the four-lane leaf test hands the extremes' lanes to the scalar test).
std::vector<Hit> trace_ooc(const ooc::Hlbvh& h, const std::vector<Ray>& rays) {
  ooc::WidenConfig in_place;
  in_place.corners_in_place = true;
  const std::vector<Hit> wide = trace_ooc_layout(ooc::widen_hlbvh(h), rays);
  const std::vector<Hit> corners = trace_ooc_layout(ooc::widen_hlbvh(h, in_place), rays);
  const std::vector<Hit> binary = trace_ooc_layout(h, rays);
  std::size_t same = 0, same_corners = 0;
  for (std::size_t i = 0; i < rays.size(); ++i) {
    same += ooc_test::same_hit(wide[i], binary[i]) ? 1 : 0;
    same_corners += ooc_test::same_hit(corners[i], binary[i]) ? 1 : 0;
  }
  CHECK(same == rays.size());
  CHECK(same_corners == rays.size());
  return wide;
}

/// The ray against triangle `tri` in double (Möller–Trumbore; float inputs, so no
/// overflow or underflow for any float scene): t, the barycentrics, and the cosine between
/// ray and normal. `valid` is false for a triangle of zero area or a ray in its plane.
struct ExactHit {
  bool valid = false;
  double t = 0, u = 0, v = 0, cosine = 0;
  /// Barycentric distance within which a point is on an edge up to float rounding: a few
  /// ulps of the largest coordinate involved, over the triangle's smallest altitude, seen
  /// along the ray (divided by the cosine).
  double edge_slack = 0;
  bool inside(double slack) const { return valid && u >= -slack && v >= -slack && u + v <= 1.0 + slack; }
};

ExactHit exact_hit(const ooc::TriangleView& view, std::uint32_t tri, const Ray& r) {
  const Vec3f a = view.corner(tri, 0), b = view.corner(tri, 1), c = view.corner(tri, 2);
  const double e1[3] = {double(b.x) - a.x, double(b.y) - a.y, double(b.z) - a.z};
  const double e2[3] = {double(c.x) - a.x, double(c.y) - a.y, double(c.z) - a.z};
  const double d[3] = {r.direction.x, r.direction.y, r.direction.z};
  ExactHit h;
  const double n[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]};
  const double nl = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
  const double dl = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
  const ooc_test::PlaneCrossing x = ooc_test::plane_crossing(r, a, b, c);
  if (x.det == 0.0 || nl == 0.0) return h;
  h.valid = true;
  h.u = x.u;
  h.v = x.v;
  h.t = x.t;
  h.cosine = std::fabs(n[0] * d[0] + n[1] * d[1] + n[2] * d[2]) / (nl * dl);
  const double e3[3] = {double(c.x) - b.x, double(c.y) - b.y, double(c.z) - b.z};
  auto len = [](const double* e) { return std::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]); };
  const double longest = std::max({len(e1), len(e2), len(e3)});
  double m = 0;
  for (const Vec3f& q : {a, b, c, r.origin})
    m = std::max({m, std::fabs(double(q.x)), std::fabs(double(q.y)), std::fabs(double(q.z))});
  const double altitude = nl / longest;
  h.edge_slack = 1e-4 + 0x1p-21 * m / (altitude * std::max(h.cosine, 1e-3));
  return h;
}

/// Relative tolerance of every comparison: rounding of a float test, 1e-5 of the larger of
/// t and the scene's extent in direction units (an origin near a surface has a tiny t
/// whose error is set by the coordinates), divided by the cosine between ray and normal
/// (at least 1e-3): t's error grows as 1 / cos on grazing rays, in any float test.
bool same_t(double a, double b, const Ray& ray, double extent, double cosine) {
  const double len = std::sqrt(double(ray.direction.x) * ray.direction.x + double(ray.direction.y) * ray.direction.y +
                               double(ray.direction.z) * ray.direction.z);
  const double scale = std::max(std::fabs(b), extent / len);
  return std::fabs(a - b) <= 1e-5 * scale / std::max(cosine, 1e-3);
}

/// How the disagreements with Embree were explained (each one counts in one kind).
struct Explained {
  std::uint64_t rays = 0, hits = 0, agree = 0;
  std::uint64_t ties = 0;      // both hit, different triangles the ray meets at equal t
  std::uint64_t edges = 0;     // the nearer hit lies on an edge of its triangle: hit and miss both right
  std::uint64_t grazes = 0;    // the nearer hit's triangle is nearly parallel to the ray (cos < 1e-4)
  std::uint64_t embree_out = 0;  // Embree missed or hit farther; ours is the exact hit (double)
  std::uint64_t unexplained = 0;
};

/// Compares `ours` with Embree's `ref` on `rays` into `view` (the geometry both describe);
/// `extent` sets the scale of t's tolerance (0: the scene's largest extent).
Explained compare_with_embree(const ooc::TriangleView& view, const std::vector<Ray>& rays, const std::vector<Hit>& ours,
                              const std::vector<Hit>& ref, const std::string& what, double extent = 0.0) {
  if (extent == 0.0) {
    ooc::Aabb box = ooc::Aabb::empty();
    for (std::uint64_t t = 0; t < view.triangle_count; ++t) box.grow(view.triangle_bounds(t));
    extent = std::max({double(box.hi.x) - box.lo.x, double(box.hi.y) - box.lo.y, double(box.hi.z) - box.lo.z});
  }
  Explained e;
  e.rays = rays.size();
  for (std::size_t i = 0; i < rays.size(); ++i) {
    const Hit &a = ours[i], &b = ref[i];
    const Ray& ray = rays[i];
    e.hits += a.hit() ? 1 : 0;
    const ExactHit xa = a.hit() ? exact_hit(view, a.triangle, ray) : ExactHit{};
    const ExactHit xb = b.hit() ? exact_hit(view, b.triangle, ray) : ExactHit{};
    if (a.hit() == b.hit() && a.triangle == b.triangle) {
      ++e.agree;
      if (a.hit() && !same_t(a.t, b.t, ray, extent, xa.cosine)) {
        ++e.unexplained;
        FAIL_CHECK(what << ": ray " << i << ", triangle " << a.triangle << ": t " << a.t << ", Embree's " << b.t
                        << ", exact " << xa.t);
      }
      continue;
    }
    // Both hit, at equal t, triangles the ray meets there (within rounding of the
    // barycentrics): a shared edge or vertex, identical or overlapping coplanar triangles.
    // Which one is reported is a tie-break (ours: the smallest sorted position).
    if (a.hit() && b.hit() && same_t(a.t, b.t, ray, extent, std::min(xa.cosine, xb.cosine)) && xa.inside(1e-4) &&
        xb.inside(1e-4)) {
      ++e.ties;
      continue;
    }
    const Hit& nearer = a.t < b.t ? a : b;
    const ExactHit& xn = a.t < b.t ? xa : xb;
    // The nearer hit on (within rounding of) an edge of its triangle: a free edge, or a
    // silhouette edge the other test's rounding put on the other side (`edge_slack`).
    if (xn.valid && (std::min({xn.u, xn.v, 1.0 - xn.u - xn.v}) <= xn.edge_slack ||
                     std::min({nearer.u, nearer.v, 1.0f - nearer.u - nearer.v}) <= 1e-5f)) {
      ++e.edges;
      continue;
    }
    // A triangle nearly parallel to the ray (or of zero area in double: a float test may
    // still see a sliver): its edge functions nearly cancel and their sign is rounding.
    if (!xn.valid || xn.cosine < 1e-4) {
      ++e.grazes;
      continue;
    }
    // Ours is the nearer hit and the exact test in double agrees with it (t, and a point
    // well inside the triangle): Embree's float arithmetic lost this hit (its products
    // under- or overflow for directions or coordinates far from 1; docs/NUMERICS.md).
    if (a.hit() && a.t < b.t && xa.inside(-1e-3) && same_t(a.t, xa.t, ray, extent, xa.cosine)) {
      ++e.embree_out;
      continue;
    }
    ++e.unexplained;
    if (e.unexplained <= 3) {
      CAPTURE(i);
      CAPTURE(a.triangle);
      CAPTURE(b.triangle);
      CAPTURE(a.t);
      CAPTURE(b.t);
      CAPTURE(xa.t);
      CAPTURE(xb.t);
      CAPTURE(xn.u);
      CAPTURE(xn.v);
      CAPTURE(xn.cosine);
      FAIL_CHECK(what << ": a disagreement with Embree that is not rounding");
    }
  }
  MESSAGE(what, ": ", e.rays, " rays, ", e.hits, " hits, agreement with Embree ", 100.0 * double(e.agree) / double(e.rays),
          "% (", e.ties, " ties at equal t, ", e.edges, " edge hits, ", e.grazes, " grazing, ", e.embree_out,
          " exact hits Embree lost, ", e.unexplained, " other)");
  CHECK(e.unexplained == 0);
  return e;
}

/// Rays parallel to the axes toward interior points of random triangles and through
/// random vertices (two zero direction components), from outside `bounds`.
std::vector<Ray> axis_rays(const ooc::TriangleView& view, const ooc::Aabb& bounds, std::uint64_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  const float margin = std::max({bounds.hi.x - bounds.lo.x, bounds.hi.y - bounds.lo.y, bounds.hi.z - bounds.lo.z});
  std::vector<Ray> rays;
  for (std::uint64_t i = 0; i < n; ++i) {
    const std::uint64_t tri = rng() % view.triangle_count;
    const float u = 0.5f * u01(rng), v = 0.5f * u01(rng), w = 1.0f - u - v;
    const Vec3f a = view.corner(tri, 0), b = view.corner(tri, 1), c = view.corner(tri, 2);
    Vec3f o = i % 2 ? Vec3f{w * a.x + u * b.x + v * c.x, w * a.y + u * b.y + v * c.y, w * a.z + u * b.z + v * c.z} : a;
    Vec3f d{0.0f, 0.0f, 0.0f};
    const int axis = int(rng() % 3);
    const float sign = (rng() & 1) ? 1.0f : -1.0f;
    const float start = sign > 0 ? bounds.lo[axis] - margin : bounds.hi[axis] + margin;
    if (axis == 0) d.x = sign, o.x = start;
    if (axis == 1) d.y = sign, o.y = start;
    if (axis == 2) d.z = sign, o.z = start;
    rays.push_back(Ray{o, 0.0f, d, __builtin_huge_valf()});
  }
  return rays;
}

/// Rays grazing faces: through an interior point of a random triangle along one of its
/// edges (in its plane), or tilted out of the plane by 1e-3 or 1e-6 of the edge.
std::vector<Ray> grazing_rays(const ooc::TriangleView& view, std::uint64_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  std::vector<Ray> rays;
  for (std::uint64_t i = 0; i < n; ++i) {
    const std::uint64_t tri = rng() % view.triangle_count;
    const Vec3f a = view.corner(tri, 0), b = view.corner(tri, 1), c = view.corner(tri, 2);
    const Vec3f nrm = ooc::triangle_normal(a, b, c);
    const float nl = std::sqrt(nrm.x * nrm.x + nrm.y * nrm.y + nrm.z * nrm.z);
    const Vec3f e{b.x - a.x, b.y - a.y, b.z - a.z};
    const float el = std::sqrt(e.x * e.x + e.y * e.y + e.z * e.z);
    const float tilt = i % 3 == 0 ? 0.0f : (i % 3 == 1 ? 1e-3f : 1e-6f);
    const float k = nl > 0.0f && std::isfinite(nl) ? tilt * el / nl : 0.0f;
    const Vec3f d{e.x + k * nrm.x, e.y + k * nrm.y, e.z + k * nrm.z};
    const Vec3f p{(a.x + b.x + c.x) / 3.0f, (a.y + b.y + c.y) / 3.0f, (a.z + b.z + c.z) / 3.0f};
    const Vec3f o{p.x - 2.0f * d.x, p.y - 2.0f * d.y, p.z - 2.0f * d.z};
    if (d.x == 0.0f && d.y == 0.0f && d.z == 0.0f) continue;
    rays.push_back(Ray{o, 0.0f, d, __builtin_huge_valf()});
  }
  return rays;
}

/// The usual mix: random rays and rays toward triangle interiors (`scene_rays`), axis-
/// parallel ones and grazing ones.
std::vector<Ray> ray_mix(const ooc::TriangleView& view, const ooc::Aabb& bounds, std::uint64_t n, std::uint64_t seed) {
  std::vector<Ray> rays = ooc_test::scene_rays(view, bounds, n, seed);
  const std::vector<Ray> axis = axis_rays(view, bounds, n / 4, seed + 1);
  const std::vector<Ray> graze = grazing_rays(view, n / 4, seed + 2);
  rays.insert(rays.end(), axis.begin(), axis.end());
  rays.insert(rays.end(), graze.begin(), graze.end());
  return rays;
}

/// `rays` with origin and direction times `s` (a power of two: exact, t unchanged).
std::vector<Ray> scaled_rays(std::vector<Ray> rays, float s) {
  for (Ray& r : rays) {
    r.origin = {r.origin.x * s, r.origin.y * s, r.origin.z * s};
    r.direction = {r.direction.x * s, r.direction.y * s, r.direction.z * s};
  }
  return rays;
}

// ---------------------------------------------------------------------------------------
// Render

/// A 32x24, 2 spp render through the out-of-core tracer over `h` from `camera`:
/// no NaN or infinite pixel or sample. Returns the image's mean of the three channels.
double render_check(const ooc::Hlbvh& h, const ooc::Camera& camera) {
  Device device = ooc_test::make_device();
  ooc::DeviceArena<Device> arena(device, 64ull << 20);
  ooc::TracerConfig tc;  // a pool for every treelet: the paging itself is tested by `trace_ooc`
  ooc::HlbvhTracer<Device> tracer(arena, h, tc);
  ooc::PathTracerConfig config;
  config.width = 32;
  config.height = 24;
  config.spp = 2;
  ooc::PathTracer<Device> pt(device, camera, config);
  pt.render(tracer);
  const ooc::Image img = pt.image();
  CHECK(ooc::nonfinite_pixel_count(img) == 0);
  for (const ooc::FrameStats& fs : pt.frame_stats()) CHECK(fs.nonfinite_samples == 0);
  double sum = 0;
  for (const float c : img.rgb) sum += double(c);
  return sum / double(img.rgb.size());
}

/// Build, trace against Embree and render one scene; returns the comparison.
Explained run_case(const std::string& what, const Mesh& m, const std::vector<Ray>& rays, std::uint32_t leaf = 1) {
  INFO(what);
  const ooc::Scene scene = ooc_test::mesh_scene(m);
  const ooc::Hlbvh h = checked_build(scene, leaf);
  const std::vector<Hit> ours = trace_ooc(h, rays);
  const std::vector<Hit> ref = embree_hits(scene.view(), rays);
  const Explained e = compare_with_embree(scene.view(), rays, ours, ref, what);
  render_check(h, ooc::frame_scene(scene.bounds(), 32.0f / 24.0f));
  return e;
}

}  // namespace

TEST_CASE("extremes: the bunny scaled by 2^100 and 2^-100 builds, traces as the unscaled bunny does, renders") {
  const Mesh unit = bunny_mesh();
  const ooc::Scene unit_scene = ooc_test::mesh_scene(unit);
  const std::vector<Ray> rays = ray_mix(unit_scene.view(), unit_scene.bounds(), 2000, 101);
  const std::vector<Hit> ref = embree_hits(unit_scene.view(), rays);
  // Ours at scale 1: the host in-core tracer on the reference layout (the same tree the
  // out-of-core build gives, as every build here checks; cheaper than a third bunny build).
  std::vector<Hit> unit_ours(rays.size());
  ooc::trace_hlbvh_in_core(ooc_test::build_hlbvh(unit_scene.view(), page_elements), rays.data(), unit_ours.data(),
                           rays.size());
  for (const float s : {0x1p100f, 0x1p-100f}) {
    CAPTURE(s);
    const std::string what = s > 1.0f ? "bunny x 2^100" : "bunny x 2^-100";
    const ooc::Scene scene = ooc_test::mesh_scene(transformed(unit, s));
    const ooc::Hlbvh h = checked_build(scene, s > 1.0f ? 1 : 4);
    const std::vector<Ray> srays = scaled_rays(rays, s);
    const std::vector<Hit> ours = trace_ooc(h, srays);
    // The exact answers are the unscaled ones: compare with Embree on the unit bunny.
    const Explained e = compare_with_embree(unit_scene.view(), rays, ours, ref, what + " vs Embree at scale 1");
    // Axis rays through vertices and rays along edges make many ties (as at scale 1).
    CHECK(double(e.agree) >= 0.95 * double(e.rays));
    CHECK(e.hits > e.rays / 2);
    // And as our own tracer at scale 1 (same hit or miss, same triangle), but for ties:
    // at the extremes every edge function is computed in double, at scale 1 mostly in float.
    std::uint64_t same_as_unit = 0;
    for (std::size_t i = 0; i < rays.size(); ++i)
      same_as_unit += (ours[i].hit() == unit_ours[i].hit() && ours[i].triangle == unit_ours[i].triangle) ? 1 : 0;
    MESSAGE(what, ": the same hit as ours at scale 1 for ", same_as_unit, " of ", rays.size(), " rays");
    CHECK(double(same_as_unit) >= 0.99 * double(rays.size()));
    // Embree on the scaled scene itself, for the record (docs/NUMERICS.md).
    const std::vector<Hit> direct = embree_hits(scene.view(), srays);
    std::uint64_t same = 0, embree_hits_count = 0;
    for (std::size_t i = 0; i < srays.size(); ++i) {
      same += (direct[i].hit() == ours[i].hit() && direct[i].triangle == ours[i].triangle) ? 1 : 0;
      embree_hits_count += direct[i].hit() ? 1 : 0;
    }
    MESSAGE(what, ": Embree on the scaled scene hits ", embree_hits_count, " of ", srays.size(), " rays, agrees on ",
            same);
    render_check(h, ooc::frame_scene(scene.bounds(), 32.0f / 24.0f));
  }
}

TEST_CASE("extremes: the bunny offset by 1e7") {
  // 1e4 units across at 1e7 from the origin: a float ulp there is 1, so vertices snap to a
  // lattice of ~1500 steps across the bunny (many triangles collinear or points).
  const Mesh m = transformed(bunny_mesh(), 1e4f, {1e7f, 1e7f, 1e7f});
  const ooc::Scene scene = ooc_test::mesh_scene(m);
  const Explained e = run_case("bunny x 1e4 + 1e7", m, ray_mix(scene.view(), scene.bounds(), 2000, 202));
  // Snapped vertices make coplanar neighbours and slivers: ties are common, not wrong.
  CHECK(double(e.agree) >= 0.95 * double(e.rays));
}

namespace {

/// `b` grown on each axis to at least half its largest extent (a flat scene's rays then
/// come from off its plane).
ooc::Aabb thick(ooc::Aabb b) {
  const float e = 0.5f * std::max({b.hi.x - b.lo.x, b.hi.y - b.lo.y, b.hi.z - b.lo.z});
  if (b.hi.x - b.lo.x < e) b.lo.x -= e, b.hi.x += e;
  if (b.hi.y - b.lo.y < e) b.lo.y -= e, b.hi.y += e;
  if (b.hi.z - b.lo.z < e) b.lo.z -= e, b.hi.z += e;
  return b;
}

/// `n` rays from points of `bounds` toward interior points of triangles [first, last).
std::vector<Ray> targeted_rays(const Mesh& m, std::uint64_t first, std::uint64_t last, const ooc::Aabb& bounds,
                               std::uint64_t n, std::uint64_t seed) {
  std::vector<Ray> rays = ooc_test::random_rays(bounds, n, seed);
  std::mt19937_64 rng(seed + 7);
  std::uniform_real_distribution<float> u01(0.05f, 0.45f);
  for (Ray& r : rays) {
    const std::uint64_t t = first + rng() % (last - first);
    const float u = u01(rng), v = u01(rng), w = 1.0f - u - v;
    const Vec3f a = m.corner(t, 0), b = m.corner(t, 1), c = m.corner(t, 2);
    const Vec3f p{w * a.x + u * b.x + v * c.x, w * a.y + u * b.y + v * c.y, w * a.z + u * b.z + v * c.z};
    r.direction = {p.x - r.origin.x, p.y - r.origin.y, p.z - r.origin.z};
  }
  return rays;
}

/// Rays from `o` toward every vertex and every edge midpoint of `m` (through shared
/// vertices and edges of a closed mesh, where a non-watertight test slips through).
std::vector<Ray> rays_through_vertices_and_edges(const Mesh& m, Vec3f o) {
  std::vector<Ray> rays;
  for (const Vec3f& v : m.vertices) rays.push_back(Ray{o, 0.0f, {v.x - o.x, v.y - o.y, v.z - o.z}, __builtin_huge_valf()});
  for (std::uint64_t t = 0; t < m.triangles(); ++t) {
    const Vec3f p = m.corner(t, 0), q = m.corner(t, 1);
    const Vec3f e{0.5f * p.x + 0.5f * q.x, 0.5f * p.y + 0.5f * q.y, 0.5f * p.z + 0.5f * q.z};
    rays.push_back(Ray{o, 0.0f, {e.x - o.x, e.y - o.y, e.z - o.z}, __builtin_huge_valf()});
  }
  return rays;
}

std::uint64_t misses(const std::vector<Hit>& hits) {
  std::uint64_t n = 0;
  for (const Hit& h : hits) n += h.hit() ? 0 : 1;
  return n;
}

}  // namespace

TEST_CASE("extremes: huge and tiny triangles in one scene") {
  Mesh m = bunny_mesh();
  const ooc::Aabb bunny = mesh_bounds(m);
  const std::uint64_t first_tiny = m.triangles();
  // Tiny triangles 1e-6 across (~100 ulps of their coordinates) around the bunny,
  // and ones 1e-20 across near the origin (below what a ray from 0.1 away resolves).
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<float> u01(-1.0f, 1.0f);
  for (int i = 0; i < 2000; ++i) {
    const Vec3f c = m.corner(rng() % first_tiny, 0);
    const float s = i < 1800 ? 1e-6f : 1e-20f;
    const Vec3f k = bunny.center();  // 1.2 times as far from the centre: mostly outside the bunny
    const Vec3f p = i < 1800 ? Vec3f{k.x + 1.2f * (c.x - k.x), k.y + 1.2f * (c.y - k.y), k.z + 1.2f * (c.z - k.z)}
                             : Vec3f{s * u01(rng), 0.02f * u01(rng) + 0.1f, s * u01(rng)};
    add_triangle(m, p, {p.x + s * u01(rng), p.y + s * u01(rng), p.z}, {p.x, p.y + s * u01(rng), p.z + s * u01(rng)});
  }
  const std::uint64_t first_huge = m.triangles();
  // A ground quad 2e6 across under the bunny, a wall 2e15 across behind it.
  const float y = bunny.lo.y - 0.002f, z = bunny.lo.z - 0.05f;
  // (Its diagonal passes 5e5 from the bunny: near it, which of the two a ray meets would
  // be decided at the rounding of corners at 1e6, ~0.06.)
  add_triangle(m, {-5e5f, y, -1e6f}, {1.5e6f, y, -1e6f}, {1.5e6f, y, 1e6f});
  add_triangle(m, {-5e5f, y, -1e6f}, {1.5e6f, y, 1e6f}, {-5e5f, y, 1e6f});
  add_triangle(m, {-1e15f, -1e15f, z}, {1e15f, -1e15f, z}, {0.0f, 1e15f, z});
  const ooc::Scene scene = ooc_test::mesh_scene(m);
  std::vector<Ray> rays = ray_mix(scene.view(), bunny, 1600, 303);
  const std::vector<Ray> tiny = targeted_rays(m, first_tiny, first_huge, bunny, 800, 304);
  rays.insert(rays.end(), tiny.begin(), tiny.end());
  const ooc::Hlbvh h = checked_build(scene);
  const std::vector<Hit> ours = trace_ooc(h, rays);
  // t's tolerance on the bunny's scale, not the wall's.
  const double extent = double(bunny.hi.y) - bunny.lo.y;
  const Explained e =
      compare_with_embree(scene.view(), rays, ours, embree_hits(scene.view(), rays), "huge and tiny", extent);
  CHECK(double(e.agree) >= 0.97 * double(e.rays));
  std::uint64_t tiny_hits = 0, huge_hits = 0;
  for (const Hit& hit : ours) {
    tiny_hits += hit.hit() && hit.triangle >= first_tiny && hit.triangle < first_huge ? 1 : 0;
    huge_hits += hit.hit() && hit.triangle >= first_huge ? 1 : 0;
  }
  MESSAGE("huge and tiny: ", tiny_hits, " hits on tiny triangles, ", huge_hits, " on huge ones");
  CHECK(tiny_hits > 200);
  CHECK(huge_hits > 100);
  render_check(h, ooc::frame_scene(bunny, 32.0f / 24.0f));
}

TEST_CASE("extremes: every triangle coplanar; thousands of identical triangles") {
  {
    const Mesh m = procedural_mesh("builtin:coplanar:triangles=6000");
    const ooc::Scene scene = ooc_test::mesh_scene(m);
    // Off the plane (hits, ties between overlapping triangles), axis-parallel (half of
    // them in the plane) and grazing (in the plane or 1e-3, 1e-6 off it).
    const Explained e = run_case("coplanar", m, ray_mix(scene.view(), thick(scene.bounds()), 2000, 404));
    CHECK(e.hits > e.rays / 3);
    CHECK(double(e.agree + e.ties) >= 0.99 * double(e.rays));
  }
  {
    const Mesh m = procedural_mesh("builtin:identical:triangles=4000");
    const ooc::Scene scene = ooc_test::mesh_scene(m);
    const std::vector<Ray> rays = ray_mix(scene.view(), thick(scene.bounds()), 2000, 505);
    const ooc::Hlbvh h = checked_build(scene);
    const std::vector<Hit> ours = trace_ooc(h, rays);
    const Explained e = compare_with_embree(scene.view(), rays, ours, embree_hits(scene.view(), rays), "identical");
    CHECK(e.hits > e.rays / 4);
    CHECK(double(e.agree + e.ties) >= 0.99 * double(e.rays));
    // Equal t everywhere: the tie-break names the first sorted triangle, every time.
    std::uint64_t first = 0;
    for (const Hit& hit : ours) first += !hit.hit() || hit.triangle == h.triangle_ids[0] ? 1 : 0;
    CHECK(first == ours.size());
    render_check(h, ooc::frame_scene(scene.bounds(), 32.0f / 24.0f));
  }
}

TEST_CASE("extremes: points and segments among normal triangles") {
  Mesh m = procedural_mesh("builtin:soup:triangles=3000:size=0.1");
  const std::uint64_t normal = m.triangles();
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  for (int i = 0; i < 3000; ++i) {
    const Vec3f a{u01(rng), u01(rng), u01(rng)};
    const Vec3f b{a.x + 0.1f * u01(rng), a.y + 0.1f * u01(rng), a.z + 0.1f * u01(rng)};
    if (i % 3 == 0) add_triangle(m, a, a, a);  // a point
    if (i % 3 == 1) add_triangle(m, a, b, b);  // a segment (two corners equal)
    if (i % 3 == 2) {                          // a segment along a normal triangle's edge
      const std::uint64_t t = rng() % normal;
      add_triangle(m, m.corner(t, 0), m.corner(t, 1), m.corner(t, 0));
    }
  }
  const ooc::Scene scene = ooc_test::mesh_scene(m);
  std::vector<Ray> rays = ray_mix(scene.view(), scene.bounds(), 1600, 606);
  // Rays at the degenerate ones' points (their corners and the shared edges' midpoints).
  for (std::uint64_t t = normal; t < m.triangles(); t += 4) {
    const Vec3f p = m.corner(t, 0), q = m.corner(t, 1);
    const Vec3f o{p.x + 0.3f, p.y - 0.4f, p.z + 0.5f};
    const Vec3f target{0.5f * p.x + 0.5f * q.x, 0.5f * p.y + 0.5f * q.y, 0.5f * p.z + 0.5f * q.z};
    rays.push_back(Ray{o, 0.0f, {target.x - o.x, target.y - o.y, target.z - o.z}, __builtin_huge_valf()});
  }
  const ooc::Hlbvh h = checked_build(scene, 4);
  const std::vector<Hit> ours = trace_ooc(h, rays);
  const Explained e = compare_with_embree(scene.view(), rays, ours, embree_hits(scene.view(), rays), "zero-area");
  // Rays aimed at the segments along normal triangles' edges hit those edges: edge hits.
  CHECK(double(e.agree) >= 0.95 * double(e.rays));
  // A triangle of zero area is never hit (its edge functions sum to exactly zero).
  std::uint64_t degenerate = 0;
  for (const Hit& hit : ours) degenerate += hit.hit() && hit.triangle >= normal ? 1 : 0;
  CHECK(degenerate == 0);
  render_check(h, ooc::frame_scene(scene.bounds(), 32.0f / 24.0f));
}

TEST_CASE("extremes: a closed grid cube: axis-parallel and grazing rays, no escape at any scale") {
  const Mesh unit = grid_cube(12);
  {
    const ooc::Scene scene = ooc_test::mesh_scene(unit);
    // From outside: axis-parallel rays (through grid vertices, or in face planes when a
    // triangle's corner is the start) and rays along triangle edges in the face planes.
    const Explained e = run_case("grid cube", unit, ray_mix(scene.view(), scene.bounds(), 1600, 707));
    CHECK(e.hits > e.rays / 3);
  }
  int which = 0;
  for (const float s : {0x1p100f, 0x1p-100f, 1e-30f, 1e30f}) {
    CAPTURE(s);
    const Mesh m = transformed(unit, s);
    const ooc::Scene scene = ooc_test::mesh_scene(m);
    const ooc::Hlbvh h = checked_build(scene, 2);
    // From inside, along the axes through grid lines and vertices, and through every
    // vertex and edge midpoint: a closed mesh lets none out.
    std::vector<Ray> rays = rays_through_vertices_and_edges(m, {0.1f * s, -0.2f * s, 0.3f * s});
    for (int i = -11; i <= 11; ++i)  // inside: at +-12 a rounded origin may lie just outside
      for (int axis = 0; axis < 3; ++axis)
        for (const float sign : {1.0f, -1.0f}) {
          const float g = s * float(i) / 12.0f;  // a grid line's coordinate (or between two)
          Vec3f o{g, 0.5f * g, 0.0f}, d{0.0f, 0.0f, 0.0f};
          if (axis == 0) o = {0.0f, g, g}, d.x = sign * s;
          if (axis == 1) o = {g, 0.0f, -g}, d.y = sign * s;
          if (axis == 2) d.z = sign * s;
          rays.push_back(Ray{o, 0.0f, d, __builtin_huge_valf()});
        }
    const std::vector<Hit> hits = trace_ooc(h, rays);
    CHECK(misses(hits) == 0);
    // The camera inside the closed cube, or on one of its faces.
    const ooc::Camera cams[2] = {ooc::Camera{{0.3f * s, 0.2f * s, 0.1f * s}, {s, s, s}, {0, 1, 0}, 60.0f},
                                 ooc::Camera{{0.25f * s, 0.5f * s, s}, {0, 0, 0}, {0, 1, 0}, 90.0f}};
    render_check(h, cams[which++ % 2]);
  }
}

TEST_CASE("extremes: the camera inside the bunny and inside a closed sphere") {
  const Mesh bunny = bunny_mesh();
  const ooc::Scene scene = ooc_test::mesh_scene(bunny);
  const ooc::Hlbvh h = checked_build(scene, 4);
  const Vec3f c = scene.bounds().center();
  const double inside = render_check(h, ooc::Camera{c, {c.x + 1.0f, c.y, c.z}, {0, 1, 0}, 60.0f});
  CHECK(inside > 0.0);  // the camera light lights the inside
  const ooc_test::Mesh sphere = ooc_test::icosphere(4, 1.0f, {0.5f, -0.25f, 0.125f});
  const ooc::Hlbvh hs = checked_build(ooc_test::mesh_scene(sphere));
  render_check(hs, ooc::Camera{{0.5f, -0.25f, 0.125f}, {0, 0, 0}, {0, 1, 0}, 60.0f});
  const std::vector<Hit> hits = trace_ooc(hs, rays_through_vertices_and_edges(sphere, {0.7f, -0.1f, 0.0f}));
  CHECK(misses(hits) == 0);
}

TEST_CASE("extremes: the watertight test hits at every scale, and a huge triangle's t is its plane's") {
  // One triangle and one ray per power of two from 2^-126 to 2^127 of scale: the same hit
  // (a power-of-two scale is exact, so t, u, v are the same numbers) whether the products
  // of coordinates overflow, underflow or neither. Before the double fallback covered
  // non-normal edge functions, scales of 2^66 and up and 2^-75 and down missed, and 2^-72
  // to 2^-66 gave a wrong t.
  const Vec3f a{0.3f, -0.2f, 1.1f}, b{-0.4f, 0.7f, 0.9f}, c{0.5f, 0.6f, 1.4f};
  const Ray unit{{0.01f, 0.02f, -0.5f}, 0.0f, {0.1f, 0.25f, 1.6f}, __builtin_huge_valf()};
  ooc::TriangleHit expect{};
  REQUIRE(ooc::intersect_triangle_watertight(ooc::make_watertight_ray(unit), a, b, c, 0.0f, unit.tmax, expect));
  int same = 0, tried = 0;
  for (int k = -126 + 24; k <= 127 - 4; k += 3) {  // the corners stay normal floats
    const float s = std::ldexp(1.0f, k);
    auto sc = [s](Vec3f v) { return Vec3f{v.x * s, v.y * s, v.z * s}; };
    const Ray r{sc(unit.origin), 0.0f, sc(unit.direction), __builtin_huge_valf()};
    ooc::TriangleHit hit{};
    const bool ok = ooc::intersect_triangle_watertight(ooc::make_watertight_ray(r), sc(a), sc(b), sc(c), 0.0f, r.tmax, hit);
    ++tried;
    same += ok && std::fabs(hit.t - expect.t) <= 1e-6f * expect.t && std::fabs(hit.u - expect.u) <= 1e-6f &&
                    std::fabs(hit.v - expect.v) <= 1e-6f
                ? 1
                : 0;
  }
  CHECK(same == tried);
  // A ground triangle 2e6 across, the ray 1 unit above it: t within 1e-6 of the plane's
  // (interpolating the corners' depths alone would leave an error of ~eps * 1e6).
  std::mt19937_64 rng(77);
  std::uniform_real_distribution<float> u01(-1.0f, 1.0f);
  const Vec3f g0{-1e6f, 0.0f, -1e6f}, g1{1e6f, 0.5f, -1e6f}, g2{0.0f, -0.5f, 1e6f};
  Mesh ground;
  add_triangle(ground, g0, g1, g2);
  const ooc::Scene one = ooc_test::mesh_scene(ground);
  double worst = 0;
  for (int i = 0; i < 200; ++i) {
    const Ray r{{u01(rng), 1.0f + u01(rng) * 0.5f, u01(rng)}, 0.0f, {u01(rng), -1.0f, u01(rng)}, __builtin_huge_valf()};
    ooc::TriangleHit hit{};
    REQUIRE(ooc::intersect_triangle_watertight(ooc::make_watertight_ray(r), g0, g1, g2, 0.0f, r.tmax, hit));
    const ExactHit x = exact_hit(one.view(), 0, r);
    worst = std::max(worst, std::fabs(double(hit.t) - x.t) / x.t);
  }
  MESSAGE("ground 2e6 across: worst relative t error ", worst);
  CHECK(worst <= 1e-6);
  // The default camera of a scene at 1e30 is finite (its diagonal no longer overflows).
  const ooc::Camera cam = ooc::frame_scene(ooc::Aabb{{-1e30f, -1e30f, -1e30f}, {1e30f, 2e30f, 1e30f}}, 1.0f);
  CHECK(std::isfinite(cam.eye.x));
  CHECK(std::isfinite(cam.eye.y));
  CHECK(std::isfinite(cam.eye.z));
  CHECK_NOTHROW(ooc::make_camera_frame(cam, 1.0f));
}
