// Helpers of the bvh tests: random sorted codes and boxes, and a second, independent
// formulation of the binary radix tree (recursive, top-down, split found by a linear scan
// and a bit loop, boxes folded over each node's whole range with std::min / std::max).
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string>
#include <random>
#include <stdexcept>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/scene.hpp>

namespace ooc_test {

/// n sorted codes drawn from [0, 2^bits) (few bits: many duplicates).
inline std::vector<std::uint64_t> random_sorted_codes(std::uint64_t n, std::uint32_t bits, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<std::uint64_t> codes(n);
  const std::uint64_t mask = bits >= 64 ? ~std::uint64_t(0) : (std::uint64_t(1) << bits) - 1;
  for (auto& c : codes) c = rng() & mask;
  std::sort(codes.begin(), codes.end());
  return codes;
}

/// n random boxes with positive coordinates in [1, 2) + a random size (no signed zeros).
inline std::vector<ooc::Aabb> random_boxes(std::uint64_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> pos(1.0f, 2.0f), size(0.0f, 0.05f);
  std::vector<ooc::Aabb> boxes(n);
  for (auto& b : boxes) {
    b.lo = {pos(rng), pos(rng), pos(rng)};
    b.hi = {b.lo.x + size(rng), b.lo.y + size(rng), b.lo.z + size(rng)};
  }
  return boxes;
}

/// The oracle: a recursive top-down radix tree written plainly.
class RecursiveRadixTree {
 public:
  RecursiveRadixTree(const std::vector<std::uint64_t>& codes, const std::vector<ooc::Aabb>& boxes, std::uint32_t leaf_size)
      : codes_(codes), boxes_(boxes), leaf_size_(leaf_size) {
    if (!codes.empty()) build(0, codes.size() - 1, ooc::bvh_no_node);
  }
  /// Pre-order nodes, as recursion emits them.
  const std::vector<ooc::BvhNode>& nodes() const { return nodes_; }

 private:
  std::uint32_t build(std::uint64_t first, std::uint64_t last, std::uint32_t parent) {
    const std::uint32_t at = std::uint32_t(nodes_.size());
    nodes_.push_back({});
    ooc::BvhNode node;
    node.first = first;
    node.count = last - first + 1;
    node.parent = parent;
    // The box: a plain fold over the whole range.
    node.box = boxes_[first];
    for (std::uint64_t i = first; i <= last; ++i) {
      node.box.lo = {std::min(node.box.lo.x, boxes_[i].lo.x), std::min(node.box.lo.y, boxes_[i].lo.y),
                     std::min(node.box.lo.z, boxes_[i].lo.z)};
      node.box.hi = {std::max(node.box.hi.x, boxes_[i].hi.x), std::max(node.box.hi.y, boxes_[i].hi.y),
                     std::max(node.box.hi.z, boxes_[i].hi.z)};
    }
    if (node.count > leaf_size_) {
      std::uint64_t split;
      if (codes_[first] == codes_[last]) {
        split = first + node.count / 2;
      } else {
        int bit = 63;
        while (((codes_[first] >> bit) & 1) == ((codes_[last] >> bit) & 1)) --bit;
        split = first;
        while (((codes_[split] >> bit) & 1) == 0) ++split;  // linear scan
      }
      node.left = build(first, split - 1, at);
      node.right = build(split, last, at);
    }
    nodes_[at] = node;
    return at;
  }

  const std::vector<std::uint64_t>& codes_;
  const std::vector<ooc::Aabb>& boxes_;
  std::uint32_t leaf_size_;
  std::vector<ooc::BvhNode> nodes_;
};

/// Counts of node-by-node differences between `tree` and the oracle's nodes (topology
/// and ranges exactly, boxes with float ==).
inline std::uint64_t differences(const ooc::BvhTree& tree, const std::vector<ooc::BvhNode>& oracle) {
  if (tree.nodes.size() != oracle.size()) return 1 + (tree.nodes.size() > oracle.size() ? tree.nodes.size() : oracle.size());
  std::uint64_t diff = 0;
  for (std::size_t i = 0; i < oracle.size(); ++i) {
    const ooc::BvhNode& a = tree.nodes[i];
    const ooc::BvhNode& b = oracle[i];
    diff += (a.first == b.first && a.count == b.count && a.left == b.left && a.right == b.right && a.parent == b.parent &&
             a.box == b.box)
                ? 0
                : 1;
  }
  return diff;
}

/// Depth of the deepest leaf (the root at depth 0).
inline std::uint64_t tree_depth(const ooc::BvhTree& tree) {
  std::vector<std::uint64_t> depth(tree.nodes.size(), 0);
  std::uint64_t deepest = 0;
  for (std::size_t i = 0; i < tree.nodes.size(); ++i) {
    const ooc::BvhNode& node = tree.nodes[i];
    if (node.parent != ooc::bvh_no_node) depth[i] = depth[node.parent] + 1;
    deepest = std::max(deepest, depth[i]);
  }
  return deepest;
}

/// Empty when the layout `h` equals `e` word for word; else the first difference.
inline std::string layout_difference(const ooc::Hlbvh& h, const ooc::Hlbvh& e) {
  if (h.primitive_count != e.primitive_count) return "primitive count";
  if (h.triangle_ids != e.triangle_ids) return "triangle ids";
  if (h.top_links.size() != e.top_links.size())
    return "top nodes " + std::to_string(h.top_links.size()) + " vs " + std::to_string(e.top_links.size());
  for (std::size_t i = 0; i < h.top_links.size(); ++i) {
    if (h.top_links[i].index != e.top_links[i].index || h.top_links[i].count != e.top_links[i].count)
      return "top link " + std::to_string(i);
    if (std::memcmp(&h.top_boxes[i], &e.top_boxes[i], sizeof(ooc::Aabb)) != 0) return "top box " + std::to_string(i);
  }
  if (h.treelets.size() != e.treelets.size()) return "treelet count";
  for (std::size_t k = 0; k < h.treelets.size(); ++k) {
    const ooc::TreeletSegment &a = h.treelets[k], &b = e.treelets[k];
    if (a.offset != b.offset || a.first_primitive != b.first_primitive || a.node_count != b.node_count ||
        a.triangle_count != b.triangle_count || a.vertex_count != b.vertex_count)
      return "treelet " + std::to_string(k) + " record (nodes " + std::to_string(a.node_count) + " vs " +
             std::to_string(b.node_count) + ", vertices " + std::to_string(a.vertex_count) + " vs " +
             std::to_string(b.vertex_count) + ")";
  }
  if (h.segments.size() != e.segments.size()) return "segment words";
  for (std::size_t w = 0; w < h.segments.size(); ++w)
    if (h.segments[w] != e.segments[w]) return "segment word " + std::to_string(w);
  return "";
}

/// "" when `h` is valid over `scene`'s triangles in its own order (`triangle_ids`): the
/// validator with tight boxes and leaves of at most `leaf` triangles, and the ids a
/// permutation of the scene's triangles; else what is wrong.
inline std::string hlbvh_invalidity(const ooc::Hlbvh& h, const ooc::Scene& scene, std::uint32_t leaf) {
  const ooc::TriangleView view = scene.view();
  ooc::ValidateOptions options;
  options.leaf_size = leaf;
  options.tight_boxes = true;
  const ooc::BvhValidation report = ooc::validate_tree(
      ooc::hlbvh_canonical_tree(h), [&](std::uint64_t i) { return view.triangle_bounds(h.triangle_ids[i]); }, options);
  if (!report.ok()) return report.summary();
  if (h.triangle_ids.size() != scene.triangle_count()) return "triangle ids: not one a triangle";
  std::vector<std::uint8_t> seen(scene.triangle_count(), 0);
  for (std::uint32_t id : h.triangle_ids) {
    if (id >= seen.size() || seen[id] != 0) return "triangle ids: not a permutation";
    seen[id] = 1;
  }
  return "";
}

/// The least arena bytes, within `tolerance`, in (lo, hi] for which `builds(bytes)`
/// returns without throwing std::runtime_error (every "arena too small" error is one);
/// `hi` must build. By bisection.
template <class Builds>
std::uint64_t least_arena_bytes(Builds&& builds, std::uint64_t lo, std::uint64_t hi, std::uint64_t tolerance) {
  while (hi - lo > tolerance) {
    const std::uint64_t mid = lo + (hi - lo) / 2;
    try {
      builds(mid);
      hi = mid;
    } catch (const std::runtime_error&) {
      lo = mid;
    }
  }
  return hi;
}

}  // namespace ooc_test
