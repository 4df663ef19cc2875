/// \file
/// The host reference of stage 3b's SAH quality step (treelet_sah.hpp): the large roots of
/// a canonical tree rebuilt by recursive binned SAH, serially, each over its own range of
/// sorted positions, the top nodes kept. With `layout_hlbvh` it is the oracle the build
/// with `HlbvhBuildConfig::treelet_sah_bins` must equal word for word, triangle order
/// included. Written apart from the kernel on purpose — recursion instead of BFS queues,
/// `std::stable_partition` instead of the kernel's two-pass partition — sharing only the
/// arithmetic (`sah::`), so that both round alike.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/hlbvh_reference.hpp"
#include "ooc/bvh/reference_builder.hpp"
#include "ooc/bvh/tree.hpp"
#include "ooc/bvh/treelet_sah.hpp"
#include "ooc/scene/scene.hpp"

namespace ooc {

/// A tree whose treelets the SAH step rebuilt, and the triangle at each sorted position
/// in its new order.
struct SahTreeletTree {
  BvhTree tree;                             ///< Canonical form.
  std::vector<std::uint32_t> triangle_ids;  ///< Scene triangle at each sorted position.
};

/// Rebuilds every large root of `tree` (a node of at most `threshold` primitives whose
/// parent has more; see `effective_large_root_threshold`) by binned SAH with `bins` bins an
/// axis and leaves of at most `tree.leaf_size` triangles, over the scene `view` whose
/// triangle at sorted position i is `triangle_ids[i]`. With `radix_below` > 0 nodes of
/// fewer triangles split by the radix rule over `codes` (the Morton code at each sorted
/// position; `HlbvhBuildConfig::treelet_radix_below`). Throws std::invalid_argument on a
/// bin count outside [2, treelet_sah_max_bins] or radix levels without codes.
inline SahTreeletTree rebuild_treelets_sah(const BvhTree& tree, const TriangleView& view,
                                           const std::uint32_t* triangle_ids, std::uint64_t threshold,
                                           std::uint32_t bins, const std::uint64_t* codes = nullptr,
                                           std::uint32_t radix_below = 0) {
  if (bins < 2 || bins > treelet_sah_max_bins)
    throw std::invalid_argument("ooc: SAH treelets: " + std::to_string(bins) + " bins; 2 to " +
                                std::to_string(treelet_sah_max_bins) + " are allowed");
  if (radix_below > 0 && codes == nullptr)
    throw std::invalid_argument("ooc: SAH treelets: radix levels need the Morton codes");
  SahTreeletTree out;
  out.triangle_ids.assign(triangle_ids, triangle_ids + tree.primitive_count);
  out.tree.primitive_count = tree.primitive_count;
  out.tree.leaf_size = tree.leaf_size;
  if (tree.nodes.empty()) return out;
  threshold = effective_large_root_threshold(threshold, tree.leaf_size);
  const std::uint32_t leaf_size = tree.leaf_size;
  std::vector<BvhNode> nodes;
  std::vector<Aabb> box_of(view.triangle_count);
  for (std::uint64_t t = 0; t < view.triangle_count; ++t) box_of[t] = view.triangle_bounds(t);
  std::vector<std::uint64_t> code_of;  // by scene triangle
  if (radix_below > 0) {
    code_of.resize(view.triangle_count);
    for (std::uint64_t i = 0; i < tree.primitive_count; ++i) code_of[triangle_ids[i]] = codes[i];
  }

  // A node over the positions [first, first + count) at treelet depth `depth`; returns its index.
  struct Sah {
    std::vector<BvhNode>& nodes;
    std::vector<std::uint32_t>& ids;
    const std::vector<Aabb>& box_of;  // by scene triangle
    const std::vector<std::uint64_t>& code_of;  // by scene triangle
    std::uint32_t leaf_size, bins, radix_below;

    std::uint32_t leaf(std::uint64_t first, std::uint64_t count) {
      BvhNode node;
      node.first = first;
      node.count = count;
      nodes.push_back(node);
      return std::uint32_t(nodes.size() - 1);
    }
    std::uint32_t inner(std::uint64_t first, std::uint64_t count, std::uint64_t left_count, std::uint32_t depth) {
      const std::uint32_t at = std::uint32_t(nodes.size());
      nodes.push_back(BvhNode{});
      const std::uint32_t l = build(first, left_count, depth + 1);
      const std::uint32_t r = build(first + left_count, count - left_count, depth + 1);
      nodes[at].first = first;
      nodes[at].count = count;
      nodes[at].left = l;
      nodes[at].right = r;
      return at;
    }
    // No split of both sides non-empty, or too deep: a leaf if allowed, else halves.
    std::uint32_t by_count(std::uint64_t first, std::uint64_t count, std::uint32_t depth) {
      return count <= leaf_size ? leaf(first, count) : inner(first, count, count / 2, depth);
    }
    std::uint32_t build(std::uint64_t first, std::uint64_t count, std::uint32_t depth) {
      if (count < 2) return leaf(first, count);
      if (sah::must_halve(depth, count)) return by_count(first, count, depth);
      if (count < radix_below) {
        // The stable partitions above kept the node's triangles in Morton order.
        if (count <= leaf_size) return leaf(first, count);
        std::vector<std::uint64_t> node_codes(count);
        for (std::uint64_t i = 0; i < count; ++i) node_codes[i] = code_of[ids[first + i]];
        return inner(first, count, radix_tree_split(node_codes.data(), 0, count), depth);
      }
      const std::uint32_t bins = sah::bins_for(this->bins, count);
      const auto begin = ids.begin() + std::ptrdiff_t(first), end = begin + std::ptrdiff_t(count);
      Aabb node = Aabb::empty();
      double lo[3], hi[3];
      for (int a = 0; a < 3; ++a) {
        lo[a] = sah::centroid2(box_of[*begin], a);
        hi[a] = lo[a];
      }
      for (auto it = begin; it != end; ++it) {
        const Aabb& b = box_of[*it];
        node.grow(b);
        for (int a = 0; a < 3; ++a) {
          lo[a] = std::min(lo[a], sah::centroid2(b, a));
          hi[a] = std::max(hi[a], sah::centroid2(b, a));
        }
      }
      struct Best {
        double cost = 0;
        int axis = -1;
        std::uint32_t bin = 0;
      } best;
      for (int a = 0; a < 3; ++a) {
        const sah::AxisBins axis = sah::axis_bins(lo[a], hi[a], bins);
        if (axis.scale == 0.0) continue;
        std::vector<Aabb> bin_box(bins, Aabb::empty());
        std::vector<std::uint32_t> bin_count(bins, 0);
        for (auto it = begin; it != end; ++it) {
          const Aabb& b = box_of[*it];
          const std::uint32_t k = sah::bin_of(sah::centroid2(b, a), axis, bins);
          bin_box[k].grow(b);
          ++bin_count[k];
        }
        // The sides' boxes and counts: prefixes from the left, suffixes from the right.
        std::vector<Aabb> left(bins, Aabb::empty()), right(bins, Aabb::empty());
        std::vector<std::uint32_t> left_count(bins, 0), right_count(bins, 0);
        for (std::uint32_t k = 1; k < bins; ++k) {
          left[k] = left[k - 1];
          left[k].grow(bin_box[k - 1]);
          left_count[k] = left_count[k - 1] + bin_count[k - 1];
        }
        right[bins - 1] = bin_box[bins - 1];
        right_count[bins - 1] = bin_count[bins - 1];
        for (std::uint32_t k = bins - 1; k-- > 1;) {
          right[k] = right[k + 1];
          right[k].grow(bin_box[k]);
          right_count[k] = right_count[k + 1] + bin_count[k];
        }
        for (std::uint32_t k = 1; k < bins; ++k) {
          if (left_count[k] == 0 || right_count[k] == 0) continue;
          const double cost =
              sah::split_cost(sah::half_area(left[k]), left_count[k], sah::half_area(right[k]), right_count[k]);
          if (best.axis < 0 || cost < best.cost) best = {cost, a, k};
        }
      }
      if (best.axis < 0) return by_count(first, count, depth);
      if (sah::leaf_is_cheaper(count, leaf_size, sah::half_area(node), best.cost)) return leaf(first, count);
      const sah::AxisBins axis = sah::axis_bins(lo[best.axis], hi[best.axis], bins);
      const auto middle = std::stable_partition(begin, end, [&](std::uint32_t id) {
        return sah::bin_of(sah::centroid2(box_of[id], best.axis), axis, bins) < best.bin;
      });
      return inner(first, count, std::uint64_t(middle - begin), depth);
    }
  } sah_builder{nodes, out.triangle_ids, box_of, code_of, leaf_size, bins, radix_below};

  // The top nodes as they are; each large root rebuilt.
  struct Top {
    const BvhTree& tree;
    std::vector<BvhNode>& nodes;
    Sah& sah_builder;
    std::uint64_t threshold;
    std::uint32_t copy(std::uint32_t i) {
      const BvhNode& src = tree.nodes[i];
      if (src.count <= threshold) return sah_builder.build(src.first, src.count, 0);
      const std::uint32_t at = std::uint32_t(nodes.size());
      nodes.push_back(BvhNode{});
      const std::uint32_t l = copy(src.left), r = copy(src.right);
      nodes[at].first = src.first;
      nodes[at].count = src.count;
      nodes[at].left = l;
      nodes[at].right = r;
      return at;
    }
  } top{tree, nodes, sah_builder, threshold};
  top.copy(0);
  out.tree = canonicalize_tree(nodes.data(), nodes.size(), 0, tree.primitive_count, leaf_size);
  const std::vector<std::uint32_t>& ids = out.triangle_ids;
  refit_tree_boxes(out.tree, [&](std::uint64_t p) { return box_of[ids[p]]; });
  return out;
}

}  // namespace ooc
