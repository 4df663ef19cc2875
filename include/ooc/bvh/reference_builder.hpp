/// \file
/// The in-core reference builder: a plain, serial binary radix tree over sorted Morton
/// codes, the oracle the out-of-core builder must equal node for node (DESIGN.md "One
/// tree"), and the paper's single-threaded CPU baseline (Table 2), which builds with
/// binary search as Garanzha et al. [GPM11].
///
/// The split rule (docs/BVH.md), for a node over the sorted primitives [first, first + count)
/// with count > leaf_size:
/// - when codes[first] != codes[last] (last = first + count - 1), the split level is the
///   highest bit where they differ; the split s is the first index in (first, last] whose
///   code has that bit set, found by binary search (the codes share every higher bit, so
///   those with the bit clear come first) [PL10, LGS*09, Kar12];
/// - when every code of the range is equal (codes[first] == codes[last]), the range is
///   split by count at its middle, s = first + count / 2 (rounded down: the left child
///   gets floor(count/2) primitives, the right one the rest), as Embree's Morton builder
///   does, instead of one primitive at a time.
/// The left child covers [first, s), the right one [s, first + count). A node with
/// count <= leaf_size is a leaf. Boxes come from a bottom-up refit over the primitives'
/// boxes (`refit_tree_boxes`).
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "ooc/bvh/tree.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/scene/morton.hpp"
#include "ooc/scene/scene.hpp"
#include "ooc/scene/setup_kernels.hpp"

namespace ooc {

/// How the reference builder builds.
struct ReferenceBuildConfig {
  /// Most primitives in a leaf. 1 by default: the paper's node counts (2N - 1, Table 1)
  /// imply one triangle a leaf (§5.2.3, issue 6 point 6).
  std::uint32_t leaf_size = 1;
};

/// The split of the sorted range [first, first + count) of `codes` (count >= 2) by the
/// rule above: the index s with first < s < first + count where the right child starts.
inline std::uint64_t radix_tree_split(const std::uint64_t* codes, std::uint64_t first, std::uint64_t count) {
  const std::uint64_t last = first + count - 1;
  const std::uint64_t a = codes[first], b = codes[last];
  if (a == b) return first + count / 2;  // duplicate codes: split by count at the middle
  const std::uint64_t bit = std::uint64_t(1) << (63 - __builtin_clzll(a ^ b));
  // codes[first] has the bit clear and codes[last] has it set: find the first set one.
  std::uint64_t lo = first + 1, hi = last;
  while (lo < hi) {
    const std::uint64_t mid = lo + (hi - lo) / 2;
    if (codes[mid] & bit)
      hi = mid;
    else
      lo = mid + 1;
  }
  return lo;
}

/// Builds the reference tree into `tree`, reusing its storage (the timing-friendly entry
/// point: no allocation once `tree` has held a tree this large). `codes` are the n sorted
/// Morton codes; `box_of(i)` returns the box of the i-th primitive in sorted order.
/// Iterative (an explicit stack), serial, deterministic. Throws std::invalid_argument when
/// the codes are not sorted, leaf_size is 0, or n exceeds `bvh_max_primitives`.
template <class BoxOf>
void build_reference_tree_into(BvhTree& tree, const std::uint64_t* codes, std::uint64_t n, BoxOf&& box_of,
                               const ReferenceBuildConfig& config = {}) {
  if (config.leaf_size == 0) throw std::invalid_argument("ooc: reference builder: leaf_size must be at least 1");
  if (n > bvh_max_primitives)
    throw std::invalid_argument("ooc: reference builder: " + std::to_string(n) + " primitives exceed the canonical tree's " +
                                std::to_string(bvh_max_primitives));
  for (std::uint64_t i = 1; i < n; ++i)
    if (codes[i] < codes[i - 1])
      throw std::invalid_argument("ooc: reference builder: codes are not sorted at index " + std::to_string(i));
  tree.nodes.clear();
  tree.primitive_count = n;
  tree.leaf_size = config.leaf_size;
  if (n == 0) return;
  tree.nodes.reserve(bvh_max_nodes(n));

  // Emit nodes in pre-order: pop a range, append it, push its right then its left half.
  struct Item {
    std::uint64_t first;
    std::uint64_t count;
    std::uint32_t parent;
    bool right;
  };
  std::vector<Item> stack;
  stack.reserve(256);  // depth <= 64 bit levels + log2(n) count halvings
  stack.push_back({0, n, bvh_no_node, false});
  while (!stack.empty()) {
    const Item item = stack.back();
    stack.pop_back();
    const std::uint32_t at = std::uint32_t(tree.nodes.size());
    BvhNode node;
    node.first = item.first;
    node.count = item.count;
    node.parent = item.parent;
    tree.nodes.push_back(node);
    if (item.parent != bvh_no_node) {
      BvhNode& parent = tree.nodes[item.parent];
      (item.right ? parent.right : parent.left) = at;
    }
    if (item.count <= config.leaf_size) continue;
    const std::uint64_t split = radix_tree_split(codes, item.first, item.count);
    stack.push_back({split, item.first + item.count - split, at, true});
    stack.push_back({item.first, split - item.first, at, false});
  }

  // Boxes bottom-up.
  refit_tree_boxes(tree, box_of);
}

/// Builds and returns the reference tree (see `build_reference_tree_into`).
template <class BoxOf>
BvhTree build_reference_tree(const std::uint64_t* codes, std::uint64_t n, BoxOf&& box_of,
                             const ReferenceBuildConfig& config = {}) {
  BvhTree tree;
  build_reference_tree_into(tree, codes, n, box_of, config);
  return tree;
}

/// Builds the reference tree over sorted `codes` and the boxes of the primitives in the
/// same sorted order.
inline BvhTree build_reference_tree(const std::vector<std::uint64_t>& codes, const std::vector<Aabb>& sorted_boxes,
                                    const ReferenceBuildConfig& config = {}) {
  if (codes.size() != sorted_boxes.size())
    throw std::invalid_argument("ooc: reference builder: as many boxes as codes are needed");
  const Aabb* boxes = sorted_boxes.data();
  return build_reference_tree(codes.data(), codes.size(), [boxes](std::uint64_t i) { return boxes[i]; }, config);
}

/// The primitives of a scene in Morton order, as the reference builder takes them.
struct ReferenceInput {
  std::vector<std::uint64_t> codes;      ///< Sorted 60-bit Morton codes.
  std::vector<std::uint64_t> triangles;  ///< Triangle index at each sorted position.
  std::vector<Aabb> boxes;               ///< Triangle box at each sorted position.
  Aabb bounds = Aabb::empty();           ///< Bounds of every triangle.
  Aabb centroid_bounds = Aabb::empty();  ///< Bounds of the centroids (the codes quantize against them on `MortonGrid::centroid_bounds`).
};

/// The serial CPU path from triangles to sorted input: boxes, centroids (as the setup
/// stage computes them), the bounds, 60-bit Morton codes on the grid `grid` spans, then a
/// sort by (code, triangle index), which equals a stable sort by code — so the order is
/// the one the device setup and the stable out-of-core sort give. `morton_bits` an axis
/// and `grid` as `SetupConfig::morton_bits_per_axis` and `SetupConfig::grid`; the scene
/// bounds are this pass's own, which equal `Scene::bounds` of a loaded scene.
/// Single-threaded on purpose: with `build_reference_tree` it is the paper's CPU baseline
/// (Table 2).
inline ReferenceInput prepare_reference_input(const TriangleView& view,
                                              std::uint32_t morton_bits = morton_bits_per_axis,
                                              MortonGrid grid = MortonGrid::scene_bounds) {
  const std::uint64_t n = view.triangle_count;
  ReferenceInput in;
  std::vector<Aabb> boxes(n);
  for (std::uint64_t t = 0; t < n; ++t) {
    boxes[t] = view.triangle_bounds(t);
    in.bounds.grow(boxes[t]);
    in.centroid_bounds.grow(triangle_centroid(boxes[t]));
  }
  const MortonQuantizer quantizer =
      MortonQuantizer::of(grid == MortonGrid::centroid_bounds ? in.centroid_bounds : in.bounds, morton_bits);
  std::vector<std::pair<std::uint64_t, std::uint64_t>> keyed(n);
  for (std::uint64_t t = 0; t < n; ++t) keyed[t] = {morton60(triangle_centroid(boxes[t]), quantizer), t};
  std::sort(keyed.begin(), keyed.end());
  in.codes.resize(n);
  in.triangles.resize(n);
  in.boxes.resize(n);
  for (std::uint64_t i = 0; i < n; ++i) {
    in.codes[i] = keyed[i].first;
    in.triangles[i] = keyed[i].second;
    in.boxes[i] = boxes[keyed[i].second];
  }
  return in;
}

}  // namespace ooc
