/// \file
/// The two geometric tests of traversal (§6): ray/box and ray/triangle, with the per-ray
/// values both precompute once.
///
/// - Ray/box: the slab test made robust as Ize, "Robust BVH Ray Traversal" (JCGT 2(2),
///   2013) shows: the reciprocal direction keeps the sign of a zero component (±inf), the
///   0 * inf = NaN of a ray lying in a slab plane is ignored by comparisons written so that
///   NaN loses (the ray counts as inside that slab), and the far distance is multiplied by
///   1 + 2 gamma(3) (gamma(n) = n eps / (1 - n eps), eps = 2^-24), which bounds the
///   rounding of (bound - origin) * inverse, so that a box the exact ray meets is never
///   culled through rounding (for tmin >= 0).
/// - Ray/triangle, `TriangleTest::watertight` (default): Woop, Benthin, Wald,
///   "Watertight Ray/Triangle Intersection" (JCGT 2(1), 2013): the ray is sheared and
///   scaled once so that it runs along +z; the three 2D edge functions of a triangle are
///   then exact in sign up to their shared rounding, so two triangles sharing an edge
///   never both miss a ray through it; an edge function that rounds to zero is recomputed
///   in double, as the paper does. So is one that is not a normal float (products of
///   coordinates beyond ~1e19 overflow, below ~1e-19 they underflow), and then the rest of
///   the test runs in double too, where products of floats are exact: a scene scaled to
///   1e30 or 1e-30 hits as the unscaled one does (tests/test_extremes.cpp).
/// - `TriangleTest::fast`: Möller–Trumbore, fewer operations but not watertight: rays
///   through shared edges and vertices can slip between triangles (tests measure how often).
///
/// All functions are OOC_HD and use no std containers, so kernels call them directly.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>

#include "ooc/config.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/trace/ray.hpp"

namespace ooc {

/// Which ray/triangle test traversal uses.
enum class TriangleTest {
  watertight,  ///< Woop, Benthin, Wald 2013: no ray slips through a shared edge or vertex (default).
  fast,        ///< Möller–Trumbore: fewer operations, not watertight.
};

/// gamma(n) of floating-point error analysis (Higham; pbrt): n eps / (1 - n eps), with eps
/// half a float ulp of 1 (2^-24).
OOC_HD constexpr float rounding_gamma(int n) {
  return float(n) * 0x1p-24f / (1.0f - float(n) * 0x1p-24f);
}

/// The per-ray values of the robust slab test (Ize 2013).
struct BoxRay {
  Vec3f origin;    ///< Ray origin.
  Vec3f inverse;   ///< 1 / direction, per axis; ±inf (the direction's sign) for a zero component.
  /// Per axis: the direction's sign bit is set, so the box's `hi` is the near bound and
  /// `lo` the far one (else the other way round).
  bool negative[3];
};

/// The slab-test values of `ray`.
OOC_HD inline BoxRay make_box_ray(const Ray& ray) {
  BoxRay r;
  r.origin = ray.origin;
  // 1 / ±0 is ±inf in IEEE arithmetic, which is what the slab test wants (Ize §3).
  r.inverse = {1.0f / ray.direction.x, 1.0f / ray.direction.y, 1.0f / ray.direction.z};
  r.negative[0] = std::signbit(ray.direction.x);
  r.negative[1] = std::signbit(ray.direction.y);
  r.negative[2] = std::signbit(ray.direction.z);
  return r;
}

/// Robust ray/box slab test: true when the ray's segment [tmin, tmax] meets `box`; `tnear`
/// is then the entry distance (at least tmin). The far distance is enlarged by
/// 1 + 2 gamma(3) (Ize 2013) so rounding never culls a box the exact ray meets; a NaN
/// from 0 * inf (the ray lies in a slab's plane) is ignored, i.e. counts as inside.
OOC_HD OOC_FORCE_INLINE bool intersect_box(const BoxRay& r, const Aabb& box, float tmin, float tmax, float& tnear) {
  constexpr float far_scale = 1.0f + 2.0f * rounding_gamma(3);
  // Both slabs' distances, then the near and far one by the direction's sign: selects of
  // values already in registers, where picking the bounds first indexed the box through
  // memory (4M triangles: 5-15 % more rays a second on the radix tree, same bits).
  const float lx = (box.lo.x - r.origin.x) * r.inverse.x, hx = (box.hi.x - r.origin.x) * r.inverse.x;
  const float ly = (box.lo.y - r.origin.y) * r.inverse.y, hy = (box.hi.y - r.origin.y) * r.inverse.y;
  const float lz = (box.lo.z - r.origin.z) * r.inverse.z, hz = (box.hi.z - r.origin.z) * r.inverse.z;
  const float x0 = r.negative[0] ? hx : lx, x1 = (r.negative[0] ? lx : hx) * far_scale;
  const float y0 = r.negative[1] ? hy : ly, y1 = (r.negative[1] ? ly : hy) * far_scale;
  const float z0 = r.negative[2] ? hz : lz, z1 = (r.negative[2] ? lz : hz) * far_scale;
  // Written `candidate > current ? candidate : current`: a NaN candidate loses.
  float tn = tmin, tf = tmax;
  tn = x0 > tn ? x0 : tn;
  tn = y0 > tn ? y0 : tn;
  tn = z0 > tn ? z0 : tn;
  tf = x1 < tf ? x1 : tf;
  tf = y1 < tf ? y1 : tf;
  tf = z1 < tf ? z1 : tf;
  tnear = tn;
  return tn <= tf;
}

/// The per-ray values of the watertight test (Woop et al. 2013, Fig. 1): the axis the ray
/// runs most along becomes z (kz), the other two x and y (swapped when the ray runs along
/// -z, keeping the winding), and the shear (sx, sy) and scale sz map the ray to +z.
struct WatertightRay {
  Vec3f origin;  ///< Ray origin, permuted: (origin[kx], origin[ky], origin[kz]).
  int kx;        ///< Axis that becomes x.
  int ky;        ///< Axis that becomes y.
  int kz;        ///< Axis of the largest |direction| component.
  float sx;      ///< Shear of x: direction[kx] / direction[kz].
  float sy;      ///< Shear of y: direction[ky] / direction[kz].
  float sz;      ///< Scale of z: 1 / direction[kz].
};

/// The watertight-test values of `ray` (direction not all zero).
OOC_HD inline WatertightRay make_watertight_ray(const Ray& ray) {
  WatertightRay w;
  const float ax = std::fabs(ray.direction.x), ay = std::fabs(ray.direction.y), az = std::fabs(ray.direction.z);
  w.kz = ax > ay ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
  w.kx = w.kz == 2 ? 0 : w.kz + 1;
  w.ky = w.kx == 2 ? 0 : w.kx + 1;
  if (ray.direction[w.kz] < 0.0f) {
    const int t = w.kx;
    w.kx = w.ky;
    w.ky = t;
  }
  w.origin = {ray.origin[w.kx], ray.origin[w.ky], ray.origin[w.kz]};
  w.sx = ray.direction[w.kx] / ray.direction[w.kz];
  w.sy = ray.direction[w.ky] / ray.direction[w.kz];
  w.sz = 1.0f / ray.direction[w.kz];
  return w;
}

/// Both tests' per-ray values, computed once per ray.
struct RayPrecomputed {
  BoxRay box;             ///< Slab-test values.
  WatertightRay tri;      ///< Watertight-test values.
  Vec3f direction;        ///< The direction (Möller–Trumbore uses it as is).
};

/// The precomputed values of `ray`.
OOC_HD inline RayPrecomputed precompute_ray(const Ray& ray) {
  return RayPrecomputed{make_box_ray(ray), make_watertight_ray(ray), ray.direction};
}
static_assert(sizeof(Vec3f) == 3 * sizeof(float), "corners read as float arrays");

/// A ray/triangle hit: distance and the barycentric weights of the second and third
/// corners (u, v), as `Hit` stores them.
struct TriangleHit {
  float t;  ///< Distance in direction units.
  float u;  ///< Weight of corner 1.
  float v;  ///< Weight of corner 2.
};

namespace detail {

/// Cancellation in t's numerator u az + v bz + w cz beyond which t is recomputed from the
/// triangle's plane in double (`plane_t_in_double`): the numerator interpolates the
/// corners' depths, so a triangle much larger than t (a ground quad 1e6 across under a
/// camera 1 unit above it) leaves t with an error of ~eps times its corners' depths, not
/// times t. Below the ratio, t's relative error is at most ~ratio * 3 eps (~5e-5).
inline constexpr float watertight_cancellation_ratio = 256.0f;

/// t of the ray through the plane of (a, b, c), in double from the corners as given:
/// dot(a - o, n) / dot(D, n), n = (b - a) x (c - a), with D = direction * sz = (sx, sy, 1)
/// on axes (kx, ky, kz), so t = that ratio times sz. Differences of floats are exact in
/// double and their products nearly so: t is then as accurate as the ray's own rounding
/// (sx, sy, sz), whatever the triangle's size. `fallback` when the ray runs in the plane.
OOC_HD inline float plane_t_in_double(const WatertightRay& r, const Vec3f& a, const Vec3f& b, const Vec3f& c,
                                      float fallback) {
  const int k[3] = {r.kx, r.ky, r.kz};
  double p[3], e1[3], e2[3];
  for (int i = 0; i < 3; ++i) {
    p[i] = double(a[k[i]]) - double(r.origin[i]);  // the origin is stored permuted
    e1[i] = double(b[k[i]]) - double(a[k[i]]);
    e2[i] = double(c[k[i]]) - double(a[k[i]]);
  }
  const double n0 = e1[1] * e2[2] - e1[2] * e2[1], n1 = e1[2] * e2[0] - e1[0] * e2[2], n2 = e1[0] * e2[1] - e1[1] * e2[0];
  const double dn = double(r.sx) * n0 + double(r.sy) * n1 + n2;
  if (dn == 0.0) return fallback;
  return float((p[0] * n0 + p[1] * n1 + p[2] * n2) / dn * double(r.sz));
}

/// The watertight test from the sheared corners on, in double: float products of float
/// inputs are exact in double and cannot overflow or underflow there, so the edge
/// functions' signs are exact (the same signs the float test finds whenever its edge
/// functions are normal floats: a rounded product keeps the order of the exact ones, so a
/// float edge function is either of the exact sign or zero), and t, u, v are rounded once.
OOC_HD inline bool watertight_in_double(const WatertightRay& r, const Vec3f& a, const Vec3f& b, const Vec3f& c,
                                        float ax, float ay, float az0, float bx, float by, float bz0, float cx,
                                        float cy, float cz0, float tmin, float tmax, TriangleHit& hit) {
  const double u = double(cx) * double(by) - double(cy) * double(bx);
  const double v = double(ax) * double(cy) - double(ay) * double(cx);
  const double w = double(bx) * double(ay) - double(by) * double(ax);
  if ((u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0)) return false;
  const double det = u + v + w;
  if (det == 0.0) return false;
  const double sz = r.sz;
  const double az = sz * az0, bz = sz * bz0, cz = sz * cz0;
  const double scaled_t = u * az + v * bz + w * cz;
  float t = float(scaled_t / det);
  if (std::fabs(u * az) + std::fabs(v * bz) + std::fabs(w * cz) > watertight_cancellation_ratio * std::fabs(scaled_t))
    t = plane_t_in_double(r, a, b, c, t);
  // A t beyond float range is no hit a float ray can report.
  if (!(t >= tmin && t <= tmax) || !std::isfinite(t)) return false;
  hit.t = t;
  hit.u = float(v / det);
  hit.v = float(w / det);
  return true;
}

}  // namespace detail

/// The watertight test (Woop, Benthin, Wald 2013) of the ray against triangle (a, b, c):
/// true when it hits with t in [tmin, tmax]. Two-sided (no back-face culling). Rays
/// through an edge or vertex shared by two triangles hit at least one of them.
OOC_HD OOC_FORCE_INLINE bool intersect_triangle_watertight(const WatertightRay& r, const Vec3f& a, const Vec3f& b,
                                                           const Vec3f& c, float tmin, float tmax, TriangleHit& hit) {
  // Corners relative to the origin, then sheared into ray space (z along the ray). The
  // corners are read as float arrays so the ray's axes index them without selects.
  float pa[3], pb[3], pc[3];
  std::memcpy(pa, &a, sizeof pa);
  std::memcpy(pb, &b, sizeof pb);
  std::memcpy(pc, &c, sizeof pc);
  const float ax0 = pa[r.kx] - r.origin.x, ay0 = pa[r.ky] - r.origin.y, az0 = pa[r.kz] - r.origin.z;
  const float bx0 = pb[r.kx] - r.origin.x, by0 = pb[r.ky] - r.origin.y, bz0 = pb[r.kz] - r.origin.z;
  const float cx0 = pc[r.kx] - r.origin.x, cy0 = pc[r.ky] - r.origin.y, cz0 = pc[r.kz] - r.origin.z;
  const float ax = ax0 - r.sx * az0, ay = ay0 - r.sy * az0;
  const float bx = bx0 - r.sx * bz0, by = by0 - r.sy * bz0;
  const float cx = cx0 - r.sx * cz0, cy = cy0 - r.sy * cz0;
  // Scaled barycentrics: the 2D edge functions.
  float u = cx * by - cy * bx;
  float v = ax * cy - ay * cx;
  float w = bx * ay - by * ax;
  // An edge function that rounds to zero is recomputed in double: its sign then decides
  // between the two triangles sharing the edge consistently (Woop et al. §3.3). So is one
  // that overflowed (inf, or NaN from inf - inf) or underflowed (subnormal: the products
  // lost their precision), and the rest of the test with it.
  if (!(std::isnormal(u) && std::isnormal(v) && std::isnormal(w)))
    return detail::watertight_in_double(r, a, b, c, ax, ay, az0, bx, by, bz0, cx, cy, cz0, tmin, tmax, hit);
  if ((u < 0.0f || v < 0.0f || w < 0.0f) && (u > 0.0f || v > 0.0f || w > 0.0f)) return false;
  const float det = u + v + w;
  const float az = r.sz * az0, bz = r.sz * bz0, cz = r.sz * cz0;
  const float scaled_t = u * az + v * bz + w * cz;
  const float inv_det = 1.0f / det;
  float t = scaled_t * inv_det;
  // The edge functions' signs were right, but their sum or the t numerator overflowed.
  if (!std::isfinite(t))
    return detail::watertight_in_double(r, a, b, c, ax, ay, az0, bx, by, bz0, cx, cy, cz0, tmin, tmax, hit);
  // Corners' depths much larger than t: t from the plane, in double (see the ratio).
  if (std::fabs(u * az) + std::fabs(v * bz) + std::fabs(w * cz) > detail::watertight_cancellation_ratio * std::fabs(scaled_t))
    t = detail::plane_t_in_double(r, a, b, c, t);
  if (!(t >= tmin && t <= tmax)) return false;
  hit.t = t;
  hit.u = v * inv_det;
  hit.v = w * inv_det;
  return true;
}

/// The Möller–Trumbore test of the ray (origin, direction) against triangle (a, b, c):
/// true when it hits with t in [tmin, tmax]. Two-sided; not watertight.
OOC_HD OOC_FORCE_INLINE bool intersect_triangle_fast(const Vec3f& origin, const Vec3f& direction, const Vec3f& a,
                                                     const Vec3f& b, const Vec3f& c, float tmin, float tmax,
                                                     TriangleHit& hit) {
  const float e1x = b.x - a.x, e1y = b.y - a.y, e1z = b.z - a.z;
  const float e2x = c.x - a.x, e2y = c.y - a.y, e2z = c.z - a.z;
  const float px = direction.y * e2z - direction.z * e2y;
  const float py = direction.z * e2x - direction.x * e2z;
  const float pz = direction.x * e2y - direction.y * e2x;
  const float det = e1x * px + e1y * py + e1z * pz;
  if (det == 0.0f) return false;
  const float inv_det = 1.0f / det;
  const float sx = origin.x - a.x, sy = origin.y - a.y, sz = origin.z - a.z;
  const float u = (sx * px + sy * py + sz * pz) * inv_det;
  if (!(u >= 0.0f && u <= 1.0f)) return false;
  const float qx = sy * e1z - sz * e1y, qy = sz * e1x - sx * e1z, qz = sx * e1y - sy * e1x;
  const float v = (direction.x * qx + direction.y * qy + direction.z * qz) * inv_det;
  if (!(v >= 0.0f && u + v <= 1.0f)) return false;
  const float t = (e2x * qx + e2y * qy + e2z * qz) * inv_det;
  if (!(t >= tmin && t <= tmax)) return false;
  hit.t = t;
  hit.u = u;
  hit.v = v;
  return true;
}

/// The ray/triangle test `test` on the precomputed ray.
OOC_HD OOC_FORCE_INLINE bool intersect_triangle(TriangleTest test, const RayPrecomputed& r, const Vec3f& a,
                                                const Vec3f& b, const Vec3f& c, float tmin, float tmax,
                                                TriangleHit& hit) {
  return test == TriangleTest::watertight ? intersect_triangle_watertight(r.tri, a, b, c, tmin, tmax, hit)
                                          : intersect_triangle_fast(r.box.origin, r.direction, a, b, c, tmin, tmax, hit);
}

/// The geometric normal `Hit::normal` reports: (b - a) x (c - a), not normalized.
OOC_HD inline Vec3f triangle_normal(const Vec3f& a, const Vec3f& b, const Vec3f& c) {
  const float e1x = b.x - a.x, e1y = b.y - a.y, e1z = b.z - a.z;
  const float e2x = c.x - a.x, e2y = c.y - a.y, e2z = c.z - a.z;
  return {e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x};
}

}  // namespace ooc
