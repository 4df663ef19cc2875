/// \file
/// Points and axis-aligned boxes in single precision: the scene's bounds, a triangle's box
/// and the boxes the Morton codes quantize against. Plain data, usable in kernels.
#pragma once

#include <cmath>

#include "ooc/config.hpp"

namespace ooc {

/// A point or vector of three floats (12 bytes, no padding), as positions are stored.
struct Vec3f {
  float x;  ///< First coordinate.
  float y;  ///< Second coordinate.
  float z;  ///< Third coordinate.

  /// Coordinate `axis` (0, 1 or 2).
  OOC_HD float operator[](int axis) const { return axis == 0 ? x : (axis == 1 ? y : z); }
};

/// Smaller of two floats; -0 counts as below +0, so for non-NaN inputs the result (to the
/// bit) does not depend on argument order, and parallel reductions are exact.
OOC_HD inline float min_f(float a, float b) { return (b < a || (b == a && std::signbit(b))) ? b : a; }
/// Larger of two floats; +0 counts as above -0 (see `min_f`).
OOC_HD inline float max_f(float a, float b) { return (a < b || (a == b && std::signbit(a))) ? b : a; }

/// An axis-aligned box; `lo > hi` on some axis means empty (see `Aabb::empty`).
struct Aabb {
  Vec3f lo;  ///< Smallest corner.
  Vec3f hi;  ///< Largest corner.

  /// The empty box: growing it by a point gives that point's box.
  OOC_HD static Aabb empty() {
    const float inf = __builtin_huge_valf();
    return Aabb{{inf, inf, inf}, {-inf, -inf, -inf}};
  }
  /// True when the box holds no point.
  OOC_HD bool is_empty() const { return lo.x > hi.x || lo.y > hi.y || lo.z > hi.z; }
  /// Grows the box to hold `p`.
  OOC_HD void grow(const Vec3f& p) {
    lo = {min_f(lo.x, p.x), min_f(lo.y, p.y), min_f(lo.z, p.z)};
    hi = {max_f(hi.x, p.x), max_f(hi.y, p.y), max_f(hi.z, p.z)};
  }
  /// Grows the box to hold `b`.
  OOC_HD void grow(const Aabb& b) {
    lo = {min_f(lo.x, b.lo.x), min_f(lo.y, b.lo.y), min_f(lo.z, b.lo.z)};
    hi = {max_f(hi.x, b.hi.x), max_f(hi.y, b.hi.y), max_f(hi.z, b.hi.z)};
  }
  /// The box centre, computed as lo/2 + hi/2 so that it cannot overflow near ±FLT_MAX.
  OOC_HD Vec3f center() const {
    return {0.5f * lo.x + 0.5f * hi.x, 0.5f * lo.y + 0.5f * hi.y, 0.5f * lo.z + 0.5f * hi.z};
  }
  /// True when `p` lies inside the closed box.
  OOC_HD bool contains(const Vec3f& p) const {
    return p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y && p.z >= lo.z && p.z <= hi.z;
  }
};

/// Equality of boxes, coordinate by coordinate.
OOC_HD inline bool operator==(const Aabb& a, const Aabb& b) {
  return a.lo.x == b.lo.x && a.lo.y == b.lo.y && a.lo.z == b.lo.z && a.hi.x == b.hi.x && a.hi.y == b.hi.y &&
         a.hi.z == b.hi.z;
}

}  // namespace ooc
