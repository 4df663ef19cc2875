/// \file
/// 60-bit Morton codes (20 bits per axis) of triangle centroids on a grid over a box (the
/// scene's bounds, or the centroids' own: `MortonGrid`), as HLBVH sorts them (§5, [PL10]).
/// Quantization is robust: it runs in double so that extents near 2 * FLT_MAX do not
/// overflow, an axis with zero extent quantizes to 0, and every value is clamped into
/// [0, 2^20 - 1] (NaN to 0), so a code is always < 2^60.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/scene/box_lanes.hpp"

namespace ooc {

/// Bits of a Morton code per axis.
inline constexpr std::uint32_t morton_bits_per_axis = 20;
/// Cells per axis (2^20).
inline constexpr std::uint32_t morton_cells = 1u << morton_bits_per_axis;

/// The box a Morton grid spans.
enum class MortonGrid {
  /// The scene's bounding box, as the paper samples centroids (§5): every loaded scene
  /// carries it (`Scene::bounds`), so the setup stage takes one pass over the triangles.
  scene_bounds,
  /// The bounds of the triangles' centroids: a pass of its own before the codes (on a
  /// streamed scene the triangles go up twice); a grid finer by what the outermost
  /// triangles reach beyond their centroids.
  centroid_bounds,
};

/// Maps centroids to integer cells: cell = floor((c - lo) * cells / (hi - lo)), clamped.
/// A coarser grid of 2^b cells an axis (b < 20: a speed/quality knob, issue 8) keeps the
/// 60-bit layout: a cell's low 20 - b bits are cleared, so codes of one coarse cell are
/// equal and the tree splits them by count. Plain data, passed to kernels by value.
struct MortonQuantizer {
  double lo[3];     ///< The grid box's smallest corner.
  double scale[3];  ///< cells / extent, or 0 for an axis with zero extent.
  std::uint32_t keep_mask = morton_cells - 1;  ///< The cell bits kept (the top b of 20).

  /// The quantizer of a grid over `box` (an empty box quantizes everything to cell 0).
  OOC_HD static MortonQuantizer of(const Aabb& box, std::uint32_t bits_per_axis = morton_bits_per_axis) {
    MortonQuantizer q;
    const std::uint32_t bits = bits_per_axis < 1 ? 1 : (bits_per_axis > morton_bits_per_axis ? morton_bits_per_axis : bits_per_axis);
    q.keep_mask = (morton_cells - 1) & ~((1u << (morton_bits_per_axis - bits)) - 1u);
    for (int a = 0; a < 3; ++a) {
      double lo = box.lo[a], hi = box.hi[a];
      double extent = hi - lo;  // exact enough in double, never overflows for floats
      q.lo[a] = lo;
      q.scale[a] = (extent > 0.0 && extent < 1e300) ? double(morton_cells) / extent : 0.0;
      if (!(lo == lo)) q.lo[a] = 0.0;  // NaN bounds: everything to cell 0
    }
    return q;
  }
  /// Cell of coordinate `c` on `axis`, in [0, 2^20 - 1] (low bits cleared on a coarser grid).
  OOC_HD std::uint32_t cell(float c, int axis) const {
    double t = (double(c) - lo[axis]) * scale[axis];
    if (!(t > 0.0)) return 0;  // below, on the lower bound, or NaN
    if (t >= double(morton_cells - 1)) return (morton_cells - 1) & keep_mask;
    return std::uint32_t(t) & keep_mask;
  }
};

namespace detail {

/// Spreads the low 20 bits of `v` so that bit i moves to bit 3i, by shifts and masks.
OOC_HD constexpr std::uint64_t morton_spread20_bits(std::uint32_t v) {
  std::uint64_t x = v & 0xFFFFFu;
  x = (x | (x << 32)) & 0x001F00000000FFFFull;
  x = (x | (x << 16)) & 0x001F0000FF0000FFull;
  x = (x | (x << 8)) & 0x100F00F00F00F00Full;
  x = (x | (x << 4)) & 0x10C30C30C30C30C3ull;
  x = (x | (x << 2)) & 0x1249249249249249ull;
  return x;
}

/// Every 10-bit value spread (bit i to bit 3i; 30 bits).
struct MortonSpread10Table {
  std::uint32_t spread[1024];
  constexpr MortonSpread10Table() : spread{} {
    for (std::uint32_t v = 0; v < 1024; ++v) spread[v] = std::uint32_t(morton_spread20_bits(v));
  }
};
inline constexpr MortonSpread10Table morton_spread10_table{};

}  // namespace detail

/// Spreads the low 20 bits of `v` so that bit i moves to bit 3i. On the host, two lookups
/// in a 4 KiB table of spread 10-bit halves: the five dependent shift-and-mask steps, three
/// times a code, had been about a quarter of the setup's triangle kernel (4M triangles:
/// 15 against 8 ms for the codes of 4M cells alone, 2 threads). CUDA device code keeps the
/// shifts (a table would live in constant memory, serialising a warp's scattered reads).
OOC_HD inline std::uint64_t morton_spread20(std::uint32_t v) {
#if defined(__CUDA_ARCH__)
  return detail::morton_spread20_bits(v);
#else
  const std::uint32_t* half = detail::morton_spread10_table.spread;
  return std::uint64_t(half[v & 1023u]) | (std::uint64_t(half[(v >> 10) & 1023u]) << 30);
#endif
}

/// The 60-bit Morton code of cells (x, y, z): x holds the most significant bit of each triple.
OOC_HD inline std::uint64_t morton60_of_cells(std::uint32_t x, std::uint32_t y, std::uint32_t z) {
  return (morton_spread20(x) << 2) | (morton_spread20(y) << 1) | morton_spread20(z);
}

/// The 60-bit Morton code of centroid `c`. Where the host has SSE2, x and y quantize in
/// the two lanes of one register: the same subtraction and product in double, and the
/// clamps as max(t, 0) (a NaN gives 0, as `cell`'s test does) and min(t, 2^20 - 1) before
/// the truncation, so the cells are `cell`'s bits.
OOC_HD inline std::uint64_t morton60(const Vec3f& c, const MortonQuantizer& q) {
#if OOC_BOX_LANES
  const __m128d zero = _mm_setzero_pd(), last = _mm_set1_pd(double(morton_cells - 1));
  __m128d xy = _mm_mul_pd(_mm_sub_pd(_mm_set_pd(double(c.y), double(c.x)), _mm_loadu_pd(q.lo)), _mm_loadu_pd(q.scale));
  __m128d z = _mm_mul_sd(_mm_sub_sd(_mm_set_sd(double(c.z)), _mm_load_sd(q.lo + 2)), _mm_load_sd(q.scale + 2));
  xy = _mm_min_pd(_mm_max_pd(xy, zero), last);
  z = _mm_min_sd(_mm_max_sd(z, zero), last);
  const __m128i cells = _mm_cvttpd_epi32(xy);
  const std::uint32_t x = std::uint32_t(_mm_cvtsi128_si32(cells)) & q.keep_mask;
  const std::uint32_t y = std::uint32_t(_mm_cvtsi128_si32(_mm_shuffle_epi32(cells, 1))) & q.keep_mask;
  return morton60_of_cells(x, y, std::uint32_t(_mm_cvttsd_si32(z)) & q.keep_mask);
#else
  return morton60_of_cells(q.cell(c.x, 0), q.cell(c.y, 1), q.cell(c.z, 2));
#endif
}

/// Scalar reference for tests: the same quantization, interleaved one bit at a time.
inline std::uint64_t morton60_reference(const Vec3f& c, const Aabb& box,
                                        std::uint32_t bits_per_axis = morton_bits_per_axis) {
  MortonQuantizer q = MortonQuantizer::of(box, bits_per_axis);
  std::uint32_t cells[3] = {q.cell(c.x, 0), q.cell(c.y, 1), q.cell(c.z, 2)};
  std::uint64_t code = 0;
  for (int bit = int(morton_bits_per_axis) - 1; bit >= 0; --bit)
    for (int a = 0; a < 3; ++a) code = (code << 1) | ((cells[a] >> bit) & 1u);
  return code;
}

}  // namespace ooc
