/// \file
/// The top-level quality step (issue 8): the nodes above the large roots, which stages 1
/// and 2 split at Morton bit planes (§5.2.1–§5.2.2), rebuilt by a full-sweep SAH over the
/// treelets, each treelet one primitive with its root's box and its triangle count. This
/// is the SAH-optimised top of HLBVH (Pantaleoni and Luebke 2010 [PL10]; Garanzha,
/// Pantaleoni and McAllister 2011 [GPM11] bin the SAH over their coarse Morton clusters
/// the same way): the top levels, whose boxes are the largest, decide most of a tree's
/// SAH cost, and Morton splits there cut across objects wherever a bit plane falls.
///
/// It runs on the host after stage 3b: there are only as many primitives as large roots
/// (N / threshold: 404 for 4M triangles at the paper's 16K), so the sweep costs far less
/// than one of the build's kernels, and the boxes it needs are the treelets' roots, which
/// the build has just written to the host. The treelets themselves are not touched: they
/// are renumbered in the order of the new top's leaves (left subtrees first), and their
/// triangle ranges in `triangle_ids` move with them, so the layout's rules hold (treelets
/// by first primitive, a node's left child over the lower primitives; hlbvh.hpp).
///
/// Deterministic: the splits depend only on the treelets' boxes and counts (ties go to the
/// split nearest the middle, then the lower axis and split; clusters of equal centre keep
/// treelet order).
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/bvh/treelet_sah.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

namespace detail {

/// A treelet as a primitive of the top-level SAH.
struct TopCluster {
  Aabb box;                    ///< The treelet root's box.
  double centre[3];            ///< Its centre, the sweep's sort key.
  std::uint64_t triangles;     ///< Triangles under it (the SAH's primitive count).
  std::uint32_t treelet;       ///< Its index before the rebuild.
};

/// Union of the clusters' boxes in [begin, end) (float min and max: exact, so the same in
/// any order, and equal to the refit of the Morton top).
inline Aabb top_clusters_box(const std::vector<TopCluster>& c, std::size_t begin, std::size_t end) {
  Aabb box = Aabb::empty();
  for (std::size_t i = begin; i < end; ++i) {
    box.grow(c[i].box.lo);
    box.grow(c[i].box.hi);
  }
  return box;
}

/// Sorts clusters [begin, end) by their centre on `axis`, then by treelet (a total order).
inline void sort_top_clusters(std::vector<TopCluster>& c, std::size_t begin, std::size_t end, int axis) {
  std::sort(c.begin() + std::ptrdiff_t(begin), c.begin() + std::ptrdiff_t(end),
            [axis](const TopCluster& a, const TopCluster& b) {
              return a.centre[axis] < b.centre[axis] || (a.centre[axis] == b.centre[axis] && a.treelet < b.treelet);
            });
}

/// The SAH split of clusters [begin, end) (at least two): the axis and the count of the
/// left part, minimising area(left) * triangles(left) + area(right) * triangles(right)
/// over every axis and every split of the sorted order; among equal costs the split
/// nearest the middle, then the lower axis and split (clusters with one box, whose splits
/// all cost the same, then halve instead of peeling one a level, which would make the top
/// as deep as they are many). Leaves the range sorted on that axis.
inline void split_top_clusters(std::vector<TopCluster>& c, std::size_t begin, std::size_t end,
                               std::vector<double>& right_cost, std::size_t& split) {
  const std::size_t n = end - begin;
  double best = 0.0;
  int best_axis = -1;
  std::size_t best_left = 1, best_imbalance = 0;
  right_cost.resize(n);
  for (int axis = 0; axis < 3; ++axis) {
    sort_top_clusters(c, begin, end, axis);
    Aabb right = Aabb::empty();
    std::uint64_t right_triangles = 0;
    for (std::size_t i = n; i-- > 1;) {  // right_cost[i]: clusters [i, n) on the right
      right.grow(c[begin + i].box.lo);
      right.grow(c[begin + i].box.hi);
      right_triangles += c[begin + i].triangles;
      right_cost[i] = sah::half_area(right) * double(right_triangles);
    }
    Aabb left = Aabb::empty();
    std::uint64_t left_triangles = 0;
    for (std::size_t i = 1; i < n; ++i) {  // clusters [0, i) on the left
      left.grow(c[begin + i - 1].box.lo);
      left.grow(c[begin + i - 1].box.hi);
      left_triangles += c[begin + i - 1].triangles;
      const double cost = sah::half_area(left) * double(left_triangles) + right_cost[i];
      const std::size_t imbalance = 2 * i > n ? 2 * i - n : n - 2 * i;
      if (best_axis < 0 || cost < best || (cost == best && imbalance < best_imbalance)) {
        best = cost;
        best_axis = axis;
        best_left = i;
        best_imbalance = imbalance;
      }
    }
  }
  if (best_axis != 2) sort_top_clusters(c, begin, end, best_axis);
  split = begin + best_left;
}

}  // namespace detail

/// Rebuilds the top of `h` by SAH over its treelets (see the file comment): new top boxes
/// and links in BFS order, the treelets renumbered in the order of the new top's leaves,
/// `triangle_ids` permuted to match. Nothing to do for fewer than two treelets (the top
/// is then the treelet's root alone, and the build refits it as usual). The
/// treelet segments stay where they are (each keeps its offset); host memory: the new top
/// and one copy of `triangle_ids`.
inline void rebuild_top_sah(Hlbvh& h) {
  const std::size_t k = h.treelets.size();
  if (k < 2) return;
  std::vector<detail::TopCluster> c(k);
  for (std::size_t t = 0; t < k; ++t) {
    const Aabb box = h.treelet(t).boxes[0];
    c[t].box = box;
    for (int a = 0; a < 3; ++a) c[t].centre[a] = 0.5 * (double(box.lo[a]) + double(box.hi[a]));
    c[t].triangles = h.treelets[t].triangle_count;
    c[t].treelet = std::uint32_t(t);
  }

  // Breadth first: a node's children take the next two slots, the left one over the lower
  // part of its range; a range of one cluster is a leaf, the treelet at that position of
  // the final order (a parent only reorders its own range, before its children are made).
  struct Task {
    std::size_t begin, end;
    std::uint32_t node;
  };
  std::vector<Aabb> boxes{detail::top_clusters_box(c, 0, k)};
  std::vector<NodeLink> links{NodeLink{0, 0}};
  boxes.reserve(2 * k - 1);
  links.reserve(2 * k - 1);
  std::vector<Task> tasks{Task{0, k, 0}};
  std::vector<double> right_cost;
  for (std::size_t next = 0; next < tasks.size(); ++next) {
    const Task task = tasks[next];
    std::size_t split = 0;
    detail::split_top_clusters(c, task.begin, task.end, right_cost, split);
    const std::uint32_t left = std::uint32_t(links.size());
    links[task.node] = NodeLink{left, 0};
    const std::size_t ranges[2][2] = {{task.begin, split}, {split, task.end}};
    for (int side = 0; side < 2; ++side) {
      const std::size_t b = ranges[side][0], e = ranges[side][1];
      boxes.push_back(detail::top_clusters_box(c, b, e));
      if (e - b == 1) {
        links.push_back(NodeLink{std::uint32_t(b), hlbvh_treelet_link});
      } else {
        links.push_back(NodeLink{0, 0});
        tasks.push_back(Task{b, e, left + std::uint32_t(side)});
      }
    }
  }

  // Treelet j of the new order is c[j]; its triangles move to the next free positions.
  std::vector<TreeletSegment> treelets(k);
  TriangleIds ids(h.triangle_ids.size());
  std::uint64_t first = 0;
  for (std::size_t j = 0; j < k; ++j) {
    const TreeletSegment& old = h.treelets[c[j].treelet];
    treelets[j] = old;
    treelets[j].first_primitive = first;
    std::copy_n(h.triangle_ids.begin() + std::ptrdiff_t(old.first_primitive), old.triangle_count,
                ids.begin() + std::ptrdiff_t(first));
    first += old.triangle_count;
  }
  h.top_boxes = std::move(boxes);
  h.top_links = std::move(links);
  h.treelets = std::move(treelets);
  h.triangle_ids = std::move(ids);
}

}  // namespace ooc
