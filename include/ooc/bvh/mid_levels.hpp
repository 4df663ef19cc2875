/// \file
/// Stage 2 of the out-of-core HLBVH emission (§5.2.2, Figure 6): the mid-level nodes,
/// emitted level by level (task queues [GPM11]) from the leaves of the root treelet with
/// an out-of-core binary search over the Morton codes.
///
/// The codes are cut into pages of P codes and the first and last code of each page are
/// sampled into the arena, where they stay for the whole stage. Per level, the input
/// queue goes up; kernel 1 finds, per node, the page of its split by a binary search over
/// the samples; when the split falls at the start of a page the samples hold both codes
/// around it and the node is done. Kernel 2 runs under the round driver (§4): each node
/// that still needs its page requests it, and a binary search inside the page finds the
/// exact split and the two codes around it. The results come down, and the host makes the
/// children: those with more than the threshold of primitives (the page size by default)
/// form the next input queue, the others are large roots, split in-core in stage 3.
///
/// The split rule is the reference builder's (reference_builder.hpp): the first index
/// whose code has the highest bit where the node's first and last codes differ, or the
/// middle when they are equal (no page needed either).
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/block_descriptor.hpp"
#include "ooc/bvh/root_treelet.hpp"
#include "ooc/bvh/tree.hpp"
#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/paged_array.hpp"
#include "ooc/memory/round_driver.hpp"
#include "ooc/memory/traffic.hpp"

namespace ooc {

/// Options of stage 2.
struct MidLevelConfig {
  /// Codes per page (§7: 16K), a power of two.
  std::uint32_t page_elements = default_page_elements;
  /// A node of more primitives than this is split here; the others become large roots.
  /// 0 = the page size (§5.2.2: "this threshold to be equal the page size"). Raised to the
  /// leaf size when below it.
  std::uint64_t threshold = 0;
  /// Largest leaf of the tree (a node this small is never split).
  std::uint32_t leaf_size = 1;
  /// How the round driver pages the codes.
  PagingConfig paging = {};
};

/// The top of the tree after stage 2: every node of more than the threshold of
/// primitives, and the large roots below them.
struct TopTree {
  /// Nodes, the root first; an inner node's children are adjacent (left, right). Large
  /// roots are leaves here.
  std::vector<TreeletNode> nodes;
  /// Indices in `nodes` of the large roots, in the order they were found.
  std::vector<std::uint32_t> large_roots;
};

/// What stage 2 did.
struct MidLevelStats {
  std::uint64_t levels = 0;          ///< Task-queue levels run.
  std::uint64_t nodes_split = 0;     ///< Nodes split in stage 2.
  std::uint64_t page_searches = 0;   ///< Of which needed a page of codes (the others: duplicates or a page start).
  std::uint64_t rounds = 0;          ///< Round-driver launches.
  std::uint64_t pages_uploaded = 0;  ///< Code pages uploaded.
  std::uint64_t threshold = 0;       ///< The threshold used.
  TrafficCounts traffic;             ///< Bytes and transfers of the stage.
};

/// Where one node's split is, as stage 2 finds it.
struct MidLevelSplit {
  std::uint64_t split;       ///< First primitive of the right child.
  std::uint64_t left_code;   ///< codes[split - 1].
  std::uint64_t right_code;  ///< codes[split].
  std::uint64_t page;        ///< Page kernel 2 searched for the split, or `mid_level_no_page` when the samples settled it.
};

/// `MidLevelSplit::page` of a split the samples settle.
inline constexpr std::uint64_t mid_level_no_page = ~std::uint64_t(0);

namespace detail {

/// Kernel 1: per queue node, the page of its split from the page samples; a split at a
/// page start, or a node of equal codes, is settled here.
struct FindSplitPageKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const TreeletNode* queue;      ///< Input nodes (at least 2 primitives each).
  const std::uint64_t* samples;  ///< Per page: its first code, then its last code.
  MidLevelSplit* splits;         ///< Out, one per node.
  std::uint64_t nodes;           ///< Queue length.
  std::uint32_t page_shift;      ///< log2 of the codes per page.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= nodes) return;
      const TreeletNode node = queue[i];
      const std::uint64_t last = node.first + node.count - 1;
      MidLevelSplit out{0, node.first_code, node.first_code, mid_level_no_page};
      if (node.first_code == node.last_code) {
        out.split = node.first + node.count / 2;  // duplicate codes: by count (docs/BVH.md)
        splits[i] = out;
        return;
      }
      const std::uint64_t bit = std::uint64_t(1) << (63 - count_leading_zeros64(node.first_code ^ node.last_code));
      // The first page q whose last code inside the node has the bit: for the node's last
      // page that code is node.last_code (set), else the page's last sample.
      std::uint64_t lo = node.first >> page_shift, hi = last >> page_shift;
      while (lo < hi) {
        const std::uint64_t mid = lo + (hi - lo) / 2;
        if (samples[2 * mid + 1] & bit)
          hi = mid;
        else
          lo = mid + 1;
      }
      const std::uint64_t start = lo << page_shift;
      if (start > node.first && (samples[2 * lo] & bit) != 0) {
        out.split = start;  // at the page start: both codes are samples (node 5 of Figure 6)
        out.left_code = samples[2 * (lo - 1) + 1];
        out.right_code = samples[2 * lo];
      } else {
        out.page = lo;
      }
      splits[i] = out;
    });
  }
};

/// Kernel 2, under the round driver: a node whose split is inside page `page` searches
/// it there (binary search; the page has the codes on both sides of the split).
struct FindSplitInPageKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const TreeletNode* queue;       ///< Input nodes.
  MidLevelSplit* splits;          ///< In: kernel 1's pages; out: the splits.
  PagedView<std::uint64_t> codes;  ///< The codes, paged.
  std::uint32_t* status;          ///< Round-driver flags.
  std::uint64_t nodes;            ///< Queue length.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= nodes || status[i] == 0) return;
      MidLevelSplit out = splits[i];
      if (out.page == mid_level_no_page) {
        status[i] = 0;
        return;
      }
      const TreeletNode node = queue[i];
      const std::uint64_t last = node.first + node.count - 1;
      const std::uint64_t page_first = out.page << codes.page_shift;
      const std::uint64_t page_last = page_first + (std::uint64_t(1) << codes.page_shift) - 1;
      const std::uint32_t thread = std::uint32_t(i);
      const std::uint64_t* base = codes.locate(block, page_first, thread);
      if (base == nullptr) return;  // requested; run again next round
      const std::uint64_t bit = std::uint64_t(1) << (63 - count_leading_zeros64(node.first_code ^ node.last_code));
      // The first index in [lo, hi] with the bit (hi has it: see kernel 1).
      std::uint64_t lo = node.first + 1 > page_first ? node.first + 1 : page_first;
      std::uint64_t hi = last < page_last ? last : page_last;
      while (lo < hi) {
        const std::uint64_t mid = lo + (hi - lo) / 2;
        if (base[mid - page_first] & bit)
          hi = mid;
        else
          lo = mid + 1;
      }
      out.split = lo;
      out.left_code = base[lo - 1 - page_first];
      out.right_code = base[lo - page_first];
      splits[i] = out;  // `page` stays: the host counts the searches
      status[i] = 0;
    });
  }
};

}  // namespace detail

/// Free arena bytes stage 2 needs for a level of `queue` nodes over N codes: the samples,
/// the queue and its splits, the round driver's flags, and a codes array with one slot.
template <class Device>
std::uint64_t mid_level_arena_bytes(std::uint64_t n, std::uint64_t queue, std::uint32_t page_elements) {
  using Arena = DeviceArena<Device>;
  const std::uint64_t pages = (n + page_elements - 1) / page_elements;
  return Arena::template footprint<std::uint64_t>(2 * (pages > 0 ? pages : 1)) +
         Arena::template footprint<TreeletNode>(queue) + Arena::template footprint<MidLevelSplit>(queue) +
         RoundDriver<Device>::arena_bytes(queue) + PagedArray<std::uint64_t, Device>::arena_bytes(n, page_elements, 1);
}

/// Stage 2 over the N sorted `codes` (host), from the root treelet of stage 1 (its root
/// alone when stage 1 was skipped): cuts the treelet at the threshold, then splits every
/// node above it level by level. Throws BuildArenaTooSmall (with the bytes needed) when a
/// level does not fit, std::invalid_argument on a bad page size.
template <class Device>
TopTree emit_mid_levels(DeviceArena<Device>& arena, const std::uint64_t* codes, std::uint64_t n,
                        const RootTreelet& stage1, const MidLevelConfig& config = {}, MidLevelStats* stats_out = nullptr) {
  MidLevelStats stats;
  const std::uint32_t p = config.page_elements;
  if (p == 0 || (p & (p - 1)) != 0)
    throw std::invalid_argument("ooc: stage 2: page size " + std::to_string(p) + " is not a power of two");
  std::uint64_t threshold = config.threshold == 0 ? p : config.threshold;
  if (threshold < config.leaf_size) threshold = config.leaf_size;
  stats.threshold = threshold;
  TopTree top;
  if (n == 0) {
    if (stats_out != nullptr) *stats_out = stats;
    return top;
  }
  if (stage1.nodes.empty()) throw std::invalid_argument("ooc: stage 2: stage 1 gave no root");
  const TrafficCounts before = arena.traffic().total();

  // Cut the root treelet: nodes above the threshold stay (stage 1's leaves among them
  // are stage 2's first queue), the others are large roots and lose their subtrees.
  std::vector<std::uint32_t> queue;  // indices in top.nodes still to split
  {
    std::vector<std::uint32_t> from{0};  // stage-1 index of each top node
    top.nodes.push_back(stage1.nodes[0]);
    for (std::size_t i = 0; i < top.nodes.size(); ++i) {
      TreeletNode& node = top.nodes[i];
      const TreeletNode& src = stage1.nodes[from[i]];
      node.left = node.right = bvh_no_node;
      if (node.count <= threshold) {
        top.large_roots.push_back(std::uint32_t(i));
      } else if (src.is_leaf()) {
        queue.push_back(std::uint32_t(i));
      } else {
        node.left = std::uint32_t(top.nodes.size());
        node.right = node.left + 1;
        top.nodes.push_back(stage1.nodes[src.left]);
        top.nodes.push_back(stage1.nodes[src.right]);
        from.push_back(src.left);
        from.push_back(src.right);
      }
    }
  }

  ArenaScope<Device> scope(arena);
  std::uint32_t page_shift = 0;
  while ((1u << page_shift) < p) ++page_shift;
  const std::uint64_t pages = (n + p - 1) / p;
  if (!queue.empty()) {
    const std::uint64_t need = mid_level_arena_bytes<Device>(n, queue.size(), p);
    if (need > arena.free_bytes())
      throw BuildArenaTooSmall("ooc: stage 2 needs " + std::to_string(need) + " free arena bytes (" +
                                   format_bytes(need) + ") for its first level of " + std::to_string(queue.size()) +
                                   " nodes, given " + std::to_string(arena.free_bytes()),
                               need, arena.free_bytes());
  }
  // The page samples: first and last code of each page (host reads, one upload).
  std::vector<std::uint64_t> host_samples(2 * pages);
  for (std::uint64_t q = 0; q < pages; ++q) {
    host_samples[2 * q] = codes[q * p];
    host_samples[2 * q + 1] = codes[(q + 1) * p < n ? (q + 1) * p - 1 : n - 1];
  }
  auto samples = scope.template allocate<std::uint64_t>(2 * pages, "stage2.samples");
  if (!queue.empty()) arena.upload(samples, 0, host_samples.data(), host_samples.size(), "stage2.samples");
  RoundDriver<Device> driver(arena, config.paging);

  std::vector<TreeletNode> level_nodes;
  std::vector<MidLevelSplit> splits;
  while (!queue.empty()) {
    ++stats.levels;
    const std::uint64_t m = queue.size();
    const std::uint64_t need = mid_level_arena_bytes<Device>(n, m, p) -
                               DeviceArena<Device>::template footprint<std::uint64_t>(2 * pages);
    if (need > arena.free_bytes())
      throw BuildArenaTooSmall("ooc: stage 2 needs " + std::to_string(need) + " more free arena bytes (" +
                                   format_bytes(need) + ") for a level of " + std::to_string(m) + " nodes, given " +
                                   std::to_string(arena.free_bytes()),
                               need, arena.free_bytes());
    ArenaScope<Device> level_scope(arena);
    level_nodes.resize(m);
    for (std::uint64_t i = 0; i < m; ++i) level_nodes[i] = top.nodes[queue[i]];
    auto queue_dev = level_scope.template allocate<TreeletNode>(m, "stage2.queue");
    auto splits_dev = level_scope.template allocate<MidLevelSplit>(m, "stage2.splits");
    arena.upload(queue_dev, 0, level_nodes.data(), m, "stage2.queue");
    arena.device().launch("stage2.find_page", blocks_for(m, detail::FindSplitPageKernel::block_threads),
                          detail::FindSplitPageKernel{queue_dev.data, samples.data, splits_dev.data, m, page_shift});
    {
      // The codes, paged with the room left (beside the driver's flags).
      const std::uint64_t budget = arena.free_bytes() - RoundDriver<Device>::arena_bytes(m);
      const std::uint64_t slots = PagedArray<std::uint64_t, Device>::slots_for_budget(budget, n, p);
      PagedArray<std::uint64_t, Device> paged(arena, const_cast<std::uint64_t*>(codes), n, slots, p, "codes");
      const PagingStats run = driver.run(
          "stage2.search", m,
          [&](const PagingRound& round) {
            arena.device().launch(round.label, blocks_for(m, detail::FindSplitInPageKernel::block_threads),
                                  detail::FindSplitInPageKernel{queue_dev.data, splits_dev.data, paged.view(),
                                                                round.status.data, m});
          },
          paged);
      stats.rounds += run.rounds;
      stats.pages_uploaded += run.pages_uploaded;
    }
    splits.resize(m);
    arena.download(splits.data(), splits_dev, "stage2.splits");

    // The children: above the threshold, the next queue; else large roots.
    std::vector<std::uint32_t> next;
    for (std::uint64_t i = 0; i < m; ++i) {
      const MidLevelSplit& s = splits[i];
      const TreeletNode node = level_nodes[i];
      if (!(s.split > node.first && s.split < node.first + node.count))
        throw std::logic_error("ooc: stage 2: split " + std::to_string(s.split) + " outside its node");
      stats.page_searches += s.page != mid_level_no_page ? 1 : 0;
      const std::uint32_t left = std::uint32_t(top.nodes.size());
      top.nodes[queue[i]].left = left;
      top.nodes[queue[i]].right = left + 1;
      top.nodes.push_back(
          TreeletNode{node.first, s.split - node.first, node.first_code, s.left_code, bvh_no_node, bvh_no_node});
      top.nodes.push_back(TreeletNode{s.split, node.first + node.count - s.split, s.right_code, node.last_code,
                                      bvh_no_node, bvh_no_node});
      for (std::uint32_t c = left; c < left + 2; ++c)
        (top.nodes[c].count > threshold ? next : top.large_roots).push_back(c);
    }
    stats.nodes_split += m;
    queue.swap(next);
  }
  stats.traffic = arena.traffic().total() - before;
  if (stats_out != nullptr) *stats_out = stats;
  return top;
}

}  // namespace ooc
