/// \file
/// The SAH cost of a hierarchy (issue 6 point 8), one formula for our trees and Embree's:
///
///   cost = sum over inner nodes of  A(node) / A(root) * inner_cost
///        + sum over leaves of       A(leaf) / A(root) * primitive_cost * primitives(leaf)
///
/// with A the surface area of the node's box, inner_cost = primitive_cost = 1 by default,
/// so the root itself contributes 1 when it is an inner node. The areas are computed in
/// double, so boxes with extents near FLT_MAX do not overflow.
///
/// A root of zero area (a segment or a point: every triangle on one line, or identical
/// degenerate triangles) cannot be a denominator. The measure then falls back to the
/// half perimeter (dx + dy + dz); if that is zero too (every box is the root's point),
/// every ratio is 1, so the cost counts inner nodes plus primitives in leaves. A flat
/// scene (one extent zero) still has a positive area and uses the area. Never NaN.
#pragma once

#include <cstdint>

#include "ooc/bvh/tree.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// Costs of the SAH formula.
struct SahCosts {
  double inner_cost = 1.0;      ///< Cost of visiting an inner node (issue 6: 1).
  double primitive_cost = 1.0;  ///< Cost of intersecting one primitive (issue 6: 1).
};

/// Surface area of `box` in double (0 for an empty box).
inline double box_area(const Aabb& box) {
  if (box.is_empty()) return 0.0;
  const double dx = double(box.hi.x) - box.lo.x, dy = double(box.hi.y) - box.lo.y, dz = double(box.hi.z) - box.lo.z;
  return 2.0 * (dx * dy + dy * dz + dz * dx);
}

/// Half perimeter of `box` in double (0 for an empty box).
inline double box_half_perimeter(const Aabb& box) {
  if (box.is_empty()) return 0.0;
  return (double(box.hi.x) - box.lo.x) + (double(box.hi.y) - box.lo.y) + (double(box.hi.z) - box.lo.z);
}

/// The SAH cost of `tree` (0 for an empty tree); see the file comment for the formula and
/// the zero-area fallback. Node order does not matter, only boxes, leaves and counts.
inline double sah_cost(const BvhTree& tree, const SahCosts& costs = {}) {
  if (tree.nodes.empty()) return 0.0;
  const Aabb& root = tree.nodes[0].box;
  double (*measure)(const Aabb&) = box_area;
  double root_measure = box_area(root);
  if (!(root_measure > 0.0)) {
    measure = box_half_perimeter;
    root_measure = box_half_perimeter(root);
  }
  const bool unit = !(root_measure > 0.0);  // a point: every ratio is 1
  double cost = 0.0;
  for (const BvhNode& node : tree.nodes) {
    const double ratio = unit ? 1.0 : measure(node.box) / root_measure;
    cost += ratio * (node.is_leaf() ? costs.primitive_cost * double(node.count) : costs.inner_cost);
  }
  return cost;
}

}  // namespace ooc
