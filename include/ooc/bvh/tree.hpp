/// \file
/// The canonical form of a binary hierarchy over primitives in sorted (Morton) order, the
/// one form every builder produces or converts to, so that two trees compare exactly
/// (DESIGN.md "One tree"): a node covers the sorted primitives [first, first + count), an
/// inner node has exactly two children whose ranges split its own (left child first), a
/// leaf has none. Nodes are stored in depth-first pre-order, left child first, so the
/// root is node 0 and an inner node's left child is the next node: equal trees give equal
/// node arrays, and `tree_checksum` gives them equal hashes.
#pragma once

#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// Link value of a missing child or of the root's parent.
inline constexpr std::uint32_t bvh_no_node = 0xFFFFFFFFu;

/// One node of the canonical tree (56 bytes; a host-side form for comparison, validation
/// and costing, not the 32-byte layout the tracer pages).
struct BvhNode {
  Aabb box = Aabb::empty();         ///< Encloses every primitive of the range.
  std::uint64_t first = 0;          ///< First sorted primitive the node covers.
  std::uint64_t count = 0;          ///< Primitives it covers, at least 1.
  std::uint32_t left = bvh_no_node;    ///< Left child (covers the lower part), or `bvh_no_node` for a leaf.
  std::uint32_t right = bvh_no_node;   ///< Right child, or `bvh_no_node` for a leaf.
  std::uint32_t parent = bvh_no_node;  ///< Parent, or `bvh_no_node` for the root.

  /// True when the node has no children.
  bool is_leaf() const { return left == bvh_no_node; }
};

/// A hierarchy in canonical form: `nodes[0]` is the root (none when there are no
/// primitives), nodes in depth-first pre-order, left child first.
struct BvhTree {
  std::vector<BvhNode> nodes;        ///< Pre-order nodes.
  std::uint64_t primitive_count = 0;  ///< Primitives covered by the root.
  std::uint32_t leaf_size = 1;        ///< Largest leaf the builder was allowed to make.

  /// Number of leaves.
  std::uint64_t leaf_count() const {
    std::uint64_t leaves = 0;
    for (const BvhNode& node : nodes) leaves += node.is_leaf() ? 1 : 0;
    return leaves;
  }
};

/// Most nodes a binary tree over `n` primitives can have (2n - 1, every leaf holding one).
inline std::uint64_t bvh_max_nodes(std::uint64_t n) { return n == 0 ? 0 : 2 * n - 1; }

/// Largest primitive count a canonical tree holds: its node indices are 32-bit.
inline constexpr std::uint64_t bvh_max_primitives = (std::uint64_t(bvh_no_node) + 1) / 2;

/// Node-for-node equality: topology, ranges and box bits (so -0 and +0 differ, as they
/// do in `tree_checksum`).
inline bool same_tree(const BvhTree& a, const BvhTree& b) {
  if (a.primitive_count != b.primitive_count || a.nodes.size() != b.nodes.size()) return false;
  for (std::size_t i = 0; i < a.nodes.size(); ++i) {
    const BvhNode& x = a.nodes[i];
    const BvhNode& y = b.nodes[i];
    if (x.first != y.first || x.count != y.count || x.left != y.left || x.right != y.right || x.parent != y.parent ||
        std::memcmp(&x.box, &y.box, sizeof(Aabb)) != 0)
      return false;
  }
  return true;
}

namespace detail {
// The splitmix64 finalizer: every input bit reaches every output bit.
inline std::uint64_t bvh_mix64(std::uint64_t x) {
  x ^= x >> 30;
  x *= 0xBF58476D1CE4E5B9ull;
  x ^= x >> 27;
  x *= 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
inline std::uint64_t float_pair_bits(float a, float b) {
  std::uint32_t ua, ub;
  std::memcpy(&ua, &a, 4);
  std::memcpy(&ub, &b, 4);
  return (std::uint64_t(ua) << 32) | ub;
}
}  // namespace detail

/// A 64-bit hash of the canonical tree: the primitive and node counts, then per node in
/// pre-order its range (first, count), its two child links and the bits of its box's six
/// floats, folded as h = mix(h ^ word) * 3 with the splitmix64 finalizer. Equal trees give
/// equal hashes whatever built them; any changed bit (a box's, a range's, a link's)
/// changes it with overwhelming probability. The parent links are implied by the child
/// links and not hashed; the leaf size is not hashed (two builds that made the same
/// leaves made the same tree).
inline std::uint64_t tree_checksum(const BvhTree& tree) {
  std::uint64_t h = 0x6F6F632D62766831ull;  // "ooc-bvh1"
  auto fold = [&h](std::uint64_t word) { h = detail::bvh_mix64(h ^ word) * 3u; };
  fold(tree.primitive_count);
  fold(tree.nodes.size());
  for (const BvhNode& node : tree.nodes) {
    fold(node.first);
    fold(node.count);
    fold((std::uint64_t(node.left) << 32) | node.right);
    fold(detail::float_pair_bits(node.box.lo.x, node.box.lo.y));
    fold(detail::float_pair_bits(node.box.lo.z, node.box.hi.x));
    fold(detail::float_pair_bits(node.box.hi.y, node.box.hi.z));
  }
  return detail::bvh_mix64(h);
}

/// Recomputes every box bottom-up: a leaf's box grows over its primitives' boxes
/// (`box_of(sorted position)`, in order), an inner node's over its two children's. Min
/// and max are exact (`min_f` / `max_f` order signed zeros), so the bits do not depend on
/// the order of the unions: this equals the box grown over the node's whole range, and
/// any refit (bottom-up, per treelet, on a device) gives the same bits. Pre-order puts
/// children after their parent, so one backward pass suffices.
template <class BoxOf>
void refit_tree_boxes(BvhTree& tree, BoxOf&& box_of) {
  for (std::size_t i = tree.nodes.size(); i-- > 0;) {
    BvhNode& node = tree.nodes[i];
    Aabb box = Aabb::empty();
    if (node.is_leaf()) {
      for (std::uint64_t p = node.first; p < node.first + node.count; ++p) box.grow(Aabb(box_of(p)));
    } else {
      OOC_ASSERT(node.left > i && node.right > i && node.right < tree.nodes.size());
      box.grow(tree.nodes[node.left].box);
      box.grow(tree.nodes[node.right].box);
    }
    node.box = box;
  }
}

/// Rewrites a binary tree stored in any order (BFS order, treelets apart from top nodes,
/// nodes gathered from an external builder) into canonical form: depth-first pre-order
/// from `root`, left child first, parents recomputed. Only `box`, `first`, `count`, `left`
/// and `right` of the input are read; a node is a leaf when `left` is `bvh_no_node`. With
/// `ranges_from_leaves`, only the leaves' ranges are read and each inner node's range is
/// derived from its children's (first of the left, sum of the counts), for layouts that
/// store ranges in leaves only. Throws std::invalid_argument on links out of range, a node
/// with one child, a node reached twice (a cycle or a shared child), or input nodes the
/// root does not reach (pass exactly the tree's nodes) — run the validator on the result
/// to check ranges and boxes.
inline BvhTree canonicalize_tree(const BvhNode* nodes, std::uint64_t node_count, std::uint32_t root,
                                 std::uint64_t primitive_count, std::uint32_t leaf_size,
                                 bool ranges_from_leaves = false) {
  BvhTree out;
  out.primitive_count = primitive_count;
  out.leaf_size = leaf_size;
  if (node_count == 0) return out;
  if (node_count > bvh_no_node) throw std::invalid_argument("ooc: canonicalize_tree: too many nodes for 32-bit links");
  if (root >= node_count) throw std::invalid_argument("ooc: canonicalize_tree: root out of range");
  out.nodes.reserve(node_count);
  std::vector<std::uint8_t> seen(node_count, 0);
  // Explicit stack of (input node, output parent, is right child): right pushed before
  // left so that the left subtree is emitted first.
  struct Item {
    std::uint32_t in;
    std::uint32_t parent;
    bool right;
  };
  std::vector<Item> stack{{root, bvh_no_node, false}};
  while (!stack.empty()) {
    const Item item = stack.back();
    stack.pop_back();
    if (seen[item.in]) throw std::invalid_argument("ooc: canonicalize_tree: node " + std::to_string(item.in) + " is reached twice");
    seen[item.in] = 1;
    const BvhNode& src = nodes[item.in];
    const std::uint32_t at = std::uint32_t(out.nodes.size());
    BvhNode node;
    node.box = src.box;
    node.first = src.first;
    node.count = src.count;
    node.parent = item.parent;
    out.nodes.push_back(node);
    if (item.parent != bvh_no_node) (item.right ? out.nodes[item.parent].right : out.nodes[item.parent].left) = at;
    const bool has_left = src.left != bvh_no_node, has_right = src.right != bvh_no_node;
    if (has_left != has_right)
      throw std::invalid_argument("ooc: canonicalize_tree: node " + std::to_string(item.in) + " has one child");
    if (has_left) {
      if (src.left >= node_count || src.right >= node_count)
        throw std::invalid_argument("ooc: canonicalize_tree: node " + std::to_string(item.in) + " links out of range");
      stack.push_back({src.right, at, true});
      stack.push_back({src.left, at, false});
    }
  }
  if (out.nodes.size() != node_count)
    throw std::invalid_argument("ooc: canonicalize_tree: " + std::to_string(node_count - out.nodes.size()) + " of " +
                                std::to_string(node_count) + " nodes are not reachable from the root");
  if (ranges_from_leaves) {
    // Children follow their parent in pre-order: one backward pass.
    for (std::size_t i = out.nodes.size(); i-- > 0;) {
      BvhNode& node = out.nodes[i];
      if (node.is_leaf()) continue;
      node.first = out.nodes[node.left].first;
      node.count = out.nodes[node.left].count + out.nodes[node.right].count;
    }
  }
  return out;
}

/// `canonicalize_tree` over a vector of nodes.
inline BvhTree canonicalize_tree(const std::vector<BvhNode>& nodes, std::uint32_t root, std::uint64_t primitive_count,
                                 std::uint32_t leaf_size, bool ranges_from_leaves = false) {
  return canonicalize_tree(nodes.data(), nodes.size(), root, primitive_count, leaf_size, ranges_from_leaves);
}

}  // namespace ooc
