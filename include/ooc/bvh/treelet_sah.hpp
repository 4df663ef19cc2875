/// \file
/// The in-core quality step of stage 3b (issue 8): a large root's treelet built by binned
/// SAH instead of the radix rule. During 3b the whole treelet — its triangles' local
/// geometry from stage 3a — lies in the arena, so a top-down binned SAH builder (Wald,
/// "On fast Construction of SAH-based Bounding Volume Hierarchies", 2007) can reorder the
/// root's triangles freely: the root's range of sorted positions stays where the Morton
/// order put it (the top tree does not change), only the order inside it does.
///
/// One block a root emits in BFS order with the task queues of EmitTreeletsKernel
/// (`emit_treelet_levels`); a thread splits each node of the level it takes, serially:
/// the node's box and centroid bounds, `bins` bins an axis over the centroids, a sweep
/// for the least
///
///   cost = A(left) * n(left) + A(right) * n(right)          (A: half surface area)
///
/// (the first least in (axis, bin) order; min(bins, n) bins for a node of n triangles), a
/// stable partition of the node's positions.
/// A node of at most `leaf_size` triangles stays a leaf when n * A(node) <= A(node) + cost
/// (inner nodes and triangles cost 1, as `sah_cost`). Without a split of both sides
/// non-empty (every centroid in one bin) the node splits by count at its middle, as the
/// radix rule does for equal codes; so it does once its depth nears `treelet_max_levels`,
/// which bounds the levels whatever the geometry. Every step is serial per node and
/// exact in its order, so the tree does not depend on threads or schedule; the reference
/// (treelet_sah_reference.hpp) rebuilds the same tree recursively on the host.
///
/// With `radix_below` > 0 a node of fewer triangles splits by the radix rule instead
/// (`detail::treelet_split` over its Morton codes, a leaf at `leaf_size`): the stable
/// partitions keep each node's triangles in Morton order, so below the SAH levels the
/// treelet is the radix tree of each SAH node's triangles. Binning costs a pass over a
/// node's triangles a level, the radix split a binary search, so this trades the SAH of
/// the small nodes, where Morton splits are close to it, for most of the step's time
/// (docs/TRADEOFFS.md measures both).
///
/// The kernel leaves the permutation in `order` (local triangle at each position) and
/// rewrites the local indices in that order, so the refit (RefitTreeletsKernel) and the
/// segment layout are those of the radix treelets.
#pragma once

#include <cstdint>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/bvh/treelet_emission.hpp"
#include "ooc/config.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/scene/aabb.hpp"

namespace ooc {

/// Most SAH bins an axis (the per-thread bin storage is sized for it).
inline constexpr std::uint32_t treelet_sah_max_bins = 64;

/// The numbers both the kernel and the host reference compute, written once so that
/// both round alike: areas and centroids in double (a box of extent 1e30 has an area of
/// 1e60, beyond float), the bin of a centroid.
namespace sah {

/// Half the surface area of `box`, in double (0 for an empty box).
OOC_HD inline double half_area(const Aabb& box) {
  if (box.is_empty()) return 0.0;
  const double dx = double(box.hi.x) - box.lo.x, dy = double(box.hi.y) - box.lo.y, dz = double(box.hi.z) - box.lo.z;
  return dx * dy + dy * dz + dz * dx;
}

/// A box the SAH grows only to measure: plain min and max (one instruction each), not
/// `Aabb::grow`'s ordering of -0 before +0, since an extent hi - lo is the same for
/// either zero, and so is every area; `half_area` equals `half_area(Aabb)` of the box
/// grown by `Aabb::grow` over the same boxes. Trivial (no initializers), so that a
/// thread's bins cost nothing until used; start from `empty()`.
struct Extent {
  float lo[3];  ///< Least corner.
  float hi[3];  ///< Greatest corner.

  /// The empty extent.
  OOC_HD static Extent empty() {
    const float inf = __builtin_huge_valf();
    return Extent{{inf, inf, inf}, {-inf, -inf, -inf}};
  }

  /// Grows over `b`.
  OOC_HD void grow(const Aabb& b) {
    lo[0] = b.lo.x < lo[0] ? b.lo.x : lo[0];
    lo[1] = b.lo.y < lo[1] ? b.lo.y : lo[1];
    lo[2] = b.lo.z < lo[2] ? b.lo.z : lo[2];
    hi[0] = b.hi.x > hi[0] ? b.hi.x : hi[0];
    hi[1] = b.hi.y > hi[1] ? b.hi.y : hi[1];
    hi[2] = b.hi.z > hi[2] ? b.hi.z : hi[2];
  }
  /// Grows over `e`.
  OOC_HD void grow(const Extent& e) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = e.lo[a] < lo[a] ? e.lo[a] : lo[a];
      hi[a] = e.hi[a] > hi[a] ? e.hi[a] : hi[a];
    }
  }
  /// Half the surface area, by `sah::half_area` (0 when empty).
  OOC_HD double half_area() const { return sah::half_area(Aabb{{lo[0], lo[1], lo[2]}, {hi[0], hi[1], hi[2]}}); }
};

/// Twice the centroid of `box` along `axis` (lo + hi: no halving, no rounding to float).
OOC_HD inline double centroid2(const Aabb& box, int axis) { return double(box.lo[axis]) + double(box.hi[axis]); }

/// Centroid bounds along one axis of a node, and the scale that maps them to bins.
struct AxisBins {
  double lo = 0.0;     ///< Least centroid (x2).
  double scale = 0.0;  ///< bins / extent; 0 when the extent is 0 (the axis cannot split).
};

/// The bin of centroid (x2) `c` along an axis of `bins` bins.
OOC_HD inline std::uint32_t bin_of(double c, const AxisBins& axis, std::uint32_t bins) {
  const double k = (c - axis.lo) * axis.scale;
  return k >= double(bins - 1) ? bins - 1 : (k > 0.0 ? std::uint32_t(k) : 0u);
}

/// The scale of an axis whose centroids (x2) span [lo, hi].
OOC_HD inline AxisBins axis_bins(double lo, double hi, std::uint32_t bins) {
  AxisBins a;
  a.lo = lo;
  a.scale = hi > lo ? double(bins) / (hi - lo) : 0.0;
  return a;
}

/// The cost of a split: A(left) * n(left) + A(right) * n(right).
OOC_HD inline double split_cost(double left_area, std::uint32_t left_count, double right_area,
                                std::uint32_t right_count) {
  return left_area * double(left_count) + right_area * double(right_count);
}

/// Bins a node of `count` triangles uses: no more than it has triangles (a small node
/// gains nothing from empty bins, and sweeps fewer).
OOC_HD inline std::uint32_t bins_for(std::uint32_t bins, std::uint64_t count) {
  return count < bins ? std::uint32_t(count) : bins;
}

/// Smallest L with 2^L >= count (0 for count <= 1).
OOC_HD inline std::uint32_t ceil_log2(std::uint64_t count) {
  return count <= 1 ? 0u : 64u - std::uint32_t(count_leading_zeros64(count - 1));
}

/// True when a node at BFS depth `depth` over `count` triangles must split by count: the
/// halvings left would otherwise not fit in `treelet_max_levels` levels.
OOC_HD inline bool must_halve(std::uint32_t depth, std::uint64_t count) {
  return depth + ceil_log2(count) + 1 >= treelet_max_levels;
}

/// Whether a node of `count` triangles and half area `area`, whose best split costs
/// `split_cost`, is cheaper as a leaf (`leaf_size` allowing).
OOC_HD inline bool leaf_is_cheaper(std::uint64_t count, std::uint32_t leaf_size, double area, double split_cost) {
  return count <= leaf_size && double(count) * area <= area + split_cost;
}

}  // namespace sah

/// Kernel: block r emits the binned-SAH treelet of root r of the round (see the file
/// comment) into its room, in the format of EmitTreeletsKernel (ranges, links, level
/// table, node count), and permutes the root's local indices into the treelet's order.
///
/// Everything a split reads lies by position, moved with the permutation: each
/// triangle's box, its local index and (with radix levels) its code. A level's passes so
/// read their nodes' ranges in order rather than gather through the permutation, and a
/// radix split searches the codes as EmitTreeletsKernel does.
struct SahTreeletsKernel {
  static constexpr std::uint32_t block_threads = 64;  ///< Threads per block.
  static constexpr std::uint32_t items = 2;           ///< Nodes a thread per scan.
  /// Shared storage: the inner-flag scan.
  struct Shared {
    BlockScanStorage<std::uint32_t, block_threads> scan;  ///< Inner nodes a thread, then their output rank.
  };
  const std::uint32_t* first_slot;  ///< R + 1: root r's triangles are slots [first_slot[r], first_slot[r + 1]).
  std::uint32_t* local_indices;     ///< 3 a slot (stage 3a); out: in the treelet's order.
  const Vec3f* local_vertices;      ///< The round's vertices (stage 3a).
  const std::uint32_t* vertex_base;  ///< R + 1: root r's first vertex.
  Aabb* boxes;                      ///< Scratch, a slot: the box of the triangle at each position.
  Aabb* side_boxes;                 ///< Scratch, a slot: a partition's right side.
  std::uint32_t* order;             ///< Out, a slot: the local triangle at each position of its root.
  std::uint32_t* scratch;           ///< Scratch, 3 a slot: a partition's right side, then the index permutation.
  NodeLink* ranges;                 ///< Room: per node its (first position, count).
  NodeLink* links;                  ///< Room: the nodes' links.
  std::uint32_t* level_table;       ///< Out: `treelet_level_words` a root.
  std::uint32_t* node_count;        ///< Out: nodes of each treelet.
  std::uint32_t leaf_size;          ///< Most triangles a leaf.
  std::uint32_t bins;               ///< Bins an axis, 2 to `treelet_sah_max_bins`.
  /// Nodes of fewer triangles split by the radix rule over `codes` (0: none do).
  std::uint32_t radix_below;
  /// A slot: the Morton code at each position, moved with the permutation (with radix
  /// levels only; the round's codes, in place). Inside a node the positions keep the
  /// order of the local triangles (every partition above it was stable), so its codes are
  /// sorted, as the radix rule needs.
  std::uint64_t* codes;
  std::uint64_t* side_codes;  ///< Scratch, a slot: a partition's right side (with radix levels).

  /// A root's arrays by position (see the members of the same names).
  struct RootView {
    Aabb* boxes;
    Aabb* side_boxes;
    std::uint32_t* order;
    std::uint32_t* side_order;
    std::uint64_t* codes;
    std::uint64_t* side_codes;
  };

  /// Splits node [first, first + count) of a root's positions (count >= 2) at depth
  /// `depth`: returns the count of its left child after partitioning the positions, or 0
  /// when the node stays a leaf.
  OOC_HD std::uint32_t split_node(const RootView& v, std::uint32_t first, std::uint32_t count,
                                  std::uint32_t depth) const {
    if (sah::must_halve(depth, count)) return count <= leaf_size ? 0u : count / 2;
    if (count < radix_below)
      return count <= leaf_size ? 0u : std::uint32_t(detail::treelet_split(v.codes, first, count)) - first;
    const std::uint32_t bins = sah::bins_for(this->bins, count);
    const Aabb* box = v.boxes + first;
    // The centroid bounds; the node's box is the union of its bins along any axis.
    double clo[3], chi[3];
    for (int a = 0; a < 3; ++a) clo[a] = chi[a] = sah::centroid2(box[0], a);
    for (std::uint32_t i = 1; i < count; ++i)
      for (int a = 0; a < 3; ++a) {
        const double c = sah::centroid2(box[i], a);
        clo[a] = c < clo[a] ? c : clo[a];
        chi[a] = c > chi[a] ? c : chi[a];
      }
    sah::AxisBins axis[3];
    for (int a = 0; a < 3; ++a) axis[a] = sah::axis_bins(clo[a], chi[a], bins);
    sah::Extent bin_box[3][treelet_sah_max_bins];
    std::uint32_t bin_count[3][treelet_sah_max_bins];
    for (int a = 0; a < 3; ++a)
      for (std::uint32_t k = 0; k < bins; ++k) {
        bin_box[a][k] = sah::Extent::empty();
        bin_count[a][k] = 0;
      }
    for (std::uint32_t i = 0; i < count; ++i) {
      const Aabb& b = box[i];
      for (int a = 0; a < 3; ++a) {
        if (axis[a].scale == 0.0) continue;
        const std::uint32_t k = sah::bin_of(sah::centroid2(b, a), axis[a], bins);
        bin_box[a][k].grow(b);
        ++bin_count[a][k];
      }
    }
    // Sweep: the right sides' areas from the last bin down, then the left sides up.
    double best = 0.0, node_area = 0.0;
    int best_axis = -1;
    std::uint32_t best_bin = 0;
    for (int a = 0; a < 3; ++a) {
      if (axis[a].scale == 0.0) continue;
      double right_area[treelet_sah_max_bins];
      std::uint32_t right_count[treelet_sah_max_bins];
      sah::Extent right = sah::Extent::empty();
      std::uint32_t n = 0;
      for (std::uint32_t k = bins; k-- > 1;) {
        right.grow(bin_box[a][k]);
        n += bin_count[a][k];
        right_area[k] = right.half_area();
        right_count[k] = n;
      }
      sah::Extent left = sah::Extent::empty();
      std::uint32_t m = 0;
      for (std::uint32_t k = 1; k < bins; ++k) {
        left.grow(bin_box[a][k - 1]);
        m += bin_count[a][k - 1];
        if (m == 0 || right_count[k] == 0) continue;
        const double cost = sah::split_cost(left.half_area(), m, right_area[k], right_count[k]);
        if (best_axis < 0 || cost < best) {
          best = cost;
          best_axis = a;
          best_bin = k;
        }
      }
      if (node_area == 0.0) {  // every triangle lies in one of this axis's bins
        left.grow(bin_box[a][bins - 1]);
        node_area = left.half_area();
      }
    }
    if (best_axis < 0) return count <= leaf_size ? 0u : count / 2;
    if (sah::leaf_is_cheaper(count, leaf_size, node_area, best)) return 0u;
    // Stable partition: the left side in place, the right side through the side arrays.
    const bool with_codes = radix_below > 0;
    std::uint32_t left = first, right = 0;
    for (std::uint32_t p = first; p < first + count; ++p) {
      const Aabb b = v.boxes[p];
      const std::uint32_t tri = v.order[p];
      const std::uint64_t code = with_codes ? v.codes[p] : 0;
      if (sah::bin_of(sah::centroid2(b, best_axis), axis[best_axis], bins) < best_bin) {
        v.boxes[left] = b;
        v.order[left] = tri;
        if (with_codes) v.codes[left] = code;
        ++left;
      } else {
        v.side_boxes[right] = b;
        v.side_order[right] = tri;
        if (with_codes) v.side_codes[right] = code;
        ++right;
      }
    }
    for (std::uint32_t k = 0; k < right; ++k) {
      v.boxes[left + k] = v.side_boxes[k];
      v.order[left + k] = v.side_order[k];
      if (with_codes) v.codes[left + k] = v.side_codes[k];
    }
    return left - first;
  }

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t r = block.index();
    const TreeletPlace place = treelet_place(first_slot, r);
    const std::uint64_t slot0 = place.slot0, room = place.room;
    const std::uint32_t count = place.count;
    std::uint32_t* indices = local_indices + 3 * slot0;
    const Vec3f* vertices = local_vertices + vertex_base[r];
    const bool with_codes = radix_below > 0;
    // A node's right side is at most its count: the side arrays of a root share its slots.
    const RootView v{boxes + slot0,
                     side_boxes + slot0,
                     order + slot0,
                     scratch + 3 * slot0,
                     with_codes ? codes + slot0 : nullptr,
                     with_codes ? side_codes + slot0 : nullptr};

    block.phase([&](std::uint32_t t) {
      for (std::uint32_t i = t; i < count; i += block_threads) {
        const std::uint32_t* c = indices + 3 * i;
        v.boxes[i] = corner_box(vertices[c[0]], vertices[c[1]], vertices[c[2]]);
        v.order[i] = i;
      }
    });
    // A thread owns its nodes' positions while it partitions them.
    emit_treelet_levels<block_threads, items>(block, shared.scan, count, ranges + room, links + room,
                                              level_table + r * treelet_level_words, node_count + r,
                                              [&](NodeLink node, std::uint32_t depth) {
                                                return split_node(v, node.index, node.count, depth);
                                              });
    // The local indices in the treelet's order.
    std::uint32_t* tmp = scratch + 3 * slot0;
    block.phase([&](std::uint32_t t) {
      for (std::uint32_t p = t; p < count; p += block_threads)
        for (std::uint32_t c = 0; c < 3; ++c) tmp[3 * p + c] = indices[3 * v.order[p] + c];
    });
    block.phase([&](std::uint32_t t) {
      for (std::uint32_t w = t; w < 3 * count; w += block_threads) indices[w] = tmp[w];
    });
  }
};

/// Arena bytes the SAH step adds to a stage-3b round of M triangles: the boxes and their
/// side array, the order, the scratch, and with radix levels (`codes`) the codes' side
/// array (the codes themselves are the round's, `emission_round_bytes`).
template <class Device>
std::uint64_t treelet_sah_round_bytes(std::uint64_t m, bool codes) {
  using Arena = DeviceArena<Device>;
  return 2 * Arena::template footprint<Aabb>(m) + Arena::template footprint<std::uint32_t>(m) +
         Arena::template footprint<std::uint32_t>(3 * m) + (codes ? Arena::template footprint<std::uint64_t>(m) : 0);
}

}  // namespace ooc
