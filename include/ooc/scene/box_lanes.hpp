/// \file
/// The exact box arithmetic of the setup and refit kernels (`corner_box`, `box_union`) on
/// the host's 4-wide SSE2 registers: the three axes of a corner or box side in one register
/// (x, y, z and an unused fourth lane), with the scalar functions' rules lane by lane, so the
/// results are the same bits (tests/test_box_exact.cpp checks both against `Aabb::grow`).
/// The scalar forms stay for other back ends (`OOC_BOX_LANES` is 0 there).
///
/// `minps(x, y)` is `x < y ? x : y` and `maxps(x, y)` is `x > y ? x : y` lane by lane,
/// exactly the selects the scalar forms are written in, NaN included; the signed-zero fixes
/// are the same bit operations on the lanes.
#pragma once

#include <cstdint>
#include <cstring>

#include "ooc/scene/aabb.hpp"

#if defined(__SSE2__) && !defined(__CUDA_ARCH__)
#define OOC_BOX_LANES 1
#include <emmintrin.h>
#else
#define OOC_BOX_LANES 0
#endif

#if OOC_BOX_LANES
namespace ooc::box_lanes {

/// (p.x, p.y, p.z, 0) without reading past the point's 12 bytes.
inline __m128 load_point(const Vec3f& p) {
  // x and y as one 8-byte load (memcpy: a point is only 4-byte aligned, and _mm_load_sd
  // reads through a double pointer).
  double xy;
  std::memcpy(&xy, &p.x, sizeof xy);
  return _mm_movelh_ps(_mm_castpd_ps(_mm_set_sd(xy)), _mm_load_ss(&p.z));
}
/// A box's lo side (x, y, z, hi.x), read within its 24 bytes.
inline __m128 load_lo(const Aabb& b) { return _mm_loadu_ps(&b.lo.x); }
/// A box's hi side (x, y, z, hi.z), read within its 24 bytes.
inline __m128 load_hi(const Aabb& b) {
  const __m128 v = _mm_loadu_ps(&b.lo.z);  // lo.z, hi.x, hi.y, hi.z
  return _mm_shuffle_ps(v, v, _MM_SHUFFLE(3, 3, 2, 1));
}
/// The box of sides `lo` and `hi` (first three lanes of each).
inline Aabb to_box(__m128 lo, __m128 hi) {
  alignas(16) float l[4], h[4];
  _mm_store_ps(l, lo);
  _mm_store_ps(h, hi);
  return Aabb{{l[0], l[1], l[2]}, {h[0], h[1], h[2]}};
}

/// Writes the box of sides `lo` and `hi` (first three lanes of each) to `b` in two stores
/// within its 24 bytes, without `to_box`'s trip through memory.
inline void store_box(Aabb& b, __m128 lo, __m128 hi) {
  const __m128 z_x = _mm_shuffle_ps(lo, hi, _MM_SHUFFLE(0, 0, 2, 2));                // lo.z lo.z hi.x hi.x
  _mm_storeu_ps(&b.lo.x, _mm_shuffle_ps(lo, z_x, _MM_SHUFFLE(2, 0, 1, 0)));            // lo.x lo.y lo.z hi.x
  _mm_storel_pi(reinterpret_cast<__m64*>(&b.hi.y), _mm_shuffle_ps(hi, hi, _MM_SHUFFLE(3, 3, 2, 1)));  // hi.y hi.z
}

inline __m128 sign_mask() { return _mm_castsi128_ps(_mm_set1_epi32(std::int32_t(0x80000000u))); }
/// Lanes whose bits are exactly `bits` (all ones there).
inline __m128 bits_equal(__m128 v, std::uint32_t bits) {
  return _mm_castsi128_ps(_mm_cmpeq_epi32(_mm_castps_si128(v), _mm_set1_epi32(std::int32_t(bits))));
}

/// `detail::corner_lo` on each lane.
inline __m128 corner_lo(__m128 a, __m128 b, __m128 c) {
  __m128 m = _mm_min_ps(a, _mm_set1_ps(__builtin_huge_valf()));  // a < inf ? a : inf
  m = _mm_min_ps(b, m);
  m = _mm_min_ps(c, m);
  const __m128 neg_zero = _mm_or_ps(_mm_or_ps(bits_equal(a, 0x80000000u), bits_equal(b, 0x80000000u)),
                                    bits_equal(c, 0x80000000u));
  return _mm_or_ps(m, _mm_and_ps(_mm_and_ps(neg_zero, _mm_cmpeq_ps(m, _mm_setzero_ps())), sign_mask()));
}
/// `detail::corner_hi` on each lane.
inline __m128 corner_hi(__m128 a, __m128 b, __m128 c) {
  __m128 m = _mm_max_ps(a, _mm_set1_ps(-__builtin_huge_valf()));  // -inf < a ? a : -inf
  m = _mm_max_ps(b, m);
  m = _mm_max_ps(c, m);
  const __m128 pos_zero = _mm_or_ps(_mm_or_ps(bits_equal(a, 0u), bits_equal(b, 0u)), bits_equal(c, 0u));
  return _mm_andnot_ps(_mm_and_ps(_mm_and_ps(pos_zero, _mm_cmpeq_ps(m, _mm_setzero_ps())), sign_mask()), m);
}
/// `detail::union_lo` on each lane.
inline __m128 union_lo(__m128 a, __m128 b) {
  const __m128 m = _mm_min_ps(b, a);  // b < a ? b : a
  const __m128 zero_sign = _mm_and_ps(_mm_cmpeq_ps(m, _mm_setzero_ps()), sign_mask());
  return _mm_or_ps(m, _mm_and_ps(_mm_or_ps(a, b), zero_sign));
}
/// `detail::union_hi` on each lane.
inline __m128 union_hi(__m128 a, __m128 b) {
  const __m128 m = _mm_max_ps(b, a);  // a < b ? b : a
  const __m128 zero_sign = _mm_and_ps(_mm_cmpeq_ps(m, _mm_setzero_ps()), sign_mask());
  return _mm_or_ps(_mm_andnot_ps(zero_sign, m), _mm_and_ps(_mm_and_ps(a, b), zero_sign));
}

}  // namespace ooc::box_lanes
#endif
