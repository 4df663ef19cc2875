/// \file
/// The output of the out-of-core HLBVH build (§5.2, §7), as the tracer pages it: 32-byte
/// nodes in structure-of-arrays form (a 24-byte box array beside an 8-byte link array);
/// the top nodes (stages 1–2) apart from the treelets; each large root's treelet, its
/// nodes with its local geometry (a compact index buffer into a deduplicated vertex
/// buffer, §5.2.3 "Splitting Nodes' Geometry"), one contiguous segment, so that a treelet
/// goes to the device as one copy (§6).
///
/// Order (docs/BUILD.md "Output layout"): the top nodes in plain BFS order from the root,
/// the two children of a node adjacent; treelets numbered by their first primitive, so
/// treelet k covers the sorted primitives after treelet k - 1; each treelet's nodes in
/// BFS order, the root first, children adjacent; its triangles in sorted order (with the
/// SAH step, in that step's order within the treelet: treelet_sah.hpp); its vertices in
/// the order their first use in the sorted (node, vertex) keys gives, i.e. by ascending
/// scene vertex id; its local indices 16-bit when its vertices allow. The layout is a
/// function of the tree and the large-root threshold alone, so equal inputs give equal
/// bytes, whatever arena, thread count or request order built them.
#pragma once

#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/tree.hpp"
#include "ooc/config.hpp"
#include "ooc/memory/host_allocator.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// `NodeLink::count` of a top-tree leaf: the node is a large root, `index` its treelet.
inline constexpr std::uint32_t hlbvh_treelet_link = 0xFFFFFFFFu;

/// The 8-byte half of a node (its 24-byte box lives in the parallel box array).
/// - `count == 0`: an inner node; its children are `index` (left, the lower primitives)
///   and `index + 1` (right).
/// - `count == hlbvh_treelet_link` (top tree only): a large root; `index` is its treelet.
/// - otherwise: a leaf over `count` triangles from the treelet's local triangle `index`.
struct NodeLink {
  std::uint32_t index;  ///< Left child, first local triangle, or treelet.
  std::uint32_t count;  ///< 0 (inner), triangles (leaf), or `hlbvh_treelet_link`.

  /// True for an inner node.
  OOC_HD bool is_inner() const { return count == 0; }
  /// True for a top-tree leaf that stands for a treelet.
  OOC_HD bool is_treelet() const { return count == hlbvh_treelet_link; }
};
static_assert(sizeof(NodeLink) == 8 && sizeof(Aabb) == 24, "32-byte nodes (§7)");

/// Width of a treelet's local indices: 2 bytes when its vertices fit 16-bit indices (a
/// large root of up to 21,845 triangles always does), else 4. Only what the treelet needs.
OOC_HD inline std::uint32_t treelet_index_bytes(std::uint64_t vertex_count) { return vertex_count <= 65536 ? 2 : 4; }

/// Words of `triangles` triangles' local indices at `index_bytes` an index (a 16-bit
/// buffer of odd length ends with a zero half word).
OOC_HD inline std::uint64_t treelet_index_words(std::uint64_t triangles, std::uint32_t index_bytes) {
  return (3 * triangles * index_bytes + 3) / 4;
}

/// Words of `triangles` triangles' corners stored in place of indices and vertices (9
/// floats a triangle), plus 3 words of slack so that a four-lane load from the last
/// triangle's row stays inside the segment (trace/leaf_corners.hpp).
OOC_HD inline std::uint64_t treelet_corner_words(std::uint64_t triangles) { return 9 * triangles + 3; }

/// Where a treelet lives in a run of segment words and what it holds. The segment is
/// `words()` 32-bit words from `offset`: its nodes (`NodeWords` words each), local
/// indices (3 a triangle, 16- or 32-bit, into the segment's vertices), vertices (3 floats
/// each); or, with `index_bytes` 0, its nodes and its triangles' corners in place
/// (`treelet_corner_words`: a tracer's layout, never the build's). The build's layout has
/// 32-byte nodes (`TreeletSegment`: 6 words of box, 2 of link); a tracer may lay the same
/// geometry out beside nodes of another width (trace/wide_bvh.hpp).
template <std::uint32_t NodeWords>
struct BasicTreeletSegment {
  static constexpr std::uint32_t node_words = NodeWords;  ///< Words of one node.
  std::uint64_t offset = 0;          ///< First word of the segment in its run of words.
  std::uint64_t first_primitive = 0;  ///< Sorted position of its first triangle.
  std::uint32_t node_count = 0;       ///< Nodes (for 32-byte nodes at most 2 triangles - 1).
  std::uint32_t triangle_count = 0;   ///< Triangles (the large root's primitive count).
  std::uint32_t vertex_count = 0;     ///< Distinct vertices its triangles use.
  std::uint32_t index_bytes = 4;      ///< 2 or 4: `treelet_index_bytes(vertex_count)`; 0: corners in place.

  /// Words of the nodes.
  OOC_HD std::uint64_t node_words_total() const { return std::uint64_t(NodeWords) * node_count; }
  /// Words of the local indices.
  OOC_HD std::uint64_t index_words() const { return index_bytes == 0 ? 0 : treelet_index_words(triangle_count, index_bytes); }
  /// Words of the geometry after the nodes: indices and vertices, or the corners in place.
  OOC_HD std::uint64_t geometry_words() const {
    return index_bytes == 0 ? treelet_corner_words(triangle_count) : index_words() + 3 * std::uint64_t(vertex_count);
  }
  /// Words of the segment.
  OOC_HD std::uint64_t words() const { return node_words_total() + geometry_words(); }
  /// Bytes of the segment.
  OOC_HD std::uint64_t bytes() const { return 4 * words(); }
};

/// A treelet of the build's layout in `Hlbvh::segments`: 32-byte nodes (boxes, then links).
using TreeletSegment = BasicTreeletSegment<8>;

/// A treelet's local geometry, wherever its segment lies: what every node layout shares.
struct TreeletGeometry {
  const void* indices;            ///< 3 local vertex indices a triangle, `index_bytes` each.
  const Vec3f* vertices;          ///< The treelet's vertices.
  std::uint32_t triangle_count;   ///< Triangles.
  std::uint32_t vertex_count;     ///< Vertices.
  std::uint32_t index_bytes;      ///< 2 or 4 (0: a segment with its corners in place, which has neither).

  /// Local vertex index of corner `c` of local triangle `t`.
  OOC_HD std::uint32_t index(std::uint32_t t, std::uint32_t c) const {
    OOC_ASSERT(index_bytes != 0);
    const std::uint64_t k = 3 * std::uint64_t(t) + c;
    return index_bytes == 2 ? std::uint32_t(static_cast<const std::uint16_t*>(indices)[k])
                            : static_cast<const std::uint32_t*>(indices)[k];
  }
  /// Corner `c` of local triangle `t`.
  OOC_HD Vec3f corner(std::uint32_t t, std::uint32_t c) const { return vertices[index(t, c)]; }
};

/// The geometry of a segment whose first word is at `base`.
template <std::uint32_t NodeWords>
OOC_HD inline TreeletGeometry treelet_geometry(const std::uint32_t* base, const BasicTreeletSegment<NodeWords>& s) {
  const std::uint32_t* index_words = base + s.node_words_total();
  return TreeletGeometry{index_words, reinterpret_cast<const Vec3f*>(index_words + s.index_words()), s.triangle_count,
                         s.vertex_count, s.index_bytes};
}

/// A treelet segment of 32-byte nodes, wherever it lies (host storage or a device slot):
/// a POD passed by value to kernels.
struct TreeletView : TreeletGeometry {
  const Aabb* boxes;              ///< node_count boxes, BFS order, the root first.
  const NodeLink* links;          ///< node_count links (children and leaves local to the treelet).
  std::uint32_t node_count;       ///< Nodes.
};

/// The views of a segment whose first word is at `base`.
OOC_HD inline TreeletView treelet_view(const std::uint32_t* base, const TreeletSegment& s) {
  TreeletView v;
  static_cast<TreeletGeometry&>(v) = treelet_geometry(base, s);
  v.boxes = reinterpret_cast<const Aabb*>(base);
  v.links = reinterpret_cast<const NodeLink*>(base + 6 * std::uint64_t(s.node_count));
  v.node_count = s.node_count;
  return v;
}
/// `treelet_view` under the name every segment layout gives its view (the segment table's).
OOC_HD inline TreeletView segment_view(const std::uint32_t* base, const TreeletSegment& s) { return treelet_view(base, s); }

/// Bytes of the largest of `segments` (0 for none).
template <class Segment>
std::uint64_t largest_bytes(const std::vector<Segment>& segments) {
  std::uint64_t most = 0;
  for (const Segment& s : segments) most = s.bytes() > most ? s.bytes() : most;
  return most;
}

/// The words of every treelet segment (on 2 MiB pages, and a `resize` that does not
/// zero-fill: `HostAllocator`).
using SegmentWords = HostVector<std::uint32_t>;
/// The scene triangle at each sorted position (a `HostAllocator` array too: the build's
/// sort downloads it whole into fresh memory).
using TriangleIds = HostVector<std::uint32_t>;

/// The built hierarchy on the host.
struct Hlbvh {
  using Segment = TreeletSegment;     ///< The treelets' descriptor (the segment table's).
  std::uint64_t primitive_count = 0;  ///< Triangles the tree covers (the sorted positions [0, n)).
  std::uint32_t leaf_size = 1;        ///< Largest leaf the build was allowed to make.
  std::vector<Aabb> top_boxes;        ///< Top-node boxes, BFS order, the root first (empty for no triangles).
  std::vector<NodeLink> top_links;    ///< Top-node links; leaves are `hlbvh_treelet_link` links.
  std::vector<TreeletSegment> treelets;  ///< Treelets by first primitive.
  SegmentWords segments;                 ///< Every treelet's segment, one after the other.
  TriangleIds triangle_ids;              ///< Scene triangle at each sorted position (hit reporting).

  /// The views of treelet `k` on the host.
  TreeletView treelet(std::uint64_t k) const { return treelet_view(segments.data() + treelets[k].offset, treelets[k]); }
  /// Every node: top nodes and treelet nodes.
  std::uint64_t node_count() const {
    std::uint64_t nodes = top_links.size();
    for (const TreeletSegment& s : treelets) nodes += s.node_count;
    return nodes;
  }
  /// Bytes of the final structure the tracer pages: 32 bytes a top node plus every
  /// treelet segment (nodes and local geometry). The triangle-id map is apart (`id_bytes`).
  std::uint64_t structure_bytes() const { return 32 * std::uint64_t(top_links.size()) + 4 * segments.size(); }
  /// Bytes of the map from sorted positions to scene triangles.
  std::uint64_t id_bytes() const { return 4 * std::uint64_t(triangle_ids.size()); }
  /// Bytes of the largest treelet segment (the least a tracer's segment slot holds).
  std::uint64_t largest_segment_bytes() const { return largest_bytes(treelets); }
};

/// The hierarchy in canonical form (tree.hpp): top nodes and treelets joined, each top
/// leaf merged with its treelet's root (the same node of the tree, stored twice: as the
/// top leaf the tracer tests and as the treelet's node 0), ranges from the leaves (a
/// treelet leaf covers `first_primitive + index` on), boxes as stored. Throws
/// std::invalid_argument when links are out of range or the structure is not one binary
/// tree (see `canonicalize_tree`); validate the result for ranges and boxes.
inline BvhTree hlbvh_canonical_tree(const Hlbvh& h) {
  auto fail = [](const std::string& what) { return std::invalid_argument("ooc: hlbvh: " + what); };
  if (h.top_boxes.size() != h.top_links.size())
    throw fail(std::to_string(h.top_boxes.size()) + " top boxes for " + std::to_string(h.top_links.size()) + " links");
  if (h.top_links.empty()) return canonicalize_tree(nullptr, 0, 0, h.primitive_count, h.leaf_size);
  // Treelet k's node j > 0 becomes node treelet_base[k] + j - 1; its node 0 is the top leaf.
  std::vector<std::uint64_t> treelet_base(h.treelets.size());
  std::uint64_t total = h.top_links.size();
  for (std::size_t k = 0; k < h.treelets.size(); ++k) {
    if (h.treelets[k].node_count == 0) throw fail("treelet " + std::to_string(k) + " has no node");
    treelet_base[k] = total;
    total += h.treelets[k].node_count - 1;
  }
  if (total > bvh_no_node) throw fail("too many nodes for 32-bit links");
  std::vector<BvhNode> nodes(total);
  // A node from a treelet's link: inner links become node indices, leaves ranges. `node`
  // is treelet k's node j (j = 0: its root); the message is made only on a failure.
  auto fill = [&](BvhNode& node, std::size_t k, std::uint32_t j, NodeLink link) {
    const TreeletSegment& s = h.treelets[k];
    auto where = [&] {
      return "treelet " + std::to_string(k) + (j == 0 ? std::string(" root") : " node " + std::to_string(j));
    };
    if (link.is_inner()) {
      if (link.index == 0 || std::uint64_t(link.index) + 1 >= s.node_count) throw fail(where() + " links out of range");
      node.left = std::uint32_t(treelet_base[k] + link.index - 1);
      node.right = node.left + 1;
    } else {
      if (link.is_treelet() || std::uint64_t(link.index) + link.count > s.triangle_count)
        throw fail(where() + " covers triangles out of range");
      node.first = s.first_primitive + link.index;
      node.count = link.count;
    }
  };
  std::vector<std::uint8_t> named(h.treelets.size(), 0);
  for (std::size_t i = 0; i < h.top_links.size(); ++i) {
    const NodeLink link = h.top_links[i];
    BvhNode& node = nodes[i];
    node.box = h.top_boxes[i];
    if (link.is_inner()) {
      if (std::uint64_t(link.index) + 1 >= h.top_links.size()) throw fail("top node " + std::to_string(i) + " links out of range");
      node.left = link.index;
      node.right = link.index + 1;
    } else if (link.is_treelet()) {
      if (link.index >= h.treelets.size() || named[link.index])
        throw fail("top leaf " + std::to_string(i) + " names treelet " + std::to_string(link.index) +
                   (link.index >= h.treelets.size() ? ", out of range" : ", named before"));
      named[link.index] = 1;
      const TreeletView root = h.treelet(link.index);
      if (std::memcmp(&root.boxes[0], &node.box, sizeof(Aabb)) != 0)
        throw fail("top leaf " + std::to_string(i) + " and the root of treelet " + std::to_string(link.index) +
                   " have different boxes");
      fill(node, link.index, 0, root.links[0]);
    } else {
      throw fail("top node " + std::to_string(i) + " is a triangle leaf");
    }
  }
  for (std::size_t k = 0; k < h.treelets.size(); ++k) {
    if (!named[k]) throw fail("no top leaf names treelet " + std::to_string(k));
    const TreeletView v = h.treelet(k);
    for (std::uint32_t j = 1; j < v.node_count; ++j) {
      BvhNode& node = nodes[treelet_base[k] + j - 1];
      node.box = v.boxes[j];
      fill(node, k, j, v.links[j]);
    }
  }
  return canonicalize_tree(nodes, 0, h.primitive_count, h.leaf_size, true);
}

}  // namespace ooc
