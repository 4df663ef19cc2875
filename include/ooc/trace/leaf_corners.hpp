/// \file
/// Leaves whose triangles' corners lie in place, in the wide form's segments
/// (`WidenConfig::corners_in_place`), and the closest-hit test of such a leaf, four
/// triangles at once on the host's SIMD lanes.
///
/// Why: a leaf over local indices reads its node, then each triangle's three indices, then
/// the vertices they name: two dependent loads after the node's. With the corners in place
/// the leaf's corners follow the node at once, in rows one SIMD register wide. On the 4M
/// shelves and the bunny (docs/TRACE.md) bounce rays ran 1.2-1.4x faster; the price is 36
/// bytes a triangle against the indexed form's ~12 (16-bit indices and shared vertices).
/// Embree's leaves store their triangles the same way (`Triangle4`: four triangles' corners
/// side by side).
///
/// Layout: the corner block of a treelet holds its triangles leaf by leaf in local order; a
/// leaf over local triangles [first, first + count) starts at word 9 first and is nine rows
/// of `count` floats, row 3 j + d the axis-d coordinate of corner j of each triangle. Every
/// local triangle is in exactly one wide leaf, so the block is 9 words a triangle, plus 3
/// of slack for the last row's four-lane loads (`treelet_corner_words`).
///
/// What stays: each lane computes `intersect_triangle_watertight`'s operations in its
/// order, and a lane whose edge functions or t need that test's double-precision path
/// (an edge function zero, subnormal, infinite or NaN; t not finite; t's numerator
/// cancelling) runs the scalar test itself. The leaf's hits are then the scalar loop's:
/// the closest of (t, sorted position) over its triangles, tests check it.
#pragma once

#include <cfloat>
#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/scene/box_lanes.hpp"
#include "ooc/trace/intersect.hpp"
#include "ooc/trace/ray.hpp"
#include "ooc/trace/traverse.hpp"

namespace ooc {

/// Corner `corner` of triangle `i` of the leaf of `count` triangles whose block starts at `leaf`.
OOC_HD OOC_FORCE_INLINE Vec3f leaf_corner(const float* leaf, std::uint32_t count, std::uint32_t i, std::uint32_t corner) {
  const float* row = leaf + 3 * corner * count + i;
  return Vec3f{row[0], row[count], row[2 * count]};
}

/// Writes the corners of the leaf over `count` triangles (`corner(i, j)` the corner j of
/// its triangle i) into its block at `leaf`.
template <class Corner>
inline void write_leaf_corners(float* leaf, std::uint32_t count, Corner&& corner) {
  for (std::uint32_t i = 0; i < count; ++i)
    for (std::uint32_t j = 0; j < 3; ++j) {
      const Vec3f p = corner(i, j);
      leaf[(3 * j + 0) * count + i] = p.x;
      leaf[(3 * j + 1) * count + i] = p.y;
      leaf[(3 * j + 2) * count + i] = p.z;
    }
}

/// Tests the `count` triangles of the leaf whose block starts at `leaf` (its first triangle
/// at sorted position `first`) and keeps the closest in `best`, as `intersect_leaf` does for
/// an indexed leaf. Each group of four is tested against the best t at its start: a
/// triangle beyond a closer hit found in the same group loses to it anyway. A build that
/// may fuse multiplies and adds (`__FMA__`: -march=native and the like, where GCC and clang
/// contract by default) runs the scalar loop: fused lanes would round differently from the
/// scalar test that indexed leaves run, and the two forms' images would differ.
template <TriangleTest Test>
OOC_HD OOC_FORCE_INLINE void intersect_leaf_corners(const float* leaf, std::uint32_t first, std::uint32_t count,
                                                    const RayPrecomputed& r, float tmin, Hit& best) {
#if OOC_BOX_LANES && !defined(__FMA__)
  if (Test == TriangleTest::watertight) {
    const WatertightRay& w = r.tri;
    const __m128 ox = _mm_set1_ps(w.origin.x), oy = _mm_set1_ps(w.origin.y), oz = _mm_set1_ps(w.origin.z);
    const __m128 sx = _mm_set1_ps(w.sx), sy = _mm_set1_ps(w.sy), sz = _mm_set1_ps(w.sz);
    const __m128 zero = _mm_setzero_ps(), sign = _mm_set1_ps(-0.0f);
    const __m128 smallest = _mm_set1_ps(FLT_MIN), largest = _mm_set1_ps(FLT_MAX);
    const __m128 ratio = _mm_set1_ps(detail::watertight_cancellation_ratio);
    auto magnitude = [sign](__m128 x) { return _mm_andnot_ps(sign, x); };
    // std::isnormal lane by lane (NaN compares false).
    auto normal = [&](__m128 x) {
      const __m128 m = magnitude(x);
      return _mm_and_ps(_mm_cmpge_ps(m, smallest), _mm_cmple_ps(m, largest));
    };
    const std::uint32_t kx = std::uint32_t(w.kx), ky = std::uint32_t(w.ky), kz = std::uint32_t(w.kz);
    for (std::uint32_t g = 0; g < count; g += 4) {
      const int lanes = int(count - g < 4 ? count - g : 4);
      const int valid = (1 << lanes) - 1;
      const float tmax = best.t;
      const float* p = leaf + g;
      auto row = [&](std::uint32_t corner, std::uint32_t axis) { return _mm_loadu_ps(p + (3 * corner + axis) * count); };
      // intersect_triangle_watertight's steps on four triangles: corners relative to the
      // origin and sheared, then the edge functions.
      const __m128 az0 = _mm_sub_ps(row(0, kz), oz), bz0 = _mm_sub_ps(row(1, kz), oz), cz0 = _mm_sub_ps(row(2, kz), oz);
      const __m128 ax = _mm_sub_ps(_mm_sub_ps(row(0, kx), ox), _mm_mul_ps(sx, az0));
      const __m128 ay = _mm_sub_ps(_mm_sub_ps(row(0, ky), oy), _mm_mul_ps(sy, az0));
      const __m128 bx = _mm_sub_ps(_mm_sub_ps(row(1, kx), ox), _mm_mul_ps(sx, bz0));
      const __m128 by = _mm_sub_ps(_mm_sub_ps(row(1, ky), oy), _mm_mul_ps(sy, bz0));
      const __m128 cx = _mm_sub_ps(_mm_sub_ps(row(2, kx), ox), _mm_mul_ps(sx, cz0));
      const __m128 cy = _mm_sub_ps(_mm_sub_ps(row(2, ky), oy), _mm_mul_ps(sy, cz0));
      const __m128 u = _mm_sub_ps(_mm_mul_ps(cx, by), _mm_mul_ps(cy, bx));
      const __m128 v = _mm_sub_ps(_mm_mul_ps(ax, cy), _mm_mul_ps(ay, cx));
      const __m128 e = _mm_sub_ps(_mm_mul_ps(bx, ay), _mm_mul_ps(by, ax));  // the scalar test's w
      const int exact = _mm_movemask_ps(_mm_and_ps(_mm_and_ps(normal(u), normal(v)), normal(e)));
      const __m128 negative = _mm_or_ps(_mm_or_ps(_mm_cmplt_ps(u, zero), _mm_cmplt_ps(v, zero)), _mm_cmplt_ps(e, zero));
      const __m128 positive = _mm_or_ps(_mm_or_ps(_mm_cmpgt_ps(u, zero), _mm_cmpgt_ps(v, zero)), _mm_cmpgt_ps(e, zero));
      const int inside = ~_mm_movemask_ps(_mm_and_ps(negative, positive)) & exact & valid;
      int scalar = ~exact & valid;  // lanes the double-precision path decides
      if (inside != 0) {
        const __m128 det = _mm_add_ps(_mm_add_ps(u, v), e);
        const __m128 uaz = _mm_mul_ps(u, _mm_mul_ps(sz, az0)), vbz = _mm_mul_ps(v, _mm_mul_ps(sz, bz0)),
                     ecz = _mm_mul_ps(e, _mm_mul_ps(sz, cz0));
        const __m128 scaled_t = _mm_add_ps(_mm_add_ps(uaz, vbz), ecz);
        const __m128 inv_det = _mm_div_ps(_mm_set1_ps(1.0f), det);
        const __m128 t = _mm_mul_ps(scaled_t, inv_det);
        const int finite = _mm_movemask_ps(_mm_cmple_ps(magnitude(t), largest));
        const __m128 depths = _mm_add_ps(_mm_add_ps(magnitude(uaz), magnitude(vbz)), magnitude(ecz));
        const int cancels = _mm_movemask_ps(_mm_cmpgt_ps(depths, _mm_mul_ps(ratio, magnitude(scaled_t))));
        scalar |= inside & (~finite | cancels);
        const __m128 in_range = _mm_and_ps(_mm_cmpge_ps(t, _mm_set1_ps(tmin)), _mm_cmple_ps(t, _mm_set1_ps(tmax)));
        int hits = inside & finite & ~cancels & _mm_movemask_ps(in_range);
        if (hits != 0) {
          alignas(16) float ts[4], us[4], vs[4];
          _mm_store_ps(ts, t);
          _mm_store_ps(us, _mm_mul_ps(v, inv_det));
          _mm_store_ps(vs, _mm_mul_ps(e, inv_det));
          for (; hits != 0; hits &= hits - 1) {
            const std::uint32_t l = count_trailing_zeros32(std::uint32_t(hits)), i = g + l;
            if (!closer_hit(ts[l], first + i, best)) continue;
            best.t = ts[l];
            best.u = us[l];
            best.v = vs[l];
            best.triangle = first + i;
            best.normal = triangle_normal(leaf_corner(leaf, count, i, 0), leaf_corner(leaf, count, i, 1),
                                          leaf_corner(leaf, count, i, 2));
          }
        }
      }
      for (; scalar != 0; scalar &= scalar - 1) {
        const std::uint32_t i = g + count_trailing_zeros32(std::uint32_t(scalar));
        intersect_candidate<Test>(leaf_corner(leaf, count, i, 0), leaf_corner(leaf, count, i, 1),
                                  leaf_corner(leaf, count, i, 2), first + i, r, tmin, tmax, best);
      }
    }
    return;
  }
#endif
  for (std::uint32_t i = 0; i < count; ++i)
    intersect_candidate<Test>(leaf_corner(leaf, count, i, 0), leaf_corner(leaf, count, i, 1),
                              leaf_corner(leaf, count, i, 2), first + i, r, tmin, best.t, best);
}

}  // namespace ooc
