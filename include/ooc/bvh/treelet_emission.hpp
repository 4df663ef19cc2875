/// \file
/// Stage 3b of the out-of-core HLBVH emission (§5.2.3 "Hierarchy Emission"): one block a
/// large root emits the root's treelet in BFS order — task queues for the input and
/// output nodes of each level, the output slots from a block scan of the inner flags, the
/// split by binary search over the root's Morton codes [GPM11] — then refits its boxes
/// bottom-up level by level from the root's local geometry (stage 3a). A second kernel
/// writes the round's treelets compactly, at offsets from a prefix scan of their exact
/// sizes, in the segment layout of hlbvh.hpp, so the round comes back in one copy.
///
/// A root of c triangles has room for 2c - 1 nodes (the most a binary tree over c
/// leaves has); the roots of a round are contiguous in sorted order, so root r's room
/// starts at 2 * first_slot[r] - r.
#pragma once

#include <cstdint>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/config.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// Most BFS levels of a treelet: each level either consumes a code bit (60) or halves a
/// run of equal codes (at most 32 times for 32-bit counts), plus the root.
inline constexpr std::uint32_t treelet_max_levels = 96;

namespace detail {

/// The split of the sorted codes [first, first + count) (count >= 2) by the rule of
/// docs/BVH.md: the first code with the highest differing bit, or the middle of equal codes.
OOC_HD inline std::uint64_t treelet_split(const std::uint64_t* codes, std::uint64_t first, std::uint64_t count) {
  const std::uint64_t last = first + count - 1;
  const std::uint64_t a = codes[first], b = codes[last];
  if (a == b) return first + count / 2;
  const std::uint64_t bit = std::uint64_t(1) << (63 - count_leading_zeros64(a ^ b));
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

}  // namespace detail

/// Kernel: block r emits and refits the treelet of root r of the round.
struct EmitTreeletsKernel {
  static constexpr std::uint32_t block_threads = 64;  ///< Threads per block.
  /// Shared storage: the inner-flag scan.
  struct Shared {
    BlockScanStorage<std::uint32_t, block_threads> scan;  ///< Inner flags, then output ranks.
  };
  const std::uint64_t* codes;          ///< The round's codes (slot 0 = its first sorted position).
  const std::uint32_t* first_slot;     ///< R + 1: root r's triangles are slots [first_slot[r], first_slot[r + 1]).
  const std::uint32_t* local_indices;  ///< 3 a slot: local vertex within the root (stage 3a).
  const Vec3f* local_vertices;         ///< The round's vertices (stage 3a).
  const std::uint32_t* vertex_base;    ///< R + 1: root r's first vertex.
  NodeLink* ranges;                    ///< Room: per node its (first local triangle, count) while emitting.
  NodeLink* links;                     ///< Room: the nodes' links (hlbvh.hpp).
  Aabb* boxes;                         ///< Room: the nodes' boxes.
  std::uint32_t* node_count;           ///< Out: nodes of each treelet.
  std::uint32_t leaf_size;             ///< Most triangles a leaf.

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t r = block.index();
    const std::uint64_t slot0 = first_slot[r];
    const std::uint32_t count = std::uint32_t(first_slot[r + 1] - slot0);
    const std::uint64_t room = 2 * slot0 - r;  // 2c - 1 nodes a root before this one
    const std::uint64_t* root_codes = codes + slot0;
    NodeLink* rg = ranges + room;
    NodeLink* ln = links + room;
    Aabb* bx = boxes + room;
    const Vec3f* vertices = local_vertices + vertex_base[r];
    const std::uint32_t* indices = local_indices + 3 * slot0;

    block.phase([&](std::uint32_t t) {
      if (t == 0) rg[0] = NodeLink{0, count};
    });
    // BFS: level [begin, end) is the input queue, [end, next) the output queue. These are
    // block-uniform values (every thread computes the same).
    std::uint32_t level_start[treelet_max_levels + 1];
    std::uint32_t levels = 0, begin = 0, end = 1, next = 1;
    while (begin < end) {
      OOC_ASSERT(levels < treelet_max_levels);
      level_start[levels++] = begin;
      for (std::uint32_t chunk = begin; chunk < end; chunk += block_threads) {
        block.phase([&](std::uint32_t t) {
          const std::uint32_t i = chunk + t;
          shared.scan.items[t] = i < end && rg[i].count > leaf_size ? 1u : 0u;
        });
        const std::uint32_t inner = block_exclusive_scan(block, shared.scan, Plus{}, 0u);
        block.phase([&](std::uint32_t t) {
          const std::uint32_t i = chunk + t;
          if (i >= end) return;
          const NodeLink node = rg[i];
          if (node.count <= leaf_size) {
            ln[i] = node;  // a leaf: its triangles
            return;
          }
          const std::uint32_t at = next + 2 * shared.scan.items[t];
          const std::uint32_t s = std::uint32_t(detail::treelet_split(root_codes, node.index, node.count));
          rg[at] = NodeLink{node.index, s - node.index};
          rg[at + 1] = NodeLink{s, node.index + node.count - s};
          ln[i] = NodeLink{at, 0};
        });
        next += 2 * inner;
      }
      begin = end;
      end = next;
    }
    level_start[levels] = end;

    // Local refit, deepest level first: a leaf over its triangles' corners, an inner node
    // over its children (exact min/max: the bits do not depend on the order).
    for (std::uint32_t l = levels; l-- > 0;) {
      for (std::uint32_t chunk = level_start[l]; chunk < level_start[l + 1]; chunk += block_threads) {
        block.phase([&](std::uint32_t t) {
          const std::uint32_t i = chunk + t;
          if (i >= level_start[l + 1]) return;
          const NodeLink link = ln[i];
          Aabb box = Aabb::empty();
          if (link.is_inner()) {
            box.grow(bx[link.index]);
            box.grow(bx[link.index + 1]);
          } else {
            for (std::uint32_t tri = link.index; tri < link.index + link.count; ++tri)
              for (std::uint32_t c = 0; c < 3; ++c) box.grow(vertices[indices[3 * tri + c]]);
          }
          bx[i] = box;
        });
      }
    }
    block.phase([&](std::uint32_t t) {
      if (t == 0) node_count[r] = end;
    });
  }
};

/// Kernel: block r copies treelet r (its nodes from the room, its local geometry) into
/// the round's segment buffer at word `segment_offset[r]`.
struct WriteSegmentsKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const std::uint32_t* first_slot;      ///< R + 1 (see EmitTreeletsKernel).
  const std::uint32_t* node_count;      ///< Nodes of each treelet.
  const std::uint32_t* vertex_base;     ///< R + 1.
  const Aabb* boxes;                    ///< Room boxes.
  const NodeLink* links;                ///< Room links.
  const std::uint32_t* local_indices;   ///< 3 a slot.
  const Vec3f* local_vertices;          ///< The round's vertices.
  const std::uint64_t* segment_offset;  ///< Per root: first word in `out`.
  std::uint32_t* out;                   ///< The round's segments.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    const std::uint64_t r = block.index();
    const std::uint64_t slot0 = first_slot[r];
    const std::uint64_t tris = first_slot[r + 1] - slot0;
    const std::uint64_t room = 2 * slot0 - r;
    const std::uint64_t nodes = node_count[r];
    const std::uint64_t v0 = vertex_base[r], verts = vertex_base[r + 1] - v0;
    std::uint32_t* base = out + segment_offset[r];
    const std::uint32_t* box_words = reinterpret_cast<const std::uint32_t*>(boxes + room);
    const std::uint32_t* link_words = reinterpret_cast<const std::uint32_t*>(links + room);
    const std::uint32_t* index_words = local_indices + 3 * slot0;
    const std::uint32_t* vertex_words = reinterpret_cast<const std::uint32_t*>(local_vertices + v0);
    block.phase([&](std::uint32_t t) {
      for (std::uint64_t w = t; w < 6 * nodes; w += block_threads) base[w] = box_words[w];
      std::uint32_t* l = base + 6 * nodes;
      for (std::uint64_t w = t; w < 2 * nodes; w += block_threads) l[w] = link_words[w];
      std::uint32_t* ix = l + 2 * nodes;
      for (std::uint64_t w = t; w < 3 * tris; w += block_threads) ix[w] = index_words[w];
      std::uint32_t* vx = ix + 3 * tris;
      for (std::uint64_t w = t; w < 3 * verts; w += block_threads) vx[w] = vertex_words[w];
    });
  }
};

/// Arena bytes stage 3b takes for a round of M triangles in R roots (beside stage 3a's
/// local geometry): the codes, the rooms (2M - R nodes: range, link, box), the counts and
/// offsets, and the segment buffer at its largest (every corner its own vertex).
template <class Device>
std::uint64_t emission_round_bytes(std::uint64_t m, std::uint64_t r) {
  using Arena = DeviceArena<Device>;
  const std::uint64_t room = 2 * m;
  return Arena::template footprint<std::uint64_t>(m) + 2 * Arena::template footprint<NodeLink>(room) +
         Arena::template footprint<Aabb>(room) + Arena::template footprint<std::uint32_t>(r) +
         Arena::template footprint<std::uint64_t>(r) + Arena::template footprint<std::uint32_t>(8 * room + 3 * m + 9 * m);
}

}  // namespace ooc
