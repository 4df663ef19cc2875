/// \file
/// Triangulation of one planar polygon (an OBJ face with more than three corners) by ear
/// clipping, so that concave polygons come out right; convex ones take the fan from the
/// first corner (the same triangles as tinyobjloader's "simple" method). Always n - 2
/// triangles, also for degenerate or self-intersecting input (the rest becomes a fan).
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "ooc/scene/aabb.hpp"

namespace ooc {

/// Reusable buffers of `triangulate_polygon`, so a file of many polygons allocates once.
struct TriangulateScratch {
  std::vector<double> u, v;                 ///< Corners projected onto the polygon's plane.
  std::vector<std::uint32_t> prev, next;    ///< The remaining corners as a circular list.
  std::vector<std::uint8_t> reflex;         ///< Corner is reflex (or collinear): may block an ear.
  std::vector<std::uint32_t> reflex_list;   ///< Corners that were reflex when scanned.
};

namespace detail {
inline double cross2(double ax, double ay, double bx, double by, double cx, double cy) {
  return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
}
}  // namespace detail

/// Appends 3 * (n - 2) corner numbers (0..n-1) of the triangles of polygon `corners[0..n)`
/// to `out`. Returns true when ear clipping (or the convex fan) succeeded, false when the
/// polygon was degenerate or not simple and part of it was fanned.
inline bool triangulate_polygon(const Vec3f* corners, std::uint32_t n, std::vector<std::uint32_t>& out,
                                TriangulateScratch& s) {
  if (n < 3) return true;
  if (n == 3) {
    out.insert(out.end(), {0u, 1u, 2u});
    return true;
  }
  // Project onto the plane of the largest component of the Newell normal.
  double nx = 0, ny = 0, nz = 0;
  for (std::uint32_t i = 0; i < n; ++i) {
    const Vec3f& a = corners[i];
    const Vec3f& b = corners[(i + 1) % n];
    nx += (double(a.y) - b.y) * (double(a.z) + b.z);
    ny += (double(a.z) - b.z) * (double(a.x) + b.x);
    nz += (double(a.x) - b.x) * (double(a.y) + b.y);
  }
  int drop = (std::fabs(nx) >= std::fabs(ny) && std::fabs(nx) >= std::fabs(nz)) ? 0 : (std::fabs(ny) >= std::fabs(nz) ? 1 : 2);
  double sign = drop == 0 ? nx : (drop == 1 ? ny : nz);
  s.u.resize(n);
  s.v.resize(n);
  for (std::uint32_t i = 0; i < n; ++i) {
    // (u, v) = the two kept axes in cyclic order, so the kept normal component is positive
    // for a counter-clockwise polygon.
    const Vec3f& p = corners[i];
    s.u[i] = drop == 0 ? p.y : (drop == 1 ? p.z : p.x);
    s.v[i] = drop == 0 ? p.z : (drop == 1 ? p.x : p.y);
  }
  auto fan = [&](std::uint32_t first) {
    // Fans the remaining list from `first`.
    std::uint32_t a = s.next[first];
    while (s.next[a] != first) {
      out.insert(out.end(), {first, a, s.next[a]});
      a = s.next[a];
    }
  };
  s.prev.resize(n);
  s.next.resize(n);
  for (std::uint32_t i = 0; i < n; ++i) {
    s.prev[i] = (i + n - 1) % n;
    s.next[i] = (i + 1) % n;
  }
  if (sign == 0.0 || !std::isfinite(sign)) {  // zero area: any triangles are degenerate, keep them
    fan(0);
    return false;
  }
  const double orient = sign > 0 ? 1.0 : -1.0;
  auto turn = [&](std::uint32_t i) {
    return orient * detail::cross2(s.u[s.prev[i]], s.v[s.prev[i]], s.u[i], s.v[i], s.u[s.next[i]], s.v[s.next[i]]);
  };
  // Convex (no reflex corner): the fan from corner 0.
  s.reflex.assign(n, 0);
  s.reflex_list.clear();
  for (std::uint32_t i = 0; i < n; ++i)
    if (turn(i) <= 0) {
      s.reflex[i] = 1;
      s.reflex_list.push_back(i);
    }
  if (s.reflex_list.empty()) {
    fan(0);
    return true;
  }
  // Ear clipping: corner i is an ear when it turns the polygon's way and no reflex corner
  // lies in (or on) the triangle prev-i-next.
  auto is_ear = [&](std::uint32_t i) {
    if (s.reflex[i]) return false;
    std::uint32_t a = s.prev[i], c = s.next[i];
    for (std::uint32_t r : s.reflex_list) {
      if (!s.reflex[r] || r == a || r == i || r == c) continue;
      double pu = s.u[r], pv = s.v[r];
      if ((pu == s.u[a] && pv == s.v[a]) || (pu == s.u[c] && pv == s.v[c])) continue;
      if (orient * detail::cross2(s.u[a], s.v[a], s.u[i], s.v[i], pu, pv) >= 0 &&
          orient * detail::cross2(s.u[i], s.v[i], s.u[c], s.v[c], pu, pv) >= 0 &&
          orient * detail::cross2(s.u[c], s.v[c], s.u[a], s.v[a], pu, pv) >= 0)
        return false;
    }
    return true;
  };
  std::uint32_t remaining = n;
  std::uint32_t i = 0;
  std::uint32_t misses = 0;
  while (remaining > 3) {
    if (is_ear(i)) {
      std::uint32_t a = s.prev[i], c = s.next[i];
      out.insert(out.end(), {a, i, c});
      s.next[a] = c;
      s.prev[c] = a;
      s.reflex[i] = 0;
      --remaining;
      // Clipping can only turn a neighbour from reflex to convex.
      if (s.reflex[a] && turn(a) > 0) s.reflex[a] = 0;
      if (s.reflex[c] && turn(c) > 0) s.reflex[c] = 0;
      i = a;
      misses = 0;
    } else {
      i = s.next[i];
      if (++misses > remaining) {  // no ear left: not a simple polygon
        fan(i);
        return false;
      }
    }
  }
  out.insert(out.end(), {s.prev[i], i, s.next[i]});
  return true;
}

}  // namespace ooc
