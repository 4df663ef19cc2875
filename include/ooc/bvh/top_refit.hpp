/// \file
/// The last step of the out-of-core HLBVH emission (§5.2.3 "HLBVH Top-levels Refitting"):
/// the boxes of the top nodes (stages 1–2), refit bottom-up once every treelet is built.
/// The top links live in the arena; the treelets' root boxes stay on the host and come
/// up through paging, upon request, as the leaves of each level ask for them. Level by
/// level from the deepest, one round-driver run a level: a large root takes its
/// treelet's root box, an inner node the union of its children's (exact min/max, so the
/// bits equal any other refit's).
#pragma once

#include <cstdint>
#include <vector>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/paged_array.hpp"
#include "ooc/memory/round_driver.hpp"
#include "ooc/memory/traffic.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

namespace detail {

/// Kernel, under the round driver: the boxes of top nodes [first, first + nodes).
struct TopRefitKernel {
  static constexpr std::uint32_t block_threads = 128;  ///< Threads per block.
  const NodeLink* links;          ///< Every top node's link.
  Aabb* boxes;                    ///< Every top node's box (deeper levels already refit).
  PagedView<Aabb> root_boxes;     ///< Per treelet, its root box (host, paged).
  std::uint32_t* status;          ///< Round-driver flags.
  std::uint64_t first;            ///< The level's first node.
  std::uint64_t nodes;            ///< The level's nodes.
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t k = block.global_thread(t);
      if (k >= nodes || status[k] == 0) return;
      const std::uint64_t i = first + k;
      const NodeLink link = links[i];
      Aabb box = Aabb::empty();
      if (link.is_treelet()) {
        if (!root_boxes.read(block, link.index, std::uint32_t(k), box)) return;
      } else {
        box.grow(boxes[link.index]);
        box.grow(boxes[link.index + 1]);
      }
      boxes[i] = box;
      status[k] = 0;
    });
  }
};

}  // namespace detail

/// Arena bytes the top refit needs for T top nodes over K treelets with one page slot.
template <class Device>
std::uint64_t top_refit_arena_bytes(std::uint64_t top_nodes, std::uint64_t treelets, std::uint32_t page_elements) {
  using Arena = DeviceArena<Device>;
  return Arena::template footprint<NodeLink>(top_nodes) + Arena::template footprint<Aabb>(top_nodes) +
         RoundDriver<Device>::arena_bytes(top_nodes) + PagedArray<Aabb, Device>::arena_bytes(treelets, page_elements, 1);
}

/// What the top refit did.
struct TopRefitStats {
  std::uint64_t levels = 0;          ///< Levels refit.
  std::uint64_t rounds = 0;          ///< Round-driver launches.
  std::uint64_t pages_uploaded = 0;  ///< Root-box pages uploaded.
  TrafficCounts traffic;             ///< Bytes and transfers.
};

/// Refits `top_boxes` (resized to the links) of the top tree `top_links` (BFS order, the
/// root first, children adjacent) from the treelets' `root_boxes`. Throws ArenaOverflow
/// when `top_refit_arena_bytes` are not free.
template <class Device>
void refit_top_nodes(DeviceArena<Device>& arena, const std::vector<NodeLink>& top_links, std::vector<Aabb>& root_boxes,
                     std::vector<Aabb>& top_boxes, std::uint32_t page_elements, const PagingConfig& paging = {},
                     TopRefitStats* stats_out = nullptr) {
  TopRefitStats stats;
  const TrafficCounts before = arena.traffic().total();
  const std::uint64_t t = top_links.size();
  top_boxes.assign(t, Aabb::empty());
  if (t > 0) {
    // Levels of the BFS order: a level's children form the next level, in order.
    std::vector<std::uint64_t> level_start{0};
    std::uint64_t begin = 0, end = 1;
    while (begin < end) {
      std::uint64_t next = end;
      for (std::uint64_t i = begin; i < end; ++i) next += top_links[i].is_inner() ? 2 : 0;
      level_start.push_back(end);
      begin = end;
      end = next;
    }
    ArenaScope<Device> scope(arena);
    auto links = scope.template allocate<NodeLink>(t, "refit.links");
    auto boxes = scope.template allocate<Aabb>(t, "refit.boxes");
    arena.upload(links, 0, top_links.data(), t, "refit.links");
    const std::uint64_t widest = t;
    const std::uint64_t budget = arena.free_bytes() > RoundDriver<Device>::arena_bytes(widest)
                                     ? arena.free_bytes() - RoundDriver<Device>::arena_bytes(widest)
                                     : 0;
    std::uint64_t slots = PagedArray<Aabb, Device>::slots_for_budget(budget, root_boxes.size(), page_elements);
    slots = slots == 0 ? 1 : slots;
    PagedArray<Aabb, Device> paged(arena, root_boxes.data(), root_boxes.size(), slots, page_elements, "root_boxes");
    RoundDriver<Device> driver(arena, paging);
    for (std::size_t l = level_start.size() - 1; l-- > 0;) {
      const std::uint64_t first = level_start[l], nodes = level_start[l + 1] - first;
      ++stats.levels;
      const PagingStats run = driver.run(
          "refit.level", nodes,
          [&](const PagingRound& round) {
            arena.device().launch(round.label, blocks_for(nodes, detail::TopRefitKernel::block_threads),
                                  detail::TopRefitKernel{links.data, boxes.data, paged.view(), round.status.data,
                                                         first, nodes});
          },
          paged);
      stats.rounds += run.rounds;
      stats.pages_uploaded += run.pages_uploaded;
    }
    arena.download(top_boxes.data(), boxes, "refit.boxes");
  }
  stats.traffic = arena.traffic().total() - before;
  if (stats_out != nullptr) *stats_out = stats;
}

}  // namespace ooc
