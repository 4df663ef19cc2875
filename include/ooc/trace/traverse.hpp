/// \file
/// Closest-hit traversal of one ray through the HLBVH layout (bvh/hlbvh.hpp), the per-ray
/// code that the out-of-core tracer's kernel (hlbvh_tracer.hpp) and the plain host
/// in-core tracer (`HlbvhInCore`, `trace_hlbvh_in_core`) share, so both give the same bits.
///
/// Two stacks per ray (§6): one over the top nodes, one inside a treelet. Traversal is
/// ordered (both children's boxes tested, the nearer visited first, the farther pushed
/// with its entry distance and skipped on pop when a closer hit has been found since).
/// When the top traversal reaches a large root, a `Resolve` callback says whether its
/// treelet is at hand: if it is, the ray walks the treelet; if not, the large root goes
/// back on the top stack and the ray suspends (the caller keeps the stack for the next
/// round). A ray may first pass over a few such large roots (`DeferredTreelets`) and go
/// on with the rest of its top stack, suspending only when the list is full or the stack
/// is done: one round then uses every resident treelet the ray needs, not only those
/// before its first miss.
///
/// Closest hit with a deterministic tie-break: a triangle replaces the best hit when its t
/// is smaller, or equal with a smaller sorted position. Boxes are culled only when their
/// entry distance exceeds the best t by more than rounding (`tie_slack`), so the result is
/// the minimum of (t, sorted position) over every triangle the ray hits in [tmin, tmax]:
/// the same for any visiting order, any suspension pattern and any slot layout; passed-
/// over treelets change the order with the residency, never the hit.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/config.hpp"
#include "ooc/trace/intersect.hpp"
#include "ooc/trace/ray.hpp"

namespace ooc {

/// Entries of each per-ray stack array in a kernel (top and treelet): a hierarchy deeper
/// than this is refused by the tracers' constructors (`check_stack_depths`). 192, not
/// 128: the 8-wide top walk may push up to seven entries a node where the binary walk
/// pushes one, so its need grows about 2.4 entries a binary level (1M shelves, large
/// roots of 256 triangles: 50 entries against the binary walk's 21).
inline constexpr std::uint32_t max_traversal_stack = 192;

/// Entry distance of a stack entry whose box has not been tested yet (tested when popped).
inline constexpr float untested_entry = -__builtin_huge_valf();

/// Depth of a hierarchy's top tree and the stack its treelet walks need.
struct HlbvhDepths {
  std::uint32_t top = 0;            ///< Deepest top node, in edges from the root (0: the root alone).
  std::uint32_t top_stack = 1;      ///< Most top-stack entries the top walk may need (binary: top + 1).
  std::uint32_t treelet_stack = 0;  ///< Most stack entries a treelet walk may need (`treelet_stack_entries`).
  std::uint32_t treelet_stack_capacity = max_traversal_stack;  ///< What the walk of the treelets' layout has.
};

/// Deepest node of a BFS-ordered binary tree (`count` links, children adjacent), in edges.
inline std::uint32_t binary_tree_depth(const NodeLink* links, std::uint64_t count) {
  std::vector<std::uint32_t> depth(count, 0);
  std::uint32_t deepest = 0;
  for (std::uint64_t i = 0; i < count; ++i) {  // BFS order: parents before children
    deepest = depth[i] > deepest ? depth[i] : deepest;
    if (links[i].is_inner() && std::uint64_t(links[i].index) + 1 < count)
      depth[links[i].index] = depth[links[i].index + 1] = depth[i] + 1;
  }
  return deepest;
}

/// Stack entries the binary walk of `v` may need: one a level below its root.
inline std::uint32_t treelet_stack_entries(const TreeletView& v) { return binary_tree_depth(v.links, v.node_count); }
/// The binary walk's stack capacity.
inline constexpr std::uint32_t treelet_stack_capacity(const TreeletView&) { return max_traversal_stack; }

/// The depths of `h`'s top tree and the stack its treelets' walks need (`Hlbvh` or any
/// hierarchy of the same top nodes whose `treelet(k)` has `treelet_stack_entries`).
template <class Hierarchy>
HlbvhDepths hlbvh_depths(const Hierarchy& h) {
  HlbvhDepths d;
  d.top = binary_tree_depth(h.top_links.data(), h.top_links.size());
  d.top_stack = d.top + 1;
  for (std::size_t k = 0; k < h.treelets.size(); ++k) {
    const auto view = h.treelet(k);
    const std::uint32_t t = treelet_stack_entries(view);
    d.treelet_stack = t > d.treelet_stack ? t : d.treelet_stack;
    d.treelet_stack_capacity = treelet_stack_capacity(view);
  }
  return d;
}

/// Most large roots a ray may pass over in one round (`DeferredTreelets::capacity`).
inline constexpr std::uint32_t max_deferred_treelets = 32;

/// Top-stack entries a suspended ray may hold: what its walk pushes (binary: one per level
/// descended, plus the large root pushed back), plus the `deferred` large roots it passed
/// over.
inline std::uint32_t top_stack_entries(const HlbvhDepths& d, std::uint32_t deferred = 0) {
  return d.top_stack + deferred;
}

/// Throws std::length_error when `h` is too deep for the kernels' fixed stacks with
/// `deferred` passed-over large roots a ray.
inline void check_stack_depths(const HlbvhDepths& d, std::uint32_t deferred = 0) {
  if (top_stack_entries(d, deferred) > max_traversal_stack || d.treelet_stack > d.treelet_stack_capacity)
    throw std::length_error("ooc: trace: the hierarchy is too deep for the traversal stacks (the top walk's " +
                            std::to_string(d.top_stack) + " entries + " + std::to_string(deferred) + " deferred treelets must be at most " +
                            std::to_string(max_traversal_stack) + ", and the treelets need " +
                            std::to_string(d.treelet_stack) + " stack entries of " +
                            std::to_string(d.treelet_stack_capacity) + ")");
}

/// The large roots a ray passed over this round because their treelets were not at hand
/// (requests raised), to go back on its top stack when it suspends. Capacity 0: the ray
/// suspends at the first one (§6 as the paper gives it).
struct DeferredTreelets {
  std::uint32_t* nodes = nullptr;  ///< `capacity` entries: the large roots' top-stack entries (binary: top-node indices).
  std::uint32_t capacity = 0;      ///< At most `max_deferred_treelets`.
  std::uint32_t count = 0;         ///< Entries used.
};

/// Boxes are culled beyond the best t times this slack, not at the best t itself: a box's
/// entry distance and a triangle's t inside it round differently (by a few ulps), and a
/// triangle at exactly the best t must still be tested for the tie-break (rays through a
/// shared vertex meet every triangle there at the same t). The slack costs a few more
/// box visits, never a different hit.
inline constexpr float tie_slack = 1.0f + 8.0f * rounding_gamma(3);

/// The distance beyond which boxes are culled for a best hit at `best_t` (>= 0).
OOC_HD OOC_FORCE_INLINE float cull_distance(float best_t) { return best_t * tie_slack; }

/// True when a triangle at (t, position) beats the best hit so far (smaller t, or equal t
/// and smaller sorted position).
OOC_HD OOC_FORCE_INLINE bool closer_hit(float t, std::uint32_t position, const Hit& best) {
  return t < best.t || (t == best.t && position < best.triangle);
}

/// Asks for the boxes and links of an inner node's two children ahead of their reading.
OOC_HD OOC_FORCE_INLINE void prefetch_children(const Aabb* boxes, const NodeLink* links, NodeLink node) {
  if (!node.is_inner()) return;
  OOC_PREFETCH(boxes + node.index);
  OOC_PREFETCH(reinterpret_cast<const char*>(boxes + node.index) + 2 * sizeof(Aabb) - 1);  // a pair may cross a line
  OOC_PREFETCH(links + node.index);
  OOC_PREFETCH(reinterpret_cast<const char*>(links + node.index) + 2 * sizeof(NodeLink) - 1);
}

/// Ordered descent from the inner node whose children are `left` and `left + 1`: both
/// boxes tested, the nearer child taken into `node` and its link into `link`, the farther
/// pushed with its entry distance. False when neither child is hit (the caller pops).
/// Both children's links are read beside their boxes, before the tests decide which is
/// needed: the two loads (boxes and links are separate arrays, §7) then overlap instead
/// of the link's waiting for the box test.
OOC_HD OOC_FORCE_INLINE bool descend_nearer(const Aabb* boxes, const NodeLink* links, std::uint32_t left,
                                            const RayPrecomputed& r, float tmin, const Hit& best,
                                            std::uint32_t* stack, float* stack_t, std::uint32_t& sp,
                                            std::uint32_t& node, NodeLink& link) {
  const NodeLink link_l = links[left], link_r = links[left + 1];
  // Both children's child pairs are fetched now, while these boxes are tested: the next
  // step reads one pair at once and the other when its entry pops. The traversal waits on
  // these loads far more than it computes (4M triangles, bounce rays: 15-25 % faster).
  prefetch_children(boxes, links, link_l);
  prefetch_children(boxes, links, link_r);
  float tl, tr;
  const float cull = cull_distance(best.t);
  const bool hl = intersect_box(r.box, boxes[left], tmin, cull, tl);
  const bool hr = intersect_box(r.box, boxes[left + 1], tmin, cull, tr);
  if (hl && hr) {
    const bool right_first = tr < tl;
    OOC_ASSERT(sp < max_traversal_stack);
    stack[sp] = right_first ? left : left + 1;
    stack_t[sp] = right_first ? tl : tr;
    ++sp;
    node = right_first ? left + 1 : left;
    link = right_first ? link_r : link_l;
    return true;
  }
  if (hl || hr) {
    node = hl ? left : left + 1;
    link = hl ? link_l : link_r;
    return true;
  }
  return false;
}

/// Tests triangle (a, b, c), sorted position `position`, against [tmin, tmax] and keeps it
/// in `best` when closer.
template <TriangleTest Test>
OOC_HD OOC_FORCE_INLINE void intersect_candidate(const Vec3f& a, const Vec3f& b, const Vec3f& c, std::uint32_t position,
                                                 const RayPrecomputed& r, float tmin, float tmax, Hit& best) {
  TriangleHit h;
  const bool hit = Test == TriangleTest::watertight
                       ? intersect_triangle_watertight(r.tri, a, b, c, tmin, tmax, h)
                       : intersect_triangle_fast(r.box.origin, r.direction, a, b, c, tmin, tmax, h);
  if (hit && closer_hit(h.t, position, best)) {
    best.t = h.t;
    best.u = h.u;
    best.v = h.v;
    best.triangle = position;
    best.normal = triangle_normal(a, b, c);
  }
}

/// Tests the `count` triangles of leaf from local triangle `begin` of `g` (whose first
/// triangle is sorted position `first`) and keeps the closest in `best`.
template <TriangleTest Test>
OOC_HD OOC_FORCE_INLINE void intersect_leaf(const TreeletGeometry& g, std::uint32_t first, std::uint32_t begin,
                                            std::uint32_t count, const RayPrecomputed& r, float tmin, Hit& best) {
  for (std::uint32_t i = begin, end = begin + count; i < end; ++i)
    intersect_candidate<Test>(g.corner(i, 0), g.corner(i, 1), g.corner(i, 2), first + i, r, tmin, best.t, best);
}

/// Walks treelet `v` (whose first triangle is sorted position `first`) from its root for
/// the closest hit; `best.triangle` holds a sorted position while tracing. The root's box
/// is not tested: the top leaf that led here has the same box.
template <TriangleTest Test>
OOC_HD OOC_FORCE_INLINE void traverse_treelet(const TreeletView& v, std::uint32_t first, const RayPrecomputed& r,
                                              float tmin, Hit& best) {
  std::uint32_t stack[max_traversal_stack];
  float stack_t[max_traversal_stack];
  std::uint32_t sp = 0;
  std::uint32_t node = 0;
  NodeLink link = v.links[0];
  for (;;) {
    if (link.is_inner()) {
      if (descend_nearer(v.boxes, v.links, link.index, r, tmin, best, stack, stack_t, sp, node, link)) continue;
    } else {
      intersect_leaf<Test>(v, first, link.index, link.count, r, tmin, best);
    }
    // Pop the next entry still nearer than the best hit.
    for (;;) {
      if (sp == 0) return;
      --sp;
      if (stack_t[sp] <= cull_distance(best.t)) {
        node = stack[sp];
        link = v.links[node];
        break;
      }
    }
  }
}

/// Suspends a ray: the large roots it passed over go back on its top stack, untested, the
/// first met on top (nearest along the ray's path so far, so popped first next round).
/// Returns false (the ray is not done).
OOC_HD OOC_FORCE_INLINE bool suspend_ray(DeferredTreelets& deferred, std::uint32_t* stack, float* stack_t,
                                         std::uint32_t& sp) {
  for (std::uint32_t j = deferred.count; j-- > 0;) {
    OOC_ASSERT(sp < max_traversal_stack);
    stack[sp] = deferred.nodes[j];
    stack_t[sp] = untested_entry;
    ++sp;
  }
  deferred.count = 0;
  return false;
}

/// A top walk at the large root of treelet `k`, whose top-stack entry is `entry`: walks the
/// treelet if `resolve` has it at hand, else passes over it while `deferred` has room;
/// true for both. Else pushes the entry back, untested, and suspends the ray (false).
template <TriangleTest Test, class View, class Resolve>
OOC_HD OOC_FORCE_INLINE bool visit_large_root(std::uint32_t entry, std::uint32_t k, std::uint32_t* stack,
                                              float* stack_t, std::uint32_t& sp, const RayPrecomputed& r, float tmin,
                                              Hit& best, DeferredTreelets& deferred, Resolve& resolve) {
  View view;
  std::uint32_t first = 0;
  if (resolve(k, view, first)) {
    traverse_treelet<Test>(view, first, r, tmin, best);
    return true;
  }
  if (deferred.count < deferred.capacity) {
    deferred.nodes[deferred.count++] = entry;
    return true;
  }
  OOC_ASSERT(sp < max_traversal_stack);
  stack[sp] = entry;
  stack_t[sp] = untested_entry;
  ++sp;
  return suspend_ray(deferred, stack, stack_t, sp);
}

/// Continues the top traversal of a ray from its stack (`stack[0, sp)`, entry distances in
/// `stack_t`) until the stack is empty (returns true: the ray is done) or it suspends
/// (returns false: the large roots whose treelets were not at hand are back on the stack,
/// untested). A large root not at hand goes on `deferred` while it has room, and the ray
/// goes on; it suspends when the list is full or the stack is done with the list not empty.
/// `resolve(k, view, first)` fills treelet k's view and first sorted position and returns
/// true when it is at hand (the out-of-core tracer raises its request when not).
template <TriangleTest Test, class View = TreeletView, class Resolve>
OOC_HD OOC_FORCE_INLINE bool traverse_top(const Aabb* boxes, const NodeLink* links, std::uint32_t* stack,
                                          float* stack_t, std::uint32_t& sp, const RayPrecomputed& r, float tmin,
                                          Hit& best, DeferredTreelets& deferred, Resolve&& resolve) {
  auto suspend = [&]() { return suspend_ray(deferred, stack, stack_t, sp); };
  for (;;) {
    // Pop an entry that may still hold a closer hit; test its box if nobody did.
    std::uint32_t node;
    for (;;) {
      if (sp == 0) return deferred.count == 0 ? true : suspend();
      --sp;
      const float entry = stack_t[sp];
      if (entry > cull_distance(best.t)) continue;
      node = stack[sp];
      float tn;
      if (entry == untested_entry && !intersect_box(r.box, boxes[node], tmin, cull_distance(best.t), tn)) continue;
      break;
    }
    // Descend through inner top nodes, nearer child first.
    NodeLink link = links[node];
    for (;;) {
      if (link.is_inner()) {
        if (descend_nearer(boxes, links, link.index, r, tmin, best, stack, stack_t, sp, node, link)) continue;
        break;  // neither child: pop
      }
      if (!visit_large_root<Test, View>(node, link.index, stack, stack_t, sp, r, tmin, best, deferred, resolve))
        return false;  // suspended
      break;           // walked or passed over: pop the next entry
    }
  }
}

/// The top tree of the build's binary layout as the top walk reads it: a POD passed by
/// value to kernels (`Hlbvh::top_view` on the host; the tracer's device copy).
struct BinaryTopView {
  const Aabb* boxes;      ///< Top-node boxes.
  const NodeLink* links;  ///< Top-node links.
  /// The entry that starts a ray's top stack (the root).
  static constexpr std::uint32_t root_entry = 0;
  /// `traverse_top` over this tree.
  template <TriangleTest Test, class View, class Resolve>
  OOC_HD OOC_FORCE_INLINE bool walk(std::uint32_t* stack, float* stack_t, std::uint32_t& sp, const RayPrecomputed& r,
                                    float tmin, Hit& best, DeferredTreelets& deferred, Resolve&& resolve) const {
    return traverse_top<Test, View>(boxes, links, stack, stack_t, sp, r, tmin, best, deferred, resolve);
  }
};

/// The host view of `h`'s top tree.
inline BinaryTopView top_view(const Hlbvh& h) { return BinaryTopView{h.top_boxes.data(), h.top_links.data()}; }
/// True when `h` has no top node (no triangles).
inline bool top_is_empty(const Hlbvh& h) { return h.top_links.empty(); }

/// A plain host tracer over a hierarchy in host memory (every treelet at hand): an `Hlbvh`
/// (binary treelets) or a `WideHlbvh` (trace/wide_bvh.hpp). The in-core reference for
/// tests and the in-core rate for benchmarks. Thread-safe (`trace` is const).
template <class Hierarchy = Hlbvh>
class HlbvhInCore {
 public:
  /// Checks the hierarchy's depths against the stacks (throws std::length_error).
  explicit HlbvhInCore(const Hierarchy& h, TriangleTest test = TriangleTest::watertight) : h_(h), test_(test) {
    check_stack_depths(hlbvh_depths(h));
  }
  /// The closest hit of `ray` (`Hit::triangle` a scene triangle id).
  Hit trace(const Ray& ray) const {
    return test_ == TriangleTest::watertight ? trace_with<TriangleTest::watertight>(ray)
                                             : trace_with<TriangleTest::fast>(ray);
  }

 private:
  template <TriangleTest Test>
  Hit trace_with(const Ray& ray) const {
    Hit best = miss_hit(ray.tmax);
    if (top_is_empty(h_)) return best;
    const RayPrecomputed r = precompute_ray(ray);
    const auto top = top_view(h_);
    std::uint32_t stack[max_traversal_stack];
    float stack_t[max_traversal_stack];
    std::uint32_t sp = 1;
    stack[0] = top.root_entry;
    stack_t[0] = untested_entry;
    const Hierarchy& h = h_;
    DeferredTreelets none;  // every treelet is at hand
    using View = decltype(h.treelet(0));
    top.template walk<Test, View>(stack, stack_t, sp, r, ray.tmin, best, none,
                                  [&h](std::uint32_t k, View& view, std::uint32_t& first) {
                                    view = h.treelet(k);
                                    first = std::uint32_t(h.treelets[k].first_primitive);
                                    return true;
                                  });
    if (best.triangle != no_hit) best.triangle = h.triangle_ids[best.triangle];
    return best;
  }

  const Hierarchy& h_;
  TriangleTest test_;
};

/// Closest hits of `rays[0, n)` into `hits` through `h` on the host, serially.
template <class Hierarchy>
void trace_hlbvh_in_core(const Hierarchy& h, const Ray* rays, Hit* hits, std::uint64_t n,
                                TriangleTest test = TriangleTest::watertight) {
  const HlbvhInCore tracer(h, test);
  for (std::uint64_t i = 0; i < n; ++i) hits[i] = tracer.trace(rays[i]);
}

}  // namespace ooc
