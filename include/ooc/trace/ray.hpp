/// \file
/// Rays and closest hits, the records the traversal (§6) and the path tracer (§7) pass
/// between them: plain data, usable in kernels and in arrays the arena holds.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// `Hit::triangle` of a ray that hit nothing.
inline constexpr std::uint32_t no_hit = 0xFFFFFFFFu;

/// A ray: points origin + t * direction for t in [tmin, tmax]. The direction need not be
/// normalized; t is in its units.
struct Ray {
  Vec3f origin;     ///< Start point.
  float tmin;       ///< Nearest t accepted.
  Vec3f direction;  ///< Direction (any length but zero).
  float tmax;       ///< Farthest t accepted.
};

/// The closest hit of a ray.
struct Hit {
  float t;          ///< Distance along the ray, in direction units (tmax of the ray when missed).
  float u;          ///< Barycentric weight of the triangle's second corner.
  float v;          ///< Barycentric weight of its third corner.
  std::uint32_t triangle;  ///< Scene triangle id, or `no_hit`.
  Vec3f normal;     ///< Geometric normal, (c1 - c0) x (c2 - c0), not normalized; zero when missed.

  /// True when the ray hit a triangle.
  OOC_HD bool hit() const { return triangle != no_hit; }
};

/// The record of a missed ray.
OOC_HD inline Hit miss_hit(float tmax) { return Hit{tmax, 0.0f, 0.0f, no_hit, {0.0f, 0.0f, 0.0f}}; }

}  // namespace ooc
