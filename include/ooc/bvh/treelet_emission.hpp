/// \file
/// Stage 3b of the out-of-core HLBVH emission (§5.2.3 "Hierarchy Emission"): one block a
/// large root emits the root's treelet in BFS order — task queues for the input and
/// output nodes of each level, the output slots from a block scan of the inner flags, the
/// split by binary search over the root's Morton codes [GPM11], its last 16 candidates
/// decided at once by the codes' split bits (`detail::treelet_split_by_bits`). With the exact node
/// counts, a prefix scan of the treelets' sizes places each one compactly in the round's
/// segment buffer (the layout of hlbvh.hpp), and a second kernel, one block a root,
/// writes its links and local geometry there and refits its boxes in place, bottom-up
/// level by level from the geometry of stage 3a, so the round comes back in one copy.
///
/// A root of c triangles has room for 2c - 1 nodes (the most a binary tree over c
/// leaves has); the roots of a round are contiguous in sorted order, so root r's room
/// starts at 2 * first_slot[r] - r.
#pragma once

#include <cstdint>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/config.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/byte_match.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/scene/aabb.hpp"
#include "ooc/scene/box_lanes.hpp"
#include "ooc/scene/setup_kernels.hpp"

namespace ooc {

/// Most BFS levels of a treelet: each level either consumes a code bit (60) or halves a
/// run of equal codes (at most 32 times for 32-bit counts), plus the root.
inline constexpr std::uint32_t treelet_max_levels = 96;

namespace detail {

/// The candidates [lo, lo + n) for a node's split, the first code with `flag` (the node's
/// highest differing bit) set, narrowed to at most `most`; returns the new lo and leaves
/// the new n. Each step halves n whatever the probe gives: the probe only moves lo, by a
/// select, so no branch depends on the codes (one on the probe had been mispredicted
/// every other step).
OOC_HD inline std::uint64_t narrow_split(const std::uint64_t* codes, std::uint64_t lo, std::uint64_t& n,
                                         std::uint64_t flag, std::uint64_t most) {
  while (n > most) {
    const std::uint64_t half = n / 2;
    lo = (codes[lo + half - 1] & flag) ? lo : lo + half;
    n -= half;
  }
  return lo;
}

/// The split of the sorted codes [first, first + count) (count >= 2) by the rule of
/// docs/BVH.md: the first code with the highest differing bit, or the middle of equal codes.
/// The same rule as the reference builder's `radix_tree_split`, written again on purpose:
/// the reference is the oracle and stays host code apart from the kernels (the tests'
/// RecursiveRadixTree checks both against a third, linear formulation).
OOC_HD inline std::uint64_t treelet_split(const std::uint64_t* codes, std::uint64_t first, std::uint64_t count) {
  const std::uint64_t a = codes[first], b = codes[first + count - 1];
  if (a == b) return first + count / 2;
  std::uint64_t n = count - 1;
  return narrow_split(codes, first + 1, n, std::uint64_t(1) << (63 - count_leading_zeros64(a ^ b)), 1);
}

/// Bytes after each root's split bits (`split_bits_base`): what one 16-byte read from the
/// root's last slot covers, so that no read leaves the root's own bytes.
inline constexpr std::uint32_t split_bits_pad = 16;

/// The highest bit in which code i of a root differs from code i - 1, or 0xFF for the
/// first code and for a code equal to the one before: the root's split bits. Within a
/// node whose first and last codes differ, highest in bit b, exactly one code has split
/// bit b: the first with bit b set, which is the node's split (every code before it has
/// bit b clear, every one after it set, and all share the bits above b).
OOC_HD inline std::uint8_t split_bit(std::uint64_t before, std::uint64_t code) {
  const std::uint64_t x = before ^ code;
  return x == 0 ? std::uint8_t(0xFF) : std::uint8_t(63 - count_leading_zeros64(x));
}

/// The first of `bits[lo, lo + 16)` equal to `bit` (one is).
OOC_HD inline std::uint64_t first_split_bit(const std::uint8_t* bits, std::uint64_t lo, std::uint32_t bit) {
  return lo + count_trailing_zeros32(byte_match_mask(bits + lo, std::uint8_t(bit)));
}

/// `treelet_split` with the root's split bits (`split_bit`): the binary search over the
/// codes only while more than 16 candidates remain, then the one code of the last 16
/// whose split bit is the node's. The same result: 4M triangles, stage 3b's emission
/// 57-62 -> 45-47 ms. (The probes of a node's last four halvings had been a fifth of the
/// emission: dependent loads, and their loop's trip count varies from node to node.)
OOC_HD inline std::uint64_t treelet_split_by_bits(const std::uint64_t* codes, const std::uint8_t* bits,
                                                  std::uint64_t first, std::uint64_t count) {
  const std::uint64_t a = codes[first], x = a ^ codes[first + count - 1];
  if (x == 0) return first + count / 2;
  const std::uint32_t bit = 63 - count_leading_zeros64(x);
  std::uint64_t n = count - 1;
  const std::uint64_t lo = narrow_split(codes, first + 1, n, std::uint64_t(1) << bit, 16);
  // The candidates [lo, lo + n), n <= 16; the 16 bytes from lo are the root's or its pad,
  // and the first match is the split (a later one lies past the node).
  return first_split_bit(bits, lo, bit);
}

}  // namespace detail

/// Where root r of a round lies: its first triangle slot, its triangles, and the first
/// node of its room (2c - 1 nodes a root of c triangles, the roots consecutive).
struct TreeletPlace {
  std::uint64_t slot0;   ///< First triangle slot.
  std::uint32_t count;   ///< Triangles.
  std::uint64_t room;    ///< First node of its room.
};

/// Root r's place from the scan of the round's node lengths (R + 1 entries).
OOC_HD inline TreeletPlace treelet_place(const std::uint32_t* first_slot, std::uint64_t r) {
  const std::uint64_t slot0 = first_slot[r];
  return TreeletPlace{slot0, std::uint32_t(first_slot[r + 1] - slot0), 2 * slot0 - r};
}

/// Root r's first split byte in the round's split bits (each root's bytes, then its
/// `detail::split_bits_pad`).
OOC_HD inline std::uint64_t split_bits_base(std::uint64_t slot0, std::uint64_t r) {
  return slot0 + r * detail::split_bits_pad;
}

/// Words of a root's BFS level table: the level count, then each level's first node and
/// the end of the last one.
inline constexpr std::uint32_t treelet_level_words = treelet_max_levels + 2;

/// The BFS emission both treelet kernels share (this one and SahTreeletsKernel): node 0
/// is the root's range [0, count); level by level, the level's nodes are the input queue
/// and the run after them the output queue. Each of the block's `Threads` threads takes
/// `Items` consecutive nodes of a level and asks `split(range, depth)` for each — the left
/// child's count, or 0 for a leaf (a thread owns its nodes' triangles while it splits
/// them); a block scan of the inner nodes gives each thread its output rank, and each
/// inner node's two children are written at `next + 2 * rank`. Writes the ranges `rg`, the
/// links `ln` (hlbvh.hpp), the level table `table` (`treelet_level_words`: the level count,
/// each level's first node, the end of the last) and `*nodes`.
template <std::uint32_t Threads, std::uint32_t Items, class Block, class Split>
OOC_HD void emit_treelet_levels(Block& block, BlockScanStorage<std::uint32_t, Threads>& scan, std::uint32_t count,
                                NodeLink* rg, NodeLink* ln, std::uint32_t* table, std::uint32_t* nodes,
                                const Split& split) {
  block.phase([&](std::uint32_t t) {
    if (t == 0) rg[0] = NodeLink{0, count};
  });
  // [begin, end) is the input queue, [end, next) the output queue; block-uniform values
  // (every thread computes the same).
  std::uint32_t levels = 0, begin = 0, end = 1, next = 1;
  constexpr std::uint32_t span = Threads * Items;
  while (begin < end) {
    OOC_ASSERT(levels < treelet_max_levels);
    const std::uint32_t level = levels++;
    block.phase([&](std::uint32_t t) {
      if (t == 0) table[1 + level] = begin;
    });
    for (std::uint32_t chunk = begin; chunk < end; chunk += span) {
      // An inner node keeps its left count in its link until its children have slots.
      block.phase([&](std::uint32_t t) {
        std::uint32_t inner = 0;
        for (std::uint32_t k = 0; k < Items; ++k) {
          const std::uint32_t i = chunk + t * Items + k;
          if (i >= end) break;
          const NodeLink node = rg[i];
          const std::uint32_t left = node.count < 2 ? 0u : split(node, level);
          ln[i] = left == 0 ? node : NodeLink{left, 0};
          inner += left == 0 ? 0u : 1u;
        }
        scan.items[t] = inner;
      });
      const std::uint32_t inner = block_exclusive_scan(block, scan, Plus{}, 0u);
      block.phase([&](std::uint32_t t) {
        std::uint32_t at = next + 2 * scan.items[t];
        for (std::uint32_t k = 0; k < Items; ++k) {
          const std::uint32_t i = chunk + t * Items + k;
          if (i >= end) return;
          if (!ln[i].is_inner()) continue;
          const NodeLink node = rg[i];
          const std::uint32_t left = ln[i].index;
          rg[at] = NodeLink{node.index, left};
          rg[at + 1] = NodeLink{node.index + left, node.count - left};
          ln[i] = NodeLink{at, 0};
          at += 2;
        }
      });
      next += 2 * inner;
    }
    begin = end;
    end = next;
  }
  block.phase([&](std::uint32_t t) {
    if (t == 0) {
      table[0] = levels;
      table[1 + levels] = end;
      *nodes = end;
    }
  });
}

/// Kernel: block r emits the treelet of root r of the round in BFS order into its room —
/// per node its triangle range while emitting and its link (hlbvh.hpp) — and records the
/// treelet's node count and level table (`emit_treelet_levels`), each split by the radix
/// rule over the root's codes.
struct EmitTreeletsKernel {
  static constexpr std::uint32_t block_threads = 64;   ///< Threads per block.
  static constexpr std::uint32_t items = 16;           ///< Nodes a thread per scan.
  /// Shared storage: the inner-flag scan.
  struct Shared {
    BlockScanStorage<std::uint32_t, block_threads> scan;  ///< Inner nodes a thread, then their output rank.
  };
  const std::uint64_t* codes;       ///< The round's codes (slot 0 = its first sorted position).
  const std::uint32_t* first_slot;  ///< R + 1: root r's triangles are slots [first_slot[r], first_slot[r + 1]).
  NodeLink* ranges;                 ///< Room: per node its (first local triangle, count).
  NodeLink* links;                  ///< Room: the nodes' links.
  std::uint32_t* level_table;       ///< Out: `treelet_level_words` a root.
  std::uint32_t* node_count;        ///< Out: nodes of each treelet.
  std::uint32_t leaf_size;          ///< Most triangles a leaf.
  std::uint8_t* split_bits;         ///< Scratch: each root's split bits (`split_bits_base`).

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t r = block.index();
    const TreeletPlace place = treelet_place(first_slot, r);
    const std::uint64_t slot0 = place.slot0, room = place.room;
    const std::uint32_t count = place.count;
    const std::uint64_t* root_codes = codes + slot0;
    const std::uint32_t most = leaf_size;
    std::uint8_t* bits = split_bits + split_bits_base(slot0, r);
    block.phase([&](std::uint32_t t) {
      const ThreadShare s = thread_share(t, block_threads, count + detail::split_bits_pad);
      for (std::uint64_t i = s.begin; i < s.end; ++i)
        bits[i] = i == 0 || i >= count ? std::uint8_t(0xFF) : detail::split_bit(root_codes[i - 1], root_codes[i]);
    });
    emit_treelet_levels<block_threads, items>(
        block, shared.scan, count, ranges + room, links + room, level_table + r * treelet_level_words,
        node_count + r, [&](NodeLink node, std::uint32_t) {
          return node.count <= most ? 0u
                                    : std::uint32_t(detail::treelet_split_by_bits(root_codes, bits, node.index,
                                                                                  node.count)) -
                                          node.index;
        });
  }
};

namespace detail {
// The lower bound of two box coordinates without NaN, bit for bit `min_f` (-0 below +0):
// a plain minimum, then the sign of a zero result fixed. `min_f`'s tie test on every
// comparison compiles to branches, which the two children of a node, in no order of size,
// defeat about once a node and axis.
OOC_HD inline float union_lo(float a, float b) {
  const float m = b < a ? b : a;
  const std::uint32_t zero = 0u - std::uint32_t(m == 0.0f);
  return bits_float(float_bits(m) | ((float_bits(a) | float_bits(b)) & zero & 0x80000000u));
}
// The upper bound (see `union_lo`; +0 above -0), bit for bit `max_f`.
OOC_HD inline float union_hi(float a, float b) {
  const float m = a < b ? b : a;
  const std::uint32_t zero = 0u - std::uint32_t(m == 0.0f);
  return bits_float((float_bits(m) & ~(zero & 0x80000000u)) | (float_bits(a) & float_bits(b) & zero & 0x80000000u));
}
/// `box_union` in scalar code, for back ends without `OOC_BOX_LANES` (and its test).
OOC_HD inline Aabb box_union_scalar(const Aabb& a, const Aabb& b) {
  return Aabb{{union_lo(a.lo.x, b.lo.x), union_lo(a.lo.y, b.lo.y), union_lo(a.lo.z, b.lo.z)},
              {union_hi(a.hi.x, b.hi.x), union_hi(a.hi.y, b.hi.y), union_hi(a.hi.z, b.hi.z)}};
}
}  // namespace detail

/// The union of two boxes with no NaN coordinate (every box the refit makes: a corner box
/// ignores NaN), bit for bit `Aabb::empty()` grown by `a`, then `b`; the three axes at once
/// where the host has SSE2 (box_lanes.hpp: 4M triangles, stage 3b's refit 91 -> 41 ms).
OOC_HD inline Aabb box_union(const Aabb& a, const Aabb& b) {
#if OOC_BOX_LANES
  return box_lanes::to_box(box_lanes::union_lo(box_lanes::load_lo(a), box_lanes::load_lo(b)),
                           box_lanes::union_hi(box_lanes::load_hi(a), box_lanes::load_hi(b)));
#else
  return detail::box_union_scalar(a, b);
#endif
}

/// Kernel: block r writes treelet r's segment (hlbvh.hpp) at word `segment_offset[r]` of
/// the round's segment buffer: its links, its local geometry, and its boxes, refit level
/// by level from the deepest — a leaf over its triangles' corners, an inner node over its
/// children's boxes already in the segment (exact min/max: the bits do not depend on the
/// order).
///
/// Each thread takes one contiguous share (`thread_share`) of every copy and of every level
/// (the nodes of a level are independent; their children are the next level, in the same
/// order).
struct RefitTreeletsKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const std::uint32_t* first_slot;      ///< R + 1 (see EmitTreeletsKernel).
  const NodeLink* links;                ///< Room links.
  const std::uint32_t* level_table;     ///< `treelet_level_words` a root.
  const std::uint32_t* local_indices;   ///< 3 a slot: local vertex within the root (stage 3a).
  const Vec3f* local_vertices;          ///< The round's vertices (stage 3a).
  const std::uint32_t* vertex_base;     ///< R + 1: root r's first vertex.
  const std::uint64_t* segment_offset;  ///< Per root: first word in `out`.
  std::uint32_t* out;                   ///< The round's segments.

  /// Thread `t`'s contiguous share of `count` items.
  OOC_HD static ThreadShare share(std::uint32_t t, std::uint64_t count) { return thread_share(t, block_threads, count); }

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    const std::uint64_t r = block.index();
    const TreeletPlace place = treelet_place(first_slot, r);
    const std::uint64_t slot0 = place.slot0, tris = place.count, room = place.room;
    const std::uint32_t* table = level_table + r * treelet_level_words;
    const std::uint32_t levels = table[0];
    const std::uint64_t nodes = table[1 + levels];
    const std::uint64_t v0 = vertex_base[r], verts = vertex_base[r + 1] - v0;
    std::uint32_t* base = out + segment_offset[r];
    Aabb* boxes = reinterpret_cast<Aabb*>(base);
    std::uint32_t* link_words = base + 6 * nodes;
    std::uint32_t* index_words = link_words + 2 * nodes;
    const std::uint32_t index_bytes = treelet_index_bytes(verts);
    std::uint32_t* vertex_words = index_words + treelet_index_words(tris, index_bytes);
    const NodeLink* ln = links + room;
    const std::uint32_t* indices = local_indices + 3 * slot0;
    const Vec3f* vertices = local_vertices + v0;
    block.phase([&](std::uint32_t t) {
      const std::uint32_t* src_links = reinterpret_cast<const std::uint32_t*>(ln);
      const ThreadShare l = share(t, 2 * nodes);
      for (std::uint64_t w = l.begin; w < l.end; ++w) link_words[w] = src_links[w];
      if (index_bytes == 4) {
        const ThreadShare x = share(t, 3 * tris);
        for (std::uint64_t w = x.begin; w < x.end; ++w) index_words[w] = indices[w];
      } else {
        // Two 16-bit indices a word, the first in the low half (little-endian, as the
        // tracer's 16-bit view reads them); an odd count ends with a zero half.
        const std::uint64_t corners = 3 * tris;
        const ThreadShare x = share(t, (corners + 1) / 2);
        for (std::uint64_t w = x.begin; w < x.end; ++w)
          index_words[w] = (indices[2 * w] & 0xFFFFu) | (2 * w + 1 < corners ? indices[2 * w + 1] << 16 : 0u);
      }
      const std::uint32_t* src_vertices = reinterpret_cast<const std::uint32_t*>(vertices);
      const ThreadShare v = share(t, 3 * verts);
      for (std::uint64_t w = v.begin; w < v.end; ++w) vertex_words[w] = src_vertices[w];
    });
    for (std::uint32_t l = levels; l-- > 0;) {
      const std::uint32_t first = table[1 + l], last = table[2 + l];
      block.phase([&](std::uint32_t t) {
        const ThreadShare s = share(t, last - first);
        for (std::uint64_t i = first + s.begin; i < first + s.end; ++i) {
          const NodeLink link = ln[i];
#if OOC_BOX_LANES
          // `box_union` and `corner_box` kept in registers, the box stored once.
          using namespace box_lanes;
          __m128 lo, hi;
          if (link.is_inner()) {
            const Aabb* child = boxes + link.index;
            lo = union_lo(load_lo(child[0]), load_lo(child[1]));
            hi = union_hi(load_hi(child[0]), load_hi(child[1]));
          } else {
            const std::uint32_t* c = indices + 3 * std::uint64_t(link.index);
            __m128 p0 = load_point(vertices[c[0]]), p1 = load_point(vertices[c[1]]), p2 = load_point(vertices[c[2]]);
            lo = corner_lo(p0, p1, p2);
            hi = corner_hi(p0, p1, p2);
            for (std::uint32_t k = 1; k < link.count; ++k) {
              c += 3;
              p0 = load_point(vertices[c[0]]), p1 = load_point(vertices[c[1]]), p2 = load_point(vertices[c[2]]);
              lo = union_lo(lo, corner_lo(p0, p1, p2));
              hi = union_hi(hi, corner_hi(p0, p1, p2));
            }
          }
          store_box(boxes[i], lo, hi);
#else
          Aabb box;
          if (link.is_inner()) {
            box = box_union(boxes[link.index], boxes[link.index + 1]);
          } else {
            const std::uint32_t* c = indices + 3 * std::uint64_t(link.index);
            box = corner_box(vertices[c[0]], vertices[c[1]], vertices[c[2]]);
            for (std::uint32_t k = 1; k < link.count; ++k) {
              c += 3;
              box = box_union(box, corner_box(vertices[c[0]], vertices[c[1]], vertices[c[2]]));
            }
          }
          boxes[i] = box;
#endif
        }
      });
    }
  }
};

/// Arena bytes of the split bits of a round of M triangles in R roots (EmitTreeletsKernel).
template <class Device>
std::uint64_t split_bits_bytes(std::uint64_t m, std::uint64_t r) {
  return DeviceArena<Device>::template footprint<std::uint8_t>(split_bits_base(m, r));
}

/// Arena bytes stage 3b takes for a round of M triangles in R roots (beside stage 3a's
/// local geometry): the codes (which only the radix rule reads), the rooms (2M - R
/// nodes: range and link), the level tables, counts and offsets, and the segment buffer
/// at its largest (every corner its own vertex). The radix emission's split bits are
/// `split_bits_bytes`.
template <class Device>
std::uint64_t emission_round_bytes(std::uint64_t m, std::uint64_t r, bool codes = true) {
  using Arena = DeviceArena<Device>;
  const std::uint64_t room = 2 * m;
  return (codes ? Arena::template footprint<std::uint64_t>(m) : 0) + 2 * Arena::template footprint<NodeLink>(room) +
         Arena::template footprint<std::uint32_t>(r * treelet_level_words) +
         Arena::template footprint<std::uint32_t>(r) + Arena::template footprint<std::uint64_t>(r) +
         Arena::template footprint<std::uint32_t>(8 * room + 3 * m + 9 * m);
}

}  // namespace ooc
