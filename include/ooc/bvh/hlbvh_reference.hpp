/// \file
/// The in-core reference layout: a plain, serial conversion of a canonical tree into the
/// HLBVH output layout (hlbvh.hpp) — top nodes, treelets and their local geometry — by the
/// rules the out-of-core build follows (docs/BUILD.md "Output layout"). It is the oracle
/// the out-of-core build must equal word for word, and the way to trace a tree built by
/// any other builder.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/bvh/tree.hpp"
#include "ooc/scene/scene.hpp"

namespace ooc {

/// The large-root threshold stage 2 uses (§5.2.2): a node of more than `threshold`
/// primitives is a top node, the others start treelets. Never below the leaf size, so a
/// top node is never a leaf.
inline std::uint64_t effective_large_root_threshold(std::uint64_t threshold, std::uint32_t leaf_size) {
  return threshold < leaf_size ? leaf_size : threshold;
}

/// Lays out the canonical `tree` over the scene `view`: `triangle_ids[i]` is the scene
/// triangle at sorted position i (the sort's values). A node with more than `threshold`
/// primitives is a top node (see `effective_large_root_threshold`). Throws
/// std::invalid_argument when the tree is not in canonical form over the ids given.
inline Hlbvh layout_hlbvh(const BvhTree& tree, const TriangleView& view, const std::uint32_t* triangle_ids,
                          std::uint64_t threshold) {
  Hlbvh h;
  h.primitive_count = tree.primitive_count;
  h.leaf_size = tree.leaf_size;
  h.triangle_ids.assign(triangle_ids, triangle_ids + tree.primitive_count);
  if (tree.nodes.empty()) return h;
  threshold = effective_large_root_threshold(threshold, tree.leaf_size);
  const std::vector<BvhNode>& nodes = tree.nodes;

  // Top nodes in BFS order, children adjacent; large roots as they are met.
  std::vector<std::uint32_t> top{0}, large_roots, top_leaf_of_root;
  for (std::size_t q = 0; q < top.size(); ++q) {
    const BvhNode& node = nodes[top[q]];
    if (node.count > threshold) {
      if (node.is_leaf()) throw std::invalid_argument("ooc: layout_hlbvh: a leaf holds more than the threshold");
      h.top_links.push_back({std::uint32_t(top.size()), 0});
      top.push_back(node.left);
      top.push_back(node.right);
    } else {
      h.top_links.push_back({0, hlbvh_treelet_link});
      large_roots.push_back(top[q]);
      top_leaf_of_root.push_back(std::uint32_t(q));
    }
    h.top_boxes.push_back(node.box);
  }
  // Treelets by first primitive.
  std::vector<std::uint32_t> by_first(large_roots.size());
  for (std::uint32_t k = 0; k < by_first.size(); ++k) by_first[k] = k;
  std::sort(by_first.begin(), by_first.end(),
            [&](std::uint32_t a, std::uint32_t b) { return nodes[large_roots[a]].first < nodes[large_roots[b]].first; });

  std::vector<std::uint32_t> bfs;
  std::vector<std::pair<std::uint64_t, std::uint32_t>> corners;  // (vertex, corner slot)
  for (std::uint32_t k = 0; k < by_first.size(); ++k) {
    const BvhNode& root = nodes[large_roots[by_first[k]]];
    h.top_links[top_leaf_of_root[by_first[k]]].index = k;
    TreeletSegment s;
    s.offset = h.segments.size();
    s.first_primitive = root.first;
    s.triangle_count = std::uint32_t(root.count);
    // Nodes in BFS order, children adjacent.
    bfs.assign(1, large_roots[by_first[k]]);
    std::vector<NodeLink> links;
    for (std::size_t q = 0; q < bfs.size(); ++q) {
      const BvhNode& node = nodes[bfs[q]];
      if (node.is_leaf()) {
        links.push_back({std::uint32_t(node.first - root.first), std::uint32_t(node.count)});
      } else {
        links.push_back({std::uint32_t(bfs.size()), 0});
        bfs.push_back(node.left);
        bfs.push_back(node.right);
      }
    }
    s.node_count = std::uint32_t(bfs.size());
    // Local geometry: distinct vertices by ascending scene id.
    corners.clear();
    for (std::uint32_t t = 0; t < s.triangle_count; ++t)
      for (std::uint32_t c = 0; c < 3; ++c)
        corners.push_back({view.vertex_index(triangle_ids[root.first + t], c), 3 * t + c});
    std::sort(corners.begin(), corners.end());
    std::vector<std::uint32_t> local(3 * std::uint64_t(s.triangle_count));
    std::vector<Vec3f> vertices;
    for (std::size_t i = 0; i < corners.size(); ++i) {
      if (i == 0 || corners[i].first != corners[i - 1].first) vertices.push_back(view.vertex(corners[i].first));
      local[corners[i].second] = std::uint32_t(vertices.size() - 1);
    }
    s.vertex_count = std::uint32_t(vertices.size());
    s.index_bytes = treelet_index_bytes(s.vertex_count);
    // The segment: boxes, links, indices, vertices.
    h.segments.resize(s.offset + s.words(), 0u);
    std::uint32_t* out = h.segments.data() + s.offset;
    for (std::uint32_t j = 0; j < s.node_count; ++j) std::memcpy(out + 6 * std::uint64_t(j), &nodes[bfs[j]].box, 24);
    std::memcpy(out + 6 * std::uint64_t(s.node_count), links.data(), 8 * std::uint64_t(s.node_count));
    std::uint32_t* index_out = out + 8 * std::uint64_t(s.node_count);
    if (s.index_bytes == 2) {
      std::vector<std::uint16_t> narrow(local.begin(), local.end());
      std::memcpy(index_out, narrow.data(), 2 * narrow.size());
    } else {
      std::memcpy(index_out, local.data(), 4 * local.size());
    }
    std::memcpy(index_out + s.index_words(), vertices.data(), 12 * vertices.size());
    h.treelets.push_back(s);
  }
  return h;
}

}  // namespace ooc
