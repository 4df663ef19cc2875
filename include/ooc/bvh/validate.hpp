/// \file
/// The validator of a canonical tree (DESIGN.md "How we know it is right"): it checks
/// everything a correct hierarchy must satisfy, independently of how it was built, and
/// reports the first failures in words.
///
/// Checks (docs/BVH.md):
/// 1. shape: no nodes for no primitives, else the root is node 0, covers [0, n) and has no
///    parent; for leaf size 1, exactly 2n - 1 nodes;
/// 2. links: every inner node has two children in range, each child's parent link names
///    it back, every node is reached exactly once from the root (no cycle, no orphan, no
///    shared child);
/// 3. canonical order (optional): nodes in depth-first pre-order, left child first;
/// 4. ranges: a node covers at least one primitive, its children's ranges partition its
///    range (left first), a leaf holds at most `leaf_size` primitives;
/// 5. coverage: every primitive lies in exactly one leaf (counted per primitive, not
///    inferred from the ranges);
/// 6. boxes: no NaN; each inner box encloses its children's boxes, each leaf box encloses
///    its primitives' boxes; optionally tight (equal, to the bit, to the union).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <sstream>
#include <string>
#include <vector>

#include "ooc/bvh/tree.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// What the validator checks beyond the always-on checks.
struct ValidateOptions {
  std::uint32_t leaf_size = 1;     ///< Largest leaf allowed (1 also requires 2n - 1 nodes).
  bool canonical_order = true;     ///< Require depth-first pre-order, left child first.
  bool tight_boxes = false;        ///< Require each box to equal (to the bit) the union it encloses.
  std::uint32_t max_messages = 8;  ///< Failures described in words; later ones are only counted.
};

/// The validator's verdict.
struct BvhValidation {
  std::uint64_t failures = 0;         ///< Failed checks, all counted.
  std::vector<std::string> messages;  ///< The first failures, in words.

  /// True when every check passed.
  bool ok() const { return failures == 0; }
  /// One text: "valid", or the failure count and the messages, one a line.
  std::string summary() const {
    if (ok()) return "valid";
    std::string s = std::to_string(failures) + " failure(s):";
    for (const std::string& m : messages) s += "\n  " + m;
    if (failures > messages.size()) s += "\n  ...";
    return s;
  }
};

namespace detail {

inline bool box_has_nan(const Aabb& b) {
  return std::isnan(b.lo.x) || std::isnan(b.lo.y) || std::isnan(b.lo.z) || std::isnan(b.hi.x) || std::isnan(b.hi.y) ||
         std::isnan(b.hi.z);
}
// True when `outer` encloses `inner` (an empty inner box is enclosed by anything).
inline bool box_encloses(const Aabb& outer, const Aabb& inner) {
  if (inner.is_empty()) return true;
  return outer.lo.x <= inner.lo.x && outer.lo.y <= inner.lo.y && outer.lo.z <= inner.lo.z && outer.hi.x >= inner.hi.x &&
         outer.hi.y >= inner.hi.y && outer.hi.z >= inner.hi.z;
}
inline std::string box_text(const Aabb& b) {
  std::ostringstream s;
  s.precision(9);
  s << "[(" << b.lo.x << ", " << b.lo.y << ", " << b.lo.z << ") - (" << b.hi.x << ", " << b.hi.y << ", " << b.hi.z
    << ")]";
  return s.str();
}

}  // namespace detail

/// Validates `tree` against the boxes of its primitives: `box_of(i)` returns the box of the
/// primitive at sorted position i (i < tree.primitive_count). Serial; O(nodes + primitives).
template <class BoxOf>
BvhValidation validate_tree(const BvhTree& tree, const BoxOf& box_of, const ValidateOptions& options = {}) {
  BvhValidation report;
  auto fail = [&](const std::string& message) {
    if (report.messages.size() < options.max_messages) report.messages.push_back(message);
    ++report.failures;
  };
  const std::uint64_t n = tree.primitive_count;
  const std::vector<BvhNode>& nodes = tree.nodes;
  const std::uint64_t m = nodes.size();
  const std::string node_word = "node ";

  // 1. Shape.
  if (n == 0) {
    if (m != 0) fail("a tree over no primitives has " + std::to_string(m) + " nodes (expected none)");
    return report;
  }
  if (m == 0) {
    fail("no nodes for " + std::to_string(n) + " primitives");
    return report;
  }
  if (m > bvh_no_node) {
    fail(std::to_string(m) + " nodes do not fit 32-bit links");
    return report;
  }
  if (options.leaf_size == 1 && m != 2 * n - 1)
    fail(std::to_string(m) + " nodes for " + std::to_string(n) + " primitives with leaf size 1 (expected 2n - 1 = " +
         std::to_string(2 * n - 1) + ")");
  if (m > bvh_max_nodes(n)) fail(std::to_string(m) + " nodes exceed 2n - 1 = " + std::to_string(bvh_max_nodes(n)));
  const BvhNode& root = nodes[0];
  if (root.first != 0 || root.count != n)
    fail("the root covers [" + std::to_string(root.first) + ", " + std::to_string(root.first + root.count) +
         ") instead of [0, " + std::to_string(n) + ")");
  if (root.parent != bvh_no_node) fail("the root has parent " + std::to_string(root.parent));

  // 2-4. Walk from the root in pre-order (right pushed first): links, ranges, order.
  std::vector<std::uint8_t> reached(m, 0);
  std::vector<std::uint32_t> stack{0};
  std::uint64_t visit = 0;
  bool order_reported = false;
  std::vector<std::uint32_t> hits(n, 0);  // 5. leaves holding each primitive
  while (!stack.empty()) {
    const std::uint32_t i = stack.back();
    stack.pop_back();
    if (reached[i]) {
      fail(node_word + std::to_string(i) + " is reached twice from the root (a cycle or a shared child)");
      continue;
    }
    reached[i] = 1;
    if (options.canonical_order && i != visit && !order_reported) {
      // Reported once: after one node out of place, every later one is.
      fail(node_word + std::to_string(i) + " is visited at pre-order position " + std::to_string(visit) +
           " (not in canonical order)");
      order_reported = true;
    }
    ++visit;
    const BvhNode& node = nodes[i];
    const std::string name = node_word + std::to_string(i);
    if (detail::box_has_nan(node.box)) fail(name + ": NaN in its box");
    if (node.count == 0) fail(name + ": covers no primitive");
    if (node.first > n || node.count > n - node.first) {
      fail(name + ": range [" + std::to_string(node.first) + ", +" + std::to_string(node.count) + ") exceeds the " +
           std::to_string(n) + " primitives");
      continue;
    }
    const bool has_left = node.left != bvh_no_node, has_right = node.right != bvh_no_node;
    if (!has_left && !has_right) {
      // A leaf: its size, its primitives' coverage and boxes.
      if (node.count > options.leaf_size)
        fail(name + ": leaf of " + std::to_string(node.count) + " primitives exceeds leaf size " +
             std::to_string(options.leaf_size));
      Aabb uni = Aabb::empty();
      for (std::uint64_t p = node.first; p < node.first + node.count; ++p) {
        ++hits[p];
        const Aabb b = box_of(p);
        uni.grow(b);
        if (!detail::box_encloses(node.box, b))
          fail(name + ": leaf box " + detail::box_text(node.box) + " does not enclose primitive " + std::to_string(p) +
               "'s box " + detail::box_text(b));
      }
      if (options.tight_boxes && std::memcmp(&uni, &node.box, sizeof(Aabb)) != 0)
        fail(name + ": leaf box " + detail::box_text(node.box) + " is not the union " + detail::box_text(uni) +
             " of its primitives");
      continue;
    }
    if (has_left != has_right) {
      fail(name + ": has one child (inner nodes have two)");
      continue;
    }
    if (node.left >= m || node.right >= m) {
      fail(name + ": child link out of range (" + std::to_string(node.left) + ", " + std::to_string(node.right) + ")");
      continue;
    }
    if (node.left == node.right) {
      fail(name + ": both children are node " + std::to_string(node.left));
      stack.push_back(node.left);  // walk it once, so that only the lost subtree is orphaned
      continue;
    }
    const BvhNode& l = nodes[node.left];
    const BvhNode& r = nodes[node.right];
    if (l.parent != i) fail(name + ": its left child " + std::to_string(node.left) + " names parent " + std::to_string(l.parent));
    if (r.parent != i) fail(name + ": its right child " + std::to_string(node.right) + " names parent " + std::to_string(r.parent));
    if (l.first != node.first || r.first != l.first + l.count || l.count + r.count != node.count)
      fail(name + ": children [" + std::to_string(l.first) + ", +" + std::to_string(l.count) + ") and [" +
           std::to_string(r.first) + ", +" + std::to_string(r.count) + ") do not partition its range [" +
           std::to_string(node.first) + ", +" + std::to_string(node.count) + ")");
    if (!detail::box_encloses(node.box, l.box))
      fail(name + ": box " + detail::box_text(node.box) + " does not enclose its left child's " + detail::box_text(l.box));
    if (!detail::box_encloses(node.box, r.box))
      fail(name + ": box " + detail::box_text(node.box) + " does not enclose its right child's " + detail::box_text(r.box));
    if (options.tight_boxes) {
      Aabb uni = l.box;
      uni.grow(r.box);
      if (std::memcmp(&uni, &node.box, sizeof(Aabb)) != 0)
        fail(name + ": box " + detail::box_text(node.box) + " is not the union " + detail::box_text(uni) +
             " of its children's");
    }
    stack.push_back(node.right);
    stack.push_back(node.left);
  }

  // Orphans (nodes the walk never reached) and coverage, primitive by primitive: each
  // counted as a failure, the first of each kind described with the total.
  auto count_and_name = [&](std::uint64_t bad, const std::string& first_text, const std::string& all_text) {
    if (bad == 0) return;
    fail(first_text + (bad > 1 ? " (" + std::to_string(bad) + all_text + ")" : std::string()));
    report.failures += bad - 1;
  };
  std::uint64_t orphans = 0, first_orphan = 0;
  for (std::uint64_t i = 0; i < m; ++i)
    if (!reached[i] && orphans++ == 0) first_orphan = i;
  count_and_name(orphans, node_word + std::to_string(first_orphan) + " is not reachable from the root",
                 " nodes are not");
  std::uint64_t missing = 0, first_missing = 0, repeated = 0, first_repeated = 0;
  for (std::uint64_t p = 0; p < n; ++p) {
    if (hits[p] == 0 && missing++ == 0) first_missing = p;
    if (hits[p] > 1 && repeated++ == 0) first_repeated = p;
  }
  count_and_name(missing, "primitive " + std::to_string(first_missing) + " is in no leaf", " primitives are in none");
  if (repeated > 0)
    count_and_name(repeated,
                   "primitive " + std::to_string(first_repeated) + " is in " + std::to_string(hits[first_repeated]) +
                       " leaves",
                   " primitives are in more than one");
  return report;
}

/// Validates `tree` against the boxes of its primitives in sorted order.
inline BvhValidation validate_tree(const BvhTree& tree, const std::vector<Aabb>& sorted_boxes,
                                   const ValidateOptions& options = {}) {
  if (sorted_boxes.size() != tree.primitive_count) {
    BvhValidation report;
    report.failures = 1;
    report.messages.push_back("the tree covers " + std::to_string(tree.primitive_count) + " primitives but " +
                              std::to_string(sorted_boxes.size()) + " boxes were given");
    return report;
  }
  const Aabb* boxes = sorted_boxes.data();
  return validate_tree(tree, [boxes](std::uint64_t i) { return boxes[i]; }, options);
}

}  // namespace ooc
