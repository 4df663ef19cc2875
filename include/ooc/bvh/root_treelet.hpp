/// \file
/// Stage 1 of the out-of-core HLBVH emission (§5.2.1, Figure 5): the root treelet, the top
/// of the binary radix tree over the first n bits of the sorted Morton codes, emitted level
/// by level from the block descriptor with task queues for input and output nodes [GPM11].
///
/// The nodes live in one arena array in BFS order; a level's input queue is a contiguous
/// run of it and its output queue the run right after. Per input node [first, last] with
/// first and last codes a and b: when the node holds one primitive, or a and b agree on all
/// n bits, it is a leaf of the root treelet (stage 2 splits it further); otherwise its
/// split level l is the first bit plane where a and b differ, a binary search over level
/// l's splits finds the one inside (first, last], and its two children — ranges and codes
/// inherited from the node, the split index and the two codes around it — are written at
/// the output slots an exclusive scan of the inner flags gives (no atomics: the order, and
/// so the array, is the same on every device). The treelet has 2C + 1 nodes for C filled
/// descriptor cells.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/block_descriptor.hpp"
#include "ooc/bvh/tree.hpp"
#include "ooc/config.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/device/temp_storage.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/size.hpp"
#include "ooc/memory/traffic.hpp"

namespace ooc {

/// One node of the root treelet (40 bytes), with the codes at both ends of its range so
/// that a child's split level needs no code array.
struct TreeletNode {
  std::uint64_t first;       ///< First sorted primitive.
  std::uint64_t count;       ///< Primitives, at least 1.
  std::uint64_t first_code;  ///< codes[first].
  std::uint64_t last_code;   ///< codes[first + count - 1].
  std::uint32_t left;        ///< Left child (BFS index), or `bvh_no_node` for a treelet leaf.
  std::uint32_t right;       ///< Right child, or `bvh_no_node`.

  /// True when the node has no children in the treelet.
  bool is_leaf() const { return left == bvh_no_node; }
};

/// The root treelet on the host.
struct RootTreelet {
  std::vector<TreeletNode> nodes;     ///< BFS order, the root first (none for no codes).
  std::vector<std::uint32_t> leaves;  ///< Indices of the leaves in `nodes`, in BFS order (stage 2's first input queue).
};

/// What stage 1 did.
struct RootTreeletStats {
  std::uint64_t codes = 0;             ///< N.
  std::uint32_t root_bits = 0;         ///< n.
  std::uint64_t buckets = 0;           ///< Buckets the descriptor was filled in.
  std::uint64_t bucket_codes = 0;      ///< Codes a bucket.
  std::uint64_t cells = 0;             ///< Filled descriptor cells (inner treelet nodes).
  std::uint64_t descriptor_bytes = 0;  ///< Arena bytes of the descriptor.
  std::uint64_t nodes = 0;             ///< Treelet nodes (2 cells + 1).
  std::uint64_t leaves = 0;            ///< Treelet leaves (cells + 1).
  std::uint32_t levels = 0;            ///< Task-queue levels run (the treelet's depth + 1).
  TrafficCounts traffic;               ///< Bytes and transfers stage 1 moved.
};

namespace detail {

/// Loads 1 for an input-queue node that the descriptor splits.
struct LoadTreeletInner {
  const TreeletNode* queue;
  std::uint32_t root_bits;
  OOC_HD std::uint64_t operator()(std::uint64_t i) const {
    const TreeletNode& node = queue[i];
    // root_bits may be 0: the shift by 60 leaves nothing of a 60-bit code.
    const std::uint64_t differ = (node.first_code ^ node.last_code) >> (morton_code_bits - root_bits);
    return node.count >= 2 && differ != 0 ? 1u : 0u;
  }
};

/// Splits an inner node at its descriptor cell and writes its children at the output
/// slots `out_first + 2 * rank` and the next one; marks a leaf.
struct StoreTreeletChildren {
  TreeletNode* queue;
  TreeletNode* nodes;
  BlockDescriptorView descriptor;
  std::uint64_t out_first;  ///< BFS index of the output queue's first node.
  OOC_HD void operator()(std::uint64_t i, std::uint64_t rank, std::uint64_t inner) const {
    TreeletNode& node = queue[i];
    if (inner == 0) {
      node.left = node.right = bvh_no_node;
      return;
    }
    const std::uint64_t last = node.first + node.count - 1;
    const std::uint32_t level = morton_split_level(node.first_code ^ node.last_code);
    const SplitCell* cell = descriptor.find(level, node.first, last);
    OOC_ASSERT(cell != nullptr);
    const std::uint64_t s = cell->split;
    const std::uint64_t at = out_first + 2 * rank;
    nodes[at] = TreeletNode{node.first, s - node.first, node.first_code, cell->left_code, bvh_no_node, bvh_no_node};
    nodes[at + 1] = TreeletNode{s, last + 1 - s, cell->right_code, node.last_code, bvh_no_node, bvh_no_node};
    node.left = std::uint32_t(at);
    node.right = std::uint32_t(at + 1);
  }
};

/// Temporary bytes of the inner-flag scan over a queue of at most C + 1 nodes.
inline std::uint64_t treelet_scan_bytes(std::uint64_t cells) {
  return temp_alignment_slack + temp_array_bytes<std::uint64_t>(1) + tile_scan_levels_bytes<std::uint64_t>(cells + 1);
}

/// Arena bytes of the emission beside the descriptor for C cells: the 2C + 1 nodes and
/// the inner-flag scan over a queue of at most C + 1 nodes.
template <class Device>
std::uint64_t treelet_emission_bytes(std::uint64_t cells) {
  return arena_bytes<Device, TreeletNode>(2 * cells + 1) +
         arena_bytes<Device, unsigned char>(treelet_scan_bytes(cells));
}

}  // namespace detail

/// The free arena bytes `emit_root_treelet` of N codes needs when their descriptor fills
/// `cells` cells: the descriptor with the larger of a one-code bucket and the emission of
/// 2 cells + 1 nodes.
template <class Device>
std::uint64_t root_treelet_arena_bytes(std::uint64_t n, std::uint64_t cells, const BlockDescriptorConfig& config = {}) {
  if (n == 0) return 0;
  return detail::descriptor_bytes<Device>(n, config.root_bits) +
         std::max(detail::descriptor_bucket_bytes<Device>(1, n, config.root_bits),
                  detail::treelet_emission_bytes<Device>(cells));
}

/// The free arena bytes with which `emit_root_treelet` of any N codes succeeds (a full
/// descriptor: `descriptor_slots` cells).
template <class Device>
std::uint64_t root_treelet_min_arena_bytes(std::uint64_t n, const BlockDescriptorConfig& config = {}) {
  return root_treelet_arena_bytes<Device>(n, descriptor_slots(n, config.root_bits), config);
}

/// Stage 1 over the N sorted 60-bit `codes` in host memory: fills the block descriptor
/// bucket by bucket, emits the root treelet level by level and brings it to the host.
/// Everything it takes from the arena goes back before it returns. Throws
/// Stage1ArenaTooSmall when the arena's free bytes cannot hold it: before any work when
/// they cannot hold the descriptor and a one-code bucket (`block_descriptor_min_arena_bytes`,
/// a lower bound), else once the descriptor is filled, with the exact bytes these codes
/// need (`root_treelet_arena_bytes` of its cells; `root_treelet_min_arena_bytes` is enough
/// for any codes). Throws std::invalid_argument on unsorted codes, codes of more than 60
/// bits or N above `bvh_max_primitives`.
template <class Device>
RootTreelet emit_root_treelet(DeviceArena<Device>& arena, const std::uint64_t* codes, std::uint64_t n,
                              const BlockDescriptorConfig& config = {}, RootTreeletStats* stats_out = nullptr) {
  RootTreeletStats stats;
  stats.codes = n;
  stats.root_bits = config.root_bits;
  RootTreelet treelet;
  if (n > bvh_max_primitives)
    throw std::invalid_argument("ooc: stage 1: " + std::to_string(n) + " codes exceed the tree's " +
                                std::to_string(bvh_max_primitives) + " primitives");
  if (n == 0) {
    if (stats_out != nullptr) *stats_out = stats;
    return treelet;
  }
  const TrafficCounts before = arena.traffic().total();
  const std::uint64_t free = arena.free_bytes();
  auto too_small = [&](std::uint64_t need, const char* what) {
    return Stage1ArenaTooSmall("ooc: stage 1 of " + std::to_string(n) + " codes at root_bits " +
                                   std::to_string(config.root_bits) + " needs an arena of " + what + " " +
                                   std::to_string(need) + " free bytes (" + format_bytes(need) +
                                   ": block descriptor " + std::to_string(block_descriptor_bytes<Device>(n, config)) +
                                   " bytes), given " + std::to_string(free) + " bytes (" + format_bytes(free) + ")",
                               need, free);
  };
  const std::uint64_t least = block_descriptor_min_arena_bytes<Device>(n, config);
  if (least > free) throw too_small(least, "at least");
  ArenaScope<Device> scope(arena);
  // Step 1: the block descriptor (the buckets' buffers are gone when it returns).
  const BlockDescriptor descriptor = fill_block_descriptor(arena, scope, codes, n, config);
  stats.buckets = descriptor.buckets;
  stats.bucket_codes = descriptor.bucket_codes;
  stats.cells = descriptor.cell_count;
  stats.descriptor_bytes = block_descriptor_bytes<Device>(n, config);
  const std::uint64_t need = root_treelet_arena_bytes<Device>(n, descriptor.cell_count, config);
  if (need > free) throw too_small(need, "for these codes");

  // Step 2: the treelet, one task-queue level at a time; node 0 is the root.
  const std::uint64_t node_count = 2 * descriptor.cell_count + 1;
  auto nodes = scope.template allocate<TreeletNode>(node_count, "stage1.nodes");
  const std::uint64_t scan_bytes = detail::treelet_scan_bytes(descriptor.cell_count);
  auto temp = scope.template allocate<unsigned char>(scan_bytes, "stage1.temp");
  const TreeletNode root{0, n, codes[0], codes[n - 1], bvh_no_node, bvh_no_node};
  arena.upload(nodes, 0, &root, 1, "stage1.root");
  auto device = arena.counted_device("stage1.treelet");
  std::uint64_t queue_first = 0, queue_end = 1;
  while (queue_first < queue_end) {
    ++stats.levels;
    const std::uint64_t queue_size = queue_end - queue_first;
    TempCarver carver(temp.data);
    std::uint64_t* total = carver.template take<std::uint64_t>(1);
    TreeletNode* queue = nodes.data + queue_first;
    detail::tile_scan(device, queue_size, detail::LoadTreeletInner{queue, config.root_bits},
                      detail::StoreTreeletChildren{queue, nodes.data, descriptor.view(), queue_end}, Plus{},
                      std::uint64_t(0), carver.rest(), total,
                      detail::ScanLabels{"stage1.treelet.reduce", "stage1.treelet.emit", "stage1.treelet.single"});
    std::uint64_t inner = 0;
    device.copy_to_host(&inner, total, sizeof(inner));
    queue_first = queue_end;
    queue_end += 2 * inner;
    if (queue_end > node_count)
      throw std::logic_error("ooc: stage 1: the treelet outgrew the descriptor's " + std::to_string(node_count) +
                             " nodes");
  }
  if (queue_end != node_count)
    throw std::logic_error("ooc: stage 1: the treelet has " + std::to_string(queue_end) + " nodes, the descriptor " +
                           std::to_string(descriptor.cell_count) + " cells");

  // Step 3: the treelet to the host; its leaves are stage 2's first input queue.
  treelet.nodes.resize(node_count);
  arena.download(treelet.nodes.data(), nodes, "stage1.nodes");
  for (std::uint64_t i = 0; i < node_count; ++i)
    if (treelet.nodes[i].is_leaf()) treelet.leaves.push_back(std::uint32_t(i));
  stats.nodes = node_count;
  stats.leaves = treelet.leaves.size();
  stats.traffic = arena.traffic().total() - before;
  if (stats_out != nullptr) *stats_out = stats;
  return treelet;
}

}  // namespace ooc
