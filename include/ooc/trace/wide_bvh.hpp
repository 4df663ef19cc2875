/// \file
/// The tracer's 8-wide form of an Hlbvh: the binary nodes (bvh/hlbvh.hpp) of its top tree
/// and of each treelet collapsed into nodes of up to eight children whose boxes lie side
/// by side, one axis side of all eight in one 32-byte row, so one ray tests eight boxes in
/// two passes of four SIMD lanes (SSE2 on the host; the same rules lane by lane elsewhere).
///
/// Why: the binary walk waits on a node's two boxes and tests them one at a time; on the
/// bunny a bounce ray tested ~57 boxes at ~45 cycles each, and Embree's own Morton tree
/// walked wide traced the same rays 2.3-3.3x faster (docs/BENCHMARKS.md, session 12).
/// The collapse picks, bottom-up, which binary nodes become wide nodes, lanes or leaves at
/// the least SAH cost (Ylitie, Karras and Laine, "Efficient Incoherent Ray Traversal on
/// GPUs Through Compressed Wide BVHs", HPG 2017, §3.1), rather than the greedy rule of
/// opening the lane of largest area while one is free (Wald, Benthin, Boulos, "Getting Rid
/// of Packets", 2008; Embree's BVH4 and BVH8 from BVH2): the greedy rule leaves many
/// bottom nodes of two or three lanes.
///
/// What stays: the boxes are the binary tree's own boxes, tested by the same arithmetic
/// (`intersect_box`'s operations and order lane by lane, so each lane's decision and
/// entry distance are the scalar test's bits), and the leaves are the binary leaves'
/// triangle ranges over the same local geometry (copied word for word, or with the
/// corners in place: trace/leaf_corners.hpp, whose lanes are the scalar test's bits). The
/// closest hit is the minimum of (t, sorted position) over the triangles a ray hits
/// (traverse.hpp), so a wide walk gives the same bits as the binary one: tests check it.
///
/// Segments: a wide treelet is one contiguous run of words like a binary one (nodes, then
/// the local indices and vertices, or the corners in place), paged by the same segment
/// table. A wide node is 256
/// bytes against a binary node's 32; subtrees of up to three triangles may become one leaf
/// (`WidenConfig::leaf_triangles`), so the wide form takes fewer bytes than the binary
/// one: on the 4M shelves (leaf size 1), 153 MiB against 293 MiB.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <exception>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/bvh/sah.hpp"
#include "ooc/config.hpp"
#include "ooc/scene/box_lanes.hpp"
#include "ooc/trace/intersect.hpp"
#include "ooc/trace/leaf_corners.hpp"
#include "ooc/trace/ray.hpp"
#include "ooc/trace/traverse.hpp"

namespace ooc {

/// Children of a wide node. Eight, not four: on the 4M shelves' bounce rays the in-core
/// walk ran about a fifth faster (docs/BENCHMARKS.md, session 16), a tree of 8-wide nodes
/// having about two thirds of the 4-wide tree's levels, and the walk waits on each level's
/// node coming from memory.
inline constexpr std::uint32_t wide_lanes = 8;
/// Lanes of one SIMD register of the host's box test (SSE2): a node is tested in
/// `wide_lanes / wide_register_lanes` passes.
inline constexpr std::uint32_t wide_register_lanes = 4;
static_assert(wide_lanes % wide_register_lanes == 0 && wide_lanes < 32, "lanes fill whole registers and a 32-bit mask");

/// `WideNode::count` of an unused child lane (its box is empty: no finite ray meets it,
/// and the walks mask their hits with `WideNode::live_lanes`).
inline constexpr std::uint32_t wide_empty_lane = 0xFFFFFFFEu;

/// A top-stack entry of the wide top walk: lane `lane` of top node `node` (the child
/// there), or `wide_top_root` for node 0 itself.
OOC_HD OOC_FORCE_INLINE std::uint32_t wide_top_entry(std::uint32_t node, std::uint32_t lane) {
  return node * wide_lanes + lane;
}
/// The top-stack entry of the root (node 0, whose lanes are tested when it is visited).
inline constexpr std::uint32_t wide_top_root = 0xFFFFFFFFu;

/// A node of up to eight children, 256 bytes: `side[0]` the children's lo corners and
/// `side[1]` their hi corners, axis by axis, lane by lane; then each child's link as a
/// binary node's (`NodeLink`: count 0 an inner child whose wide node is `child`, else a
/// leaf over `count` local triangles from `child`). Unused lanes have an empty box
/// (lo +inf, hi -inf) and count `wide_empty_lane`.
struct alignas(16) WideNode {
  float side[2][3][wide_lanes];         ///< [lo or hi][axis][lane].
  std::uint32_t child[wide_lanes];      ///< Wide node (inner) or first local triangle (leaf).
  std::uint32_t count[wide_lanes];      ///< 0 (inner), triangles (leaf), or `wide_empty_lane`.

  /// The box of lane `l`.
  OOC_HD Aabb box(std::uint32_t l) const {
    return Aabb{{side[0][0][l], side[0][1][l], side[0][2][l]}, {side[1][0][l], side[1][1][l], side[1][2][l]}};
  }
  /// Sets the box of lane `l`.
  OOC_HD void set_box(std::uint32_t l, const Aabb& b) {
    side[0][0][l] = b.lo.x, side[0][1][l] = b.lo.y, side[0][2][l] = b.lo.z;
    side[1][0][l] = b.hi.x, side[1][1][l] = b.hi.y, side[1][2][l] = b.hi.z;
  }
  /// The lanes in use, one bit each. A walk masks its box hits with them: an unused lane's
  /// empty box is missed by every finite ray, but a ray with a NaN or infinite component
  /// makes every slab NaN, which the slab test ignores.
  OOC_HD std::uint32_t live_lanes() const {
#if OOC_BOX_LANES
    const __m128i empty_lane = _mm_set1_epi32(std::int32_t(wide_empty_lane));
    std::uint32_t empty = 0;
    for (std::uint32_t g = 0; g < wide_lanes; g += wide_register_lanes) {
      const __m128i e = _mm_cmpeq_epi32(_mm_load_si128(reinterpret_cast<const __m128i*>(count + g)), empty_lane);
      empty |= std::uint32_t(_mm_movemask_ps(_mm_castsi128_ps(e))) << g;
    }
    return empty ^ ((1u << wide_lanes) - 1u);
#else
    std::uint32_t live = 0;
    for (std::uint32_t l = 0; l < wide_lanes; ++l) live |= count[l] != wide_empty_lane ? 1u << l : 0u;
    return live;
#endif
  }
};
static_assert(sizeof(WideNode) == 32 * wide_lanes, "a wide node is 32 bytes a lane (four 64-byte lines)");

/// A wide treelet's descriptor: 64 words a node.
using WideTreeletSegment = BasicTreeletSegment<sizeof(WideNode) / 4>;

/// Words segment `s` takes in `WideHlbvh::segments`: each starts on a 16-word boundary.
inline std::uint64_t padded_words(const WideTreeletSegment& s) { return (s.words() + 15) / 16 * 16; }

/// A wide treelet segment, wherever it lies: a POD passed by value to kernels. Its leaves
/// read either the local indices and vertices (`TreeletGeometry`) or, when `corners` is
/// set, the corners in place (trace/leaf_corners.hpp; the indices and vertices then null).
struct WideTreeletView : TreeletGeometry {
  const WideNode* nodes;     ///< node_count nodes, BFS order, the root's children first.
  std::uint32_t node_count;  ///< Nodes.
  const float* corners;      ///< The corner block, or null for indexed leaves.
};

/// The view of a wide segment whose first word is at `base` (16-byte aligned).
OOC_HD inline WideTreeletView segment_view(const std::uint32_t* base, const WideTreeletSegment& s) {
  WideTreeletView v;
  const bool in_place = s.index_bytes == 0;
  static_cast<TreeletGeometry&>(v) = in_place ? TreeletGeometry{nullptr, nullptr, s.triangle_count, s.vertex_count, 0}
                                              : treelet_geometry(base, s);
  v.nodes = reinterpret_cast<const WideNode*>(base);
  v.node_count = s.node_count;
  v.corners = in_place ? reinterpret_cast<const float*>(base + s.node_words_total()) : nullptr;
  return v;
}

/// An Hlbvh in the 8-wide form (`widen_hlbvh`): the top tree's nodes wide (a lane of
/// count `hlbvh_treelet_link` is a large root, `child` its treelet), each treelet's nodes
/// wide, each segment starting on a 16-word boundary.
struct WideHlbvh {
  using Segment = WideTreeletSegment;  ///< The treelets' descriptor (the segment table's).
  std::uint64_t primitive_count = 0;   ///< Triangles the tree covers.
  std::vector<WideNode> top_nodes;     ///< The top tree, BFS order, the root's children first (empty for no triangles).
  std::vector<WideTreeletSegment> treelets;  ///< Treelets by first primitive, as the Hlbvh's.
  SegmentWords segments;                     ///< Every wide segment, one after the other.
  TriangleIds triangle_ids;                  ///< As `Hlbvh::triangle_ids`.

  /// The view of treelet `k` on the host.
  WideTreeletView treelet(std::uint64_t k) const { return segment_view(segments.data() + treelets[k].offset, treelets[k]); }
  /// Bytes the tracer holds: the top nodes plus every wide segment.
  std::uint64_t structure_bytes() const { return sizeof(WideNode) * std::uint64_t(top_nodes.size()) + 4 * segments.size(); }
  /// Bytes of the largest segment.
  std::uint64_t largest_segment_bytes() const { return largest_bytes(treelets); }
};

namespace detail {

/// Costs of the collapse's SAH (`widen_binary_tree`), per unit of a box's area: a wide
/// node's visit (eight boxes in two register passes, then the order of the lanes met), and
/// a leaf's per group of four triangles (the corner test's four lanes at once). Equal: on
/// the 4M shelves leaf costs from 0.5 to 4 moved the nodes a bounce ray visits by under
/// 2 % and the wide nodes by 3 % (docs/TRACE.md).
inline constexpr double wide_node_cost = 1.0;
inline constexpr double wide_leaf_group_cost = 1.0;

/// Appends the wide nodes of the BFS-ordered binary tree of `node_count` >= 1 nodes
/// (`boxes`, `links`, children adjacent) to `out`: BFS order, node 0 from the root's
/// children, or the root alone as one leaf lane when it is a binary leaf or the cost makes
/// its subtree one leaf. Children keep the binary order (lower primitives
/// first), so the form is a function of the tree alone. A leaf lane takes its binary
/// leaf's link (a triangle range, or a treelet in the top tree); with `leaf_triangles` > 1
/// a subtree of at most that many triangles may become one leaf over its range.
///
/// Which binary nodes become wide nodes, lanes or leaves is the choice of least SAH cost
/// (see the file comment): bottom-up, C(j, i) is the least cost of subtree j as at most i
/// lanes of its parent: one lane (a leaf, or a wide node whose lanes are its children's
/// best split of eight), or its two children's best split of the i. Ties keep one lane
/// (fewer lanes), then the left child's fewest lanes. On the 4M shelves (leaves of up to 3
/// triangles) it makes 0.74x the greedy collapse's wide nodes, on the bunny 0.62x.
inline void widen_binary_tree(const Aabb* boxes, const NodeLink* links, std::uint32_t node_count,
                              std::uint32_t leaf_triangles, std::vector<WideNode>& out) {
  const std::size_t base = out.size();
  constexpr std::uint32_t L = wide_lanes;
  // Each binary node's triangle range, and the costs, children before parents (BFS order
  // reversed). `single[j]`: C(j, 1); `split[j]` [i - 1]: D(j, i), the least cost of j's
  // children as at most i lanes, and `share[j][i - 1]` the left child's lanes in it.
  std::vector<std::uint32_t> first(node_count), count(node_count);
  std::vector<double> single(node_count), split(std::size_t(node_count) * L);
  std::vector<std::uint8_t> share(std::size_t(node_count) * L), leaf(node_count);
  // A leaf's cost over inner node j's subtree, infinite where j may not be one leaf.
  auto leaf_cost = [&](std::uint32_t j) {
    return leaf_triangles > 1 && count[j] <= leaf_triangles
               ? box_area(boxes[j]) * wide_leaf_group_cost * double((count[j] + 3) / 4)
               : std::numeric_limits<double>::infinity();
  };
  auto cost = [&](std::uint32_t j, std::uint32_t lanes) {  // C(j, lanes)
    return links[j].is_inner() && split[std::size_t(j) * L + lanes - 1] < single[j] ? split[std::size_t(j) * L + lanes - 1]
                                                                                   : single[j];
  };
  for (std::uint32_t j = node_count; j-- > 0;) {
    const NodeLink link = links[j];
    const double area = box_area(boxes[j]);
    if (!link.is_inner()) {
      // A binary leaf is a leaf in every form: its own cost decides nothing.
      first[j] = link.index;
      count[j] = link.count;
      single[j] = area * wide_leaf_group_cost;
      leaf[j] = 1;
      continue;
    }
    const std::uint32_t a = link.index, b = link.index + 1;
    first[j] = first[a];
    count[j] = count[a] + count[b];
    double* d = &split[std::size_t(j) * L];
    std::uint8_t* k_of = &share[std::size_t(j) * L];
    d[0] = std::numeric_limits<double>::infinity();  // two children never fit one lane
    k_of[0] = 0;
    for (std::uint32_t i = 2; i <= L; ++i) {
      d[i - 1] = std::numeric_limits<double>::infinity();
      k_of[i - 1] = 1;  // a valid split even where every cost is NaN (a NaN box)
      for (std::uint32_t k = 1; k < i; ++k) {
        const double c = cost(a, k) + cost(b, i - k);
        if (c < d[i - 1]) d[i - 1] = c, k_of[i - 1] = std::uint8_t(k);
      }
    }
    const double as_node = area * wide_node_cost + d[L - 1], as_leaf = leaf_cost(j);
    // (An infinite box makes both infinite: only a subtree that may be a leaf becomes one.)
    leaf[j] = as_leaf <= as_node && as_leaf < std::numeric_limits<double>::infinity() ? 1 : 0;
    single[j] = leaf[j] ? as_leaf : as_node;
  }
  // The lanes subtree j gives its parent when it has `lanes` of them, in binary order.
  std::uint32_t lanes[L];
  std::uint32_t used = 0;
  auto place = [&](auto&& self, std::uint32_t j, std::uint32_t lanes_left) -> void {
    if (!links[j].is_inner() || lanes_left == 1 || !(split[std::size_t(j) * L + lanes_left - 1] < single[j])) {
      lanes[used++] = j;
      return;
    }
    const std::uint32_t k = share[std::size_t(j) * L + lanes_left - 1];
    self(self, links[j].index, k);
    self(self, links[j].index + 1, lanes_left - k);
  };
  // The lanes of the wide node made from inner binary node j: its children's best split.
  auto children_of = [&](std::uint32_t j) {
    used = 0;
    const std::uint32_t k = share[std::size_t(j) * L + L - 1];
    place(place, links[j].index, k);
    place(place, links[j].index + 1, L - k);
  };
  // Node 0 is visited in either of its forms: the root alone is one leaf lane where its
  // leaf costs no more than its children's best split.
  const double root_leaf = links[0].is_inner() ? leaf_cost(0) : 0.0;
  const bool root_alone = root_leaf <= split[L - 1] && root_leaf < std::numeric_limits<double>::infinity();
  std::vector<std::uint32_t> sources{0};  // binary node whose children start wide node i
  for (std::size_t i = 0; i < sources.size(); ++i) {
    const std::uint32_t b = sources[i];
    if (i > 0 || !root_alone) {
      children_of(b);
    } else {
      used = 1;
      lanes[0] = b;
    }
    WideNode n;
    for (std::uint32_t l = 0; l < L; ++l) {
      const bool live = l < used;
      const std::uint32_t j = live ? lanes[l] : 0;
      n.set_box(l, live ? boxes[j] : Aabb::empty());
      if (!live) {
        n.child[l] = 0;
        n.count[l] = wide_empty_lane;
      } else if (!leaf[j] && !(i == 0 && root_alone)) {
        n.child[l] = std::uint32_t(sources.size());
        n.count[l] = 0;
        sources.push_back(j);
      } else if (!links[j].is_inner()) {
        n.child[l] = links[j].index;
        n.count[l] = links[j].count;
      } else {
        n.child[l] = first[j];
        n.count[l] = count[j];
      }
    }
    out.push_back(n);
  }
  OOC_ASSERT(out.size() - base == sources.size());
  (void)base;
}

}  // namespace detail

/// Options of `widen_hlbvh`.
struct WidenConfig {
  /// A binary subtree of at most this many triangles may become one wide leaf over its
  /// range, where the collapse's cost says so (the binary leaves stay leaves whatever their
  /// size). Larger leaves trade box tests for triangle tests; the hits are the same bits
  /// for any value. 3: on the 4M shelves' bounce rays (session 16, greedy collapse,
  /// docs/TRACE.md) as fast as 2 and faster than 1 or 4, with 0.54x the bytes of 1.
  std::uint32_t leaf_triangles = 3;
  /// Leaves hold their triangles' corners in place of local indices and vertices
  /// (trace/leaf_corners.hpp): one dependent load fewer a leaf and four triangles tested
  /// at once, for 36 bytes a triangle against about 12. The hits are the same bits.
  bool corners_in_place = false;
};

namespace detail {

/// Writes the corner block of wide segment `ws` (corners in place) at `geometry`: each leaf
/// lane's triangles, read from `source` (indexed geometry), at word 9 first of the block
/// (every triangle is in one leaf), then the slack zeroed.
inline void write_corner_block(const WideNode* nodes, const WideTreeletSegment& ws, const TreeletGeometry& source,
                               std::uint32_t* geometry) {
  auto* corners = reinterpret_cast<float*>(geometry);
  for (std::uint32_t i = 0; i < ws.node_count; ++i)
    for (std::uint32_t l = 0; l < wide_lanes; ++l) {
      const WideNode& n = nodes[i];
      if (n.count[l] == 0 || n.count[l] == wide_empty_lane) continue;
      const std::uint32_t first = n.child[l];
      write_leaf_corners(corners + 9 * std::uint64_t(first), n.count[l],
                         [&](std::uint32_t t, std::uint32_t j) { return source.corner(first + t, j); });
    }
  const std::uint64_t used = 9 * std::uint64_t(ws.triangle_count);
  std::memset(corners + used, 0, 4 * (ws.geometry_words() - used));
}

}  // namespace detail

/// The 8-wide form of `h` (see the file comment): its top tree and each treelet collapsed,
/// the same triangle ids and local geometry. Host memory: the wide form beside `h` until
/// the caller drops `h`.
inline WideHlbvh widen_hlbvh(const Hlbvh& h, const WidenConfig& config = {}) {
  WideHlbvh w;
  w.primitive_count = h.primitive_count;
  if (!h.top_links.empty())
    detail::widen_binary_tree(h.top_boxes.data(), h.top_links.data(), std::uint32_t(h.top_links.size()), 1, w.top_nodes);
  if (w.top_nodes.size() >= wide_top_root / wide_lanes)
    throw std::length_error("ooc: trace: " + std::to_string(w.top_nodes.size()) +
                            " wide top nodes exceed the 32-bit top-stack entries (node * " + std::to_string(wide_lanes) + " + lane)");
  w.triangle_ids = h.triangle_ids;
  w.treelets.resize(h.treelets.size());
  std::vector<std::vector<WideNode>> nodes(h.treelets.size());
  // Treelets widen independently, over the host's threads (each one's nodes are a
  // function of its binary tree alone, so the form is the same for any thread count).
  // An exception (std::bad_alloc) cannot leave the parallel loop: the first is kept and
  // thrown after it.
  const std::int64_t treelet_count = std::int64_t(h.treelets.size());
  std::exception_ptr failure;
#pragma omp parallel for schedule(dynamic, 1)
  for (std::int64_t k = 0; k < treelet_count; ++k) {
    try {
      const TreeletView v = h.treelet(std::size_t(k));
      detail::widen_binary_tree(v.boxes, v.links, v.node_count, config.leaf_triangles, nodes[std::size_t(k)]);
    } catch (...) {
#pragma omp critical(ooc_widen_failure)
      if (!failure) failure = std::current_exception();
    }
  }
  if (failure) std::rethrow_exception(failure);
  std::uint64_t words = 0;
  for (std::size_t k = 0; k < h.treelets.size(); ++k) {
    const TreeletSegment& s = h.treelets[k];
    WideTreeletSegment& ws = w.treelets[k];
    ws.offset = words;
    ws.first_primitive = s.first_primitive;
    ws.node_count = std::uint32_t(nodes[k].size());
    ws.triangle_count = s.triangle_count;
    ws.vertex_count = s.vertex_count;
    ws.index_bytes = config.corners_in_place ? 0 : s.index_bytes;
    words += padded_words(ws);
  }
  w.segments.resize(words);
  for (std::size_t k = 0; k < h.treelets.size(); ++k) {
    const TreeletSegment& s = h.treelets[k];
    const WideTreeletSegment& ws = w.treelets[k];
    std::uint32_t* out = w.segments.data() + ws.offset;
    std::memcpy(out, nodes[k].data(), sizeof(WideNode) * nodes[k].size());
    std::uint32_t* geometry = out + ws.node_words_total();
    if (config.corners_in_place) {
      detail::write_corner_block(nodes[k].data(), ws, h.treelet(k), geometry);
    } else {
      std::memcpy(geometry, h.segments.data() + s.offset + s.node_words_total(), 4 * s.geometry_words());
    }
    std::memset(out + ws.words(), 0, 4 * (padded_words(ws) - ws.words()));
    std::vector<WideNode>().swap(nodes[k]);
  }
  return w;
}

/// The descriptors of `w`'s treelets with their corners in place (`index_bytes` 0), where
/// `lay_corners_in_place` puts them: what the pool would take of each. `words` (optional)
/// gets the segments' total.
inline std::vector<WideTreeletSegment> corners_in_place_segments(const WideHlbvh& w, std::uint64_t* words = nullptr) {
  std::vector<WideTreeletSegment> out = w.treelets;
  std::uint64_t total = 0;
  for (WideTreeletSegment& s : out) {
    s.index_bytes = 0;
    s.offset = total;
    total += padded_words(s);
  }
  if (words != nullptr) *words = total;
  return out;
}

/// `w` with its leaves' corners in place, as `widen_hlbvh` with `corners_in_place` makes it
/// from the binary form (the same bits), but from the indexed wide form: the nodes copied,
/// the geometry rewritten, no second widening (a form already in place is returned as it
/// is). `w` is left empty. Host memory: both forms until the copy is done.
inline WideHlbvh lay_corners_in_place(WideHlbvh&& w) {
  WideHlbvh out;
  if (std::all_of(w.treelets.begin(), w.treelets.end(), [](const WideTreeletSegment& s) { return s.index_bytes == 0; })) {
    std::swap(out, w);
    return out;
  }
  std::uint64_t words = 0;
  out.treelets = corners_in_place_segments(w, &words);
  out.segments.resize(words);
  for (std::size_t k = 0; k < w.treelets.size(); ++k) {
    const WideTreeletSegment& ws = out.treelets[k];
    const WideTreeletView source = w.treelet(k);
    std::uint32_t* at = out.segments.data() + ws.offset;
    std::memcpy(at, source.nodes, sizeof(WideNode) * ws.node_count);
    if (source.corners != nullptr)
      std::memcpy(at + ws.node_words_total(), source.corners, 4 * ws.geometry_words());
    else
      detail::write_corner_block(source.nodes, ws, source, at + ws.node_words_total());
    std::memset(at + ws.words(), 0, 4 * (padded_words(ws) - ws.words()));
  }
  out.primitive_count = w.primitive_count;
  out.top_nodes = std::move(w.top_nodes);
  out.triangle_ids = std::move(w.triangle_ids);
  w = WideHlbvh{};
  return out;
}

/// Stack entries the wide treelet walk keeps a ray (what a treelet needs: `wide_tree_stack`).
inline constexpr std::uint32_t max_wide_stack = 192;

/// The most stack entries a walk of the BFS-ordered wide tree of `count` nodes may hold,
/// and (`height`) its deepest node in edges from node 0. At a node the walk pushes the
/// lanes it meets but one and goes on into that one; an entry popped later goes on with
/// fewer of them left. So a node needs its live lanes - 1 plus the most any inner child
/// needs (children after parents in BFS order: one pass from the end).
inline std::uint32_t wide_tree_stack(const WideNode* nodes, std::uint32_t count, std::uint32_t* height = nullptr) {
  if (count == 0) return 0;
  std::vector<std::uint32_t> need(count, 0), below(count, 0);
  for (std::uint32_t i = count; i-- > 0;) {
    std::uint32_t live = 0, most = 0, deepest = 0;
    for (std::uint32_t l = 0; l < wide_lanes; ++l) {
      if (nodes[i].count[l] == wide_empty_lane) continue;
      ++live;
      const std::uint32_t c = nodes[i].child[l];
      if (nodes[i].count[l] != 0 || c <= i || c >= count) continue;  // leaves (and links that are not children)
      most = need[c] > most ? need[c] : most;
      deepest = below[c] + 1 > deepest ? below[c] + 1 : deepest;
    }
    need[i] = (live > 0 ? live - 1 : 0) + most;
    below[i] = deepest;
  }
  if (height != nullptr) *height = below[0];
  return need[0];
}

/// Stack entries a ray's walk of wide treelet `v` may need.
inline std::uint32_t treelet_stack_entries(const WideTreeletView& v) { return wide_tree_stack(v.nodes, v.node_count); }
/// The wide walk's stack capacity.
inline constexpr std::uint32_t treelet_stack_capacity(const WideTreeletView&) { return max_wide_stack; }

/// The depth of `h`'s wide top tree and the stacks its walks need (`wide_tree_stack`; the
/// top stack one more, for the large root a suspending ray pushes back).
inline HlbvhDepths hlbvh_depths(const WideHlbvh& h) {
  HlbvhDepths d;
  d.top_stack = wide_tree_stack(h.top_nodes.data(), std::uint32_t(h.top_nodes.size()), &d.top) + 1;
  d.treelet_stack_capacity = max_wide_stack;
  for (std::size_t k = 0; k < h.treelets.size(); ++k) {
    const std::uint32_t t = treelet_stack_entries(h.treelet(k));
    d.treelet_stack = t > d.treelet_stack ? t : d.treelet_stack;
  }
  return d;
}

/// The per-ray values of the wide box test.
struct WideBoxRay {
#if OOC_BOX_LANES
  __m128 origin[3];   ///< The origin's component, in every lane.
  __m128 inverse[3];  ///< The inverse direction's component, in every lane.
#endif
  BoxRay box;               ///< The scalar test's values.
  std::uint32_t near[3];    ///< Per axis, the side whose planes the ray enters by: 1 (hi) for a negative direction.
};

/// The wide test's values of a ray.
OOC_HD OOC_FORCE_INLINE WideBoxRay make_wide_box_ray(const BoxRay& r) {
  WideBoxRay w;
  w.box = r;
  const float o[3] = {r.origin.x, r.origin.y, r.origin.z}, inv[3] = {r.inverse.x, r.inverse.y, r.inverse.z};
  for (int a = 0; a < 3; ++a) {
#if OOC_BOX_LANES
    w.origin[a] = _mm_set1_ps(o[a]);
    w.inverse[a] = _mm_set1_ps(inv[a]);
#else
    (void)o;
    (void)inv;
#endif
    w.near[a] = r.negative[a] ? 1u : 0u;
  }
  return w;
}

namespace detail {

/// `intersect_wide` lane by lane in scalar code: the form of back ends without SSE2, and
/// the tests' second check of the lanes.
OOC_HD OOC_FORCE_INLINE std::uint32_t intersect_wide_scalar(const WideBoxRay& r, const WideNode& n, float tmin,
                                                            float tmax, float tnear[wide_lanes]) {
  constexpr float far_scale = 1.0f + 2.0f * rounding_gamma(3);
  const float o[3] = {r.box.origin.x, r.box.origin.y, r.box.origin.z};
  const float inv[3] = {r.box.inverse.x, r.box.inverse.y, r.box.inverse.z};
  std::uint32_t mask = 0;
  for (std::uint32_t l = 0; l < wide_lanes; ++l) {
    float tn = tmin, tf = tmax;
    for (int a = 0; a < 3; ++a) {
      const float t0 = (n.side[r.near[a]][a][l] - o[a]) * inv[a];
      const float t1 = (n.side[1 - r.near[a]][a][l] - o[a]) * inv[a] * far_scale;
      tn = t0 > tn ? t0 : tn;
      tf = t1 < tf ? t1 : tf;
    }
    tnear[l] = tn;
    mask |= tn <= tf ? 1u << l : 0u;
  }
  return mask;
}

}  // namespace detail

/// `intersect_box` on each of `n`'s eight children, four at once: bit l of the result is set when
/// the ray's segment [tmin, tmax] meets child l's box, whose entry distance is then
/// `tnear[l]`. Each lane is computed with `intersect_box`'s operations in its order (a
/// NaN from 0 * inf ignored the same way: `maxps(x, y)` is `x > y ? x : y`), so the bits
/// are that test's on the child's box.
OOC_HD OOC_FORCE_INLINE std::uint32_t intersect_wide(const WideBoxRay& r, const WideNode& n, float tmin, float tmax,
                                                     float tnear[wide_lanes]) {
#if OOC_BOX_LANES
  constexpr float far_scale = 1.0f + 2.0f * rounding_gamma(3);
  const __m128 scale = _mm_set1_ps(far_scale);
  std::uint32_t mask = 0;
  for (std::uint32_t g = 0; g < wide_lanes; g += wide_register_lanes) {
    __m128 tn = _mm_set1_ps(tmin), tf = _mm_set1_ps(tmax);
    for (int a = 0; a < 3; ++a) {
      const __m128 near_plane = _mm_load_ps(n.side[r.near[a]][a] + g);
      const __m128 far_plane = _mm_load_ps(n.side[1 - r.near[a]][a] + g);
      const __m128 t0 = _mm_mul_ps(_mm_sub_ps(near_plane, r.origin[a]), r.inverse[a]);
      const __m128 t1 = _mm_mul_ps(_mm_mul_ps(_mm_sub_ps(far_plane, r.origin[a]), r.inverse[a]), scale);
      tn = _mm_max_ps(t0, tn);
      tf = _mm_min_ps(t1, tf);
    }
    _mm_storeu_ps(tnear + g, tn);
    mask |= std::uint32_t(_mm_movemask_ps(_mm_cmple_ps(tn, tf))) << g;
  }
  return mask;
#else
  return detail::intersect_wide_scalar(r, n, tmin, tmax, tnear);
#endif
}

/// The lanes of `hits` nearest first into `order` (insertion by entry distance `tnear`,
/// lane order among equals); returns how many.
OOC_HD OOC_FORCE_INLINE std::uint32_t order_lanes(std::uint32_t hits, const float tnear[wide_lanes],
                                                  std::uint32_t order[wide_lanes]) {
  std::uint32_t met = 0;
  for (; hits != 0; hits &= hits - 1) {
    const std::uint32_t l = count_trailing_zeros32(hits);
    std::uint32_t j = met++;
    for (; j > 0 && tnear[order[j - 1]] > tnear[l]; --j) order[j] = order[j - 1];
    order[j] = l;
  }
  return met;
}

/// Walks wide treelet `v` (whose first triangle is sorted position `first`) for the closest
/// hit, as `traverse_treelet` walks a binary one: children met are visited nearest first,
/// the others pushed with their entry distances and skipped on pop when a closer hit has
/// been found since. The root's box is not tested (the top leaf that led here has it).
template <TriangleTest Test>
OOC_HD OOC_FORCE_INLINE void traverse_treelet(const WideTreeletView& v, std::uint32_t first, const RayPrecomputed& r,
                                              float tmin, Hit& best) {
  std::uint32_t stack_child[max_wide_stack], stack_count[max_wide_stack];
  float stack_t[max_wide_stack];
  std::uint32_t sp = 0;
  const WideBoxRay wr = make_wide_box_ray(r.box);
  std::uint32_t child = 0, count = 0;  // wide node 0
  for (;;) {
    if (count == 0) {
      const WideNode& n = v.nodes[child];
      float tn[wide_lanes];
      std::uint32_t hits = intersect_wide(wr, n, tmin, cull_distance(best.t), tn) & n.live_lanes();
      if (hits != 0) {
        std::uint32_t order[wide_lanes];
        const std::uint32_t met = order_lanes(hits, tn, order);
        for (std::uint32_t j = met; j-- > 1;) {
          OOC_ASSERT(sp < max_wide_stack);
          const std::uint32_t l = order[j];
          stack_child[sp] = n.child[l];
          stack_count[sp] = n.count[l];
          stack_t[sp] = tn[l];
          ++sp;
        }
        child = n.child[order[0]];
        count = n.count[order[0]];
        if (count == 0)
          for (std::uint32_t line = 0; line < sizeof(WideNode); line += 64)
            OOC_PREFETCH(reinterpret_cast<const char*>(v.nodes + child) + line);
        continue;
      }
    } else if (v.corners != nullptr) {
      intersect_leaf_corners<Test>(v.corners + 9 * std::uint64_t(child), first + child, count, r, tmin, best);
    } else {
      intersect_leaf<Test>(v, first, child, count, r, tmin, best);
    }
    // Pop the next entry still nearer than the best hit.
    for (;;) {
      if (sp == 0) return;
      --sp;
      if (stack_t[sp] <= cull_distance(best.t)) {
        child = stack_child[sp];
        count = stack_count[sp];
        break;
      }
    }
  }
}

/// `traverse_top` over a wide top tree: continues a ray from its top stack (entries
/// `wide_top_entry`, entry distances in `stack_t`, `untested_entry` for the root and for
/// entries reloaded from device memory, whose lane is tested when popped) until the
/// stack is empty (true) or the ray suspends (false), with `resolve` and `deferred` as
/// there. A lane that is a large root walks its treelet, passes over it, or suspends on it.
template <TriangleTest Test, class View, class Resolve>
OOC_HD OOC_FORCE_INLINE bool traverse_top_wide(const WideNode* nodes, std::uint32_t* stack, float* stack_t,
                                               std::uint32_t& sp, const RayPrecomputed& r, float tmin, Hit& best,
                                               DeferredTreelets& deferred, Resolve&& resolve) {
  const WideBoxRay wr = make_wide_box_ray(r.box);
  for (;;) {
    // Pop an entry that may still hold a closer hit; test its lane if nobody did.
    std::uint32_t entry, child, count;
    for (;;) {
      if (sp == 0) return deferred.count == 0 ? true : suspend_ray(deferred, stack, stack_t, sp);
      --sp;
      const float t = stack_t[sp];
      if (t > cull_distance(best.t)) continue;
      entry = stack[sp];
      if (entry == wide_top_root) {
        child = 0;
        count = 0;
        break;
      }
      const WideNode& parent = nodes[entry / wide_lanes];
      const std::uint32_t lane = entry % wide_lanes;
      if (t == untested_entry) {
        float tn[wide_lanes];
        if (((intersect_wide(wr, parent, tmin, cull_distance(best.t), tn) >> lane) & 1u) == 0) continue;
      }
      child = parent.child[lane];
      count = parent.count[lane];
      break;
    }
    // Descend through inner nodes, nearest lane first, until a large root or no lane.
    while (count == 0) {
      const WideNode& n = nodes[child];
      float tn[wide_lanes];
      std::uint32_t hits = intersect_wide(wr, n, tmin, cull_distance(best.t), tn) & n.live_lanes();
      if (hits == 0) break;
      std::uint32_t order[wide_lanes];
      const std::uint32_t met = order_lanes(hits, tn, order);
      for (std::uint32_t j = met; j-- > 1;) {
        OOC_ASSERT(sp < max_traversal_stack);
        stack[sp] = wide_top_entry(child, order[j]);
        stack_t[sp] = tn[order[j]];
        ++sp;
      }
      entry = wide_top_entry(child, order[0]);
      count = n.count[order[0]];
      child = n.child[order[0]];
    }
    if (count != hlbvh_treelet_link) continue;  // no lane met: pop
    if (!visit_large_root<Test, View>(entry, child, stack, stack_t, sp, r, tmin, best, deferred, resolve))
      return false;  // suspended
  }
}

/// The wide top tree as the top walk reads it: a POD passed by value to kernels.
struct WideTopView {
  const WideNode* nodes;  ///< Top nodes.
  /// The entry that starts a ray's top stack.
  static constexpr std::uint32_t root_entry = wide_top_root;
  /// `traverse_top_wide` over this tree.
  template <TriangleTest Test, class View, class Resolve>
  OOC_HD OOC_FORCE_INLINE bool walk(std::uint32_t* stack, float* stack_t, std::uint32_t& sp, const RayPrecomputed& r,
                                    float tmin, Hit& best, DeferredTreelets& deferred, Resolve&& resolve) const {
    return traverse_top_wide<Test, View>(nodes, stack, stack_t, sp, r, tmin, best, deferred, resolve);
  }
};

/// The host view of `h`'s top tree.
inline WideTopView top_view(const WideHlbvh& h) { return WideTopView{h.top_nodes.data()}; }
/// True when `h` has no top node (no triangles).
inline bool top_is_empty(const WideHlbvh& h) { return h.top_nodes.empty(); }

}  // namespace ooc
