// The tracer's 8-wide treelets (trace/wide_bvh.hpp): the collapse keeps the binary tree's
// boxes and leaves (every triangle in exactly one leaf, each lane's box enclosing its
// subtree's corners, the local geometry word for word, children after their parents), the
// eight-lane box test gives the scalar slab test's bits lane by lane (random and special
// values: zero directions, rays in a box's planes, infinite and empty boxes), and the wide
// walk gives the binary walk's hits bit for bit (the oracle: the binary walk, itself
// checked against Embree and brute force in test_trace_traversal.cpp).
#include <doctest/doctest.h>

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <limits>
#include <random>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/traverse.hpp>
#include <ooc/trace/wide_bvh.hpp>

#include "backends.hpp"
#include "trace_test_util.hpp"

namespace {

using ooc::Hit;
using ooc::Ray;

/// True when every node's `live_lanes` names exactly its lanes of another count than
/// `wide_empty_lane`.
bool n_live_lanes_match(const ooc::WideTreeletView& v) {
  for (std::uint32_t i = 0; i < v.node_count; ++i)
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l)
      if ((((v.nodes[i].live_lanes() >> l) & 1u) != 0) != (v.nodes[i].count[l] != ooc::wide_empty_lane)) return false;
  return true;
}

/// Checks wide treelet k of `w` against binary treelet k of `h` (leaves of at most
/// `largest_leaf` triangles); counts its leaf lanes.
void check_treelet(const ooc::Hlbvh& h, const ooc::WideHlbvh& w, std::size_t k, std::uint32_t largest_leaf,
                   std::uint64_t& leaves) {
  const ooc::TreeletView b = h.treelet(k);
  const ooc::WideTreeletView v = w.treelet(k);
  const ooc::TreeletSegment& bs = h.treelets[k];
  const ooc::WideTreeletSegment& ws = w.treelets[k];
  CHECK(ws.first_primitive == bs.first_primitive);
  CHECK(ws.triangle_count == bs.triangle_count);
  CHECK(reinterpret_cast<std::uintptr_t>(v.nodes) % 16 == 0);
  if (v.corners == nullptr) {
    // The local geometry, word for word.
    CHECK(ws.geometry_words() == bs.geometry_words());
    CHECK(std::memcmp(w.segments.data() + ws.offset + ws.node_words_total(),
                      h.segments.data() + bs.offset + bs.node_words_total(), 4 * bs.geometry_words()) == 0);
  } else {
    // The corners in place, 9 words a triangle and the slack (each leaf's checked below).
    CHECK(ws.index_bytes == 0);
    CHECK(ws.geometry_words() == 9 * std::uint64_t(bs.triangle_count) + 3);
    CHECK(v.indices == nullptr);
  }
  // Corner c of local triangle i in the leaf over [first, first + count).
  auto leaf_corner = [&](std::uint32_t first, std::uint32_t count, std::uint32_t i, std::uint32_t c) {
    return v.corners == nullptr ? v.corner(i, c) : ooc::leaf_corner(v.corners + 9 * std::uint64_t(first), count, i - first, c);
  };
  std::uint64_t bad_corner = 0;
  // Lanes: live ones first, each inner child after its parent and named once, each leaf
  // triangle covered once, each box enclosing its subtree's corners.
  std::vector<int> named(v.node_count, 0), covered(v.triangle_count, 0);
  named[0] = 1;
  // Every live lane's box is one of the binary nodes' boxes, bit for bit.
  std::set<std::string> binary_boxes;
  for (std::uint32_t j = 0; j < b.node_count; ++j)
    binary_boxes.insert(std::string(reinterpret_cast<const char*>(&b.boxes[j]), sizeof(ooc::Aabb)));
  std::uint64_t foreign_box = 0;
  std::uint64_t bad_order = 0, bad_empty = 0, bad_box = 0, few_lanes = 0;
  // Corners under each node (a post-order pass over BFS order: children after parents).
  std::vector<ooc::Aabb> under(v.node_count, ooc::Aabb::empty());
  auto grow_leaf = [&](ooc::Aabb& box, std::uint32_t first, std::uint32_t count) {
    for (std::uint32_t i = first; i < first + count; ++i)
      for (std::uint32_t c = 0; c < 3; ++c) {
        const ooc::Vec3f p = leaf_corner(first, count, i, c), q = b.corner(i, c);
        bad_corner += std::memcmp(&p, &q, sizeof p) != 0 ? 1 : 0;
        box.grow(p);
      }
  };
  for (std::uint32_t i = v.node_count; i-- > 0;) {
    const ooc::WideNode& n = v.nodes[i];
    std::uint32_t live = 0;
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l) {
      const ooc::Aabb box = n.box(l);
      if (n.count[l] == ooc::wide_empty_lane) {
        const ooc::Aabb e = ooc::Aabb::empty();
        bad_empty += std::memcmp(&box, &e, sizeof box) != 0 ? 1 : 0;
        continue;
      }
      bad_order += l != live ? 1 : 0;  // a live lane after an empty one
      foreign_box += binary_boxes.count(std::string(reinterpret_cast<const char*>(&box), sizeof box)) ? 0 : 1;
      ++live;
      ooc::Aabb content = ooc::Aabb::empty();
      if (n.count[l] == 0) {
        const std::uint32_t c = n.child[l];
        REQUIRE(c < v.node_count);
        bad_order += c <= i ? 1 : 0;
        ++named[c];
        content = under[c];
      } else {
        REQUIRE(std::uint64_t(n.child[l]) + n.count[l] <= v.triangle_count);
        bad_box += n.count[l] > largest_leaf ? 1 : 0;
        for (std::uint32_t t = n.child[l]; t < n.child[l] + n.count[l]; ++t) ++covered[t];
        grow_leaf(content, n.child[l], n.count[l]);
        ++leaves;
      }
      bad_box += (content.lo.x < box.lo.x || content.lo.y < box.lo.y || content.lo.z < box.lo.z ||
                  content.hi.x > box.hi.x || content.hi.y > box.hi.y || content.hi.z > box.hi.z)
                     ? 1
                     : 0;
      for (const ooc::Vec3f& p : {content.lo, content.hi}) under[i].grow(p);
    }
    // Two or more children, unless the treelet's root is a leaf (one lane).
    few_lanes += (live < 2 && !(i == 0 && !b.links[0].is_inner())) ? 1 : 0;
  }
  CHECK(bad_corner == 0);
  CHECK(bad_order == 0);
  CHECK(bad_empty == 0);
  CHECK(n_live_lanes_match(v));
  CHECK(foreign_box == 0);
  CHECK(bad_box == 0);
  CHECK(few_lanes == 0);
  std::uint64_t named_once = 0, covered_once = 0;
  for (int c : named) named_once += c == 1 ? 1 : 0;
  for (int c : covered) covered_once += c == 1 ? 1 : 0;
  CHECK(named_once == v.node_count);
  CHECK(covered_once == v.triangle_count);
}

/// Checks the wide top tree of `w` against the binary top of `h`: every treelet named by
/// exactly one lane, whose box is the binary top leaf's; inner children after their
/// parents, each named once; every live lane's box one of the binary top boxes.
void check_top(const ooc::Hlbvh& h, const ooc::WideHlbvh& w) {
  REQUIRE(!w.top_nodes.empty());
  std::vector<int> named(w.top_nodes.size(), 0), treelets(h.treelets.size(), 0);
  named[0] = 1;
  std::uint64_t bad = 0;
  auto same_box = [](const ooc::Aabb& a, const ooc::Aabb& b) { return std::memcmp(&a, &b, sizeof a) == 0; };
  for (std::size_t i = 0; i < w.top_nodes.size(); ++i) {
    const ooc::WideNode& n = w.top_nodes[i];
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l) {
      if (n.count[l] == ooc::wide_empty_lane) continue;
      const ooc::Aabb box = n.box(l);
      if (n.count[l] == ooc::hlbvh_treelet_link) {
        REQUIRE(n.child[l] < h.treelets.size());
        ++treelets[n.child[l]];
        bad += same_box(box, h.treelet(n.child[l]).boxes[0]) ? 0 : 1;
      } else {
        REQUIRE(n.count[l] == 0);
        REQUIRE(n.child[l] < w.top_nodes.size());
        bad += n.child[l] <= i ? 1 : 0;
        ++named[n.child[l]];
        bool found = false;
        for (const ooc::Aabb& b : h.top_boxes) found = found || same_box(box, b);
        bad += found ? 0 : 1;
      }
    }
  }
  CHECK(bad == 0);
  std::uint64_t named_once = 0, treelets_once = 0;
  for (int c : named) named_once += c == 1 ? 1 : 0;
  for (int c : treelets) treelets_once += c == 1 ? 1 : 0;
  CHECK(named_once == w.top_nodes.size());
  CHECK(treelets_once == h.treelets.size());
}

/// The collapse's cost of the wide tree `nodes` (ooc::detail::wide_node_cost and
/// wide_leaf_group_cost), from its lanes: each inner lane's box area times a node's cost,
/// each leaf lane's times a leaf's per group of four triangles (the root's own box is the
/// same in every form, left out).
double wide_cost(const ooc::WideNode* nodes, std::uint32_t node_count) {
  double cost = 0;
  for (std::uint32_t i = 0; i < node_count; ++i)
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l) {
      const std::uint32_t c = nodes[i].count[l];
      if (c == ooc::wide_empty_lane) continue;
      const double area = ooc::box_area(nodes[i].box(l));
      cost += c == 0 ? area * ooc::detail::wide_node_cost
                     : area * ooc::detail::wide_leaf_group_cost * double((c + 3) / 4);
    }
  return cost;
}

/// The same cost of another collapse of binary treelet `b`, the oracle's: each wide node
/// starts from its binary node's children and opens an inner lane while one is free, the
/// one of largest area (`rng` null: the greedy collapse of Wald, Benthin and Boulos) or one
/// at random; subtrees of at most `leaf_triangles` triangles stay leaves (with more than 1).
double other_collapse_cost(const ooc::TreeletView& b, std::uint32_t leaf_triangles, std::mt19937* rng) {
  std::vector<std::uint32_t> count(b.node_count);
  for (std::uint32_t j = b.node_count; j-- > 0;)
    count[j] = b.links[j].is_inner() ? count[b.links[j].index] + count[b.links[j].index + 1] : b.links[j].count;
  auto opens = [&](std::uint32_t j) { return b.links[j].is_inner() && (leaf_triangles <= 1 || count[j] > leaf_triangles); };
  double cost = 0;
  std::vector<std::uint32_t> sources{0};
  for (std::size_t i = 0; i < sources.size(); ++i) {
    std::vector<std::uint32_t> lanes;
    if (opens(sources[i])) {
      lanes = {b.links[sources[i]].index, b.links[sources[i]].index + 1};
    } else {
      lanes = {sources[i]};
    }
    while (lanes.size() < ooc::wide_lanes) {
      std::vector<std::size_t> open;
      for (std::size_t l = 0; l < lanes.size(); ++l)
        if (opens(lanes[l])) open.push_back(l);
      if (open.empty()) break;
      std::size_t pick = open[0];
      if (rng != nullptr) {
        pick = open[std::uniform_int_distribution<std::size_t>(0, open.size() - 1)(*rng)];
      } else {
        for (std::size_t l : open)
          if (ooc::box_area(b.boxes[lanes[l]]) > ooc::box_area(b.boxes[lanes[pick]])) pick = l;
      }
      const std::uint32_t left = b.links[lanes[pick]].index;
      lanes[pick] = left;
      lanes.insert(lanes.begin() + std::ptrdiff_t(pick) + 1, left + 1);
    }
    for (std::uint32_t j : lanes) {
      const double area = ooc::box_area(b.boxes[j]);
      if (opens(j)) {
        cost += area * ooc::detail::wide_node_cost;
        sources.push_back(j);
      } else {
        cost += area * ooc::detail::wide_leaf_group_cost * double((count[j] + 3) / 4);
      }
    }
  }
  return cost;
}

/// A random BFS-ordered binary tree (children adjacent) of `leaves` leaves of 1 to 4
/// triangles each, over random boxes, parents a little larger than their children's union.
struct RandomTree {
  std::vector<ooc::Aabb> boxes;
  std::vector<ooc::NodeLink> links;
  std::uint32_t triangles = 0;
};
RandomTree random_tree(std::uint32_t leaves, std::mt19937& rng) {
  struct Node {
    int left = -1, right = -1;
    ooc::Aabb box;
    std::uint32_t first = 0, count = 0;
  };
  std::vector<Node> nodes;
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::uint32_t next = 0;
  auto make = [&](auto&& self, std::uint32_t n) -> int {
    const int id = int(nodes.size());
    nodes.emplace_back();
    if (n == 1) {
      const float x = u(rng), y = u(rng), z = u(rng);
      nodes[id].box = ooc::Aabb{{x, y, z}, {x + 0.3f * u(rng), y + 0.3f * u(rng), z + 0.3f * u(rng)}};
      nodes[id].first = next;
      nodes[id].count = 1 + std::uint32_t(rng() % 4);
      next += nodes[id].count;
      return id;
    }
    const std::uint32_t k = 1 + std::uint32_t(rng() % (n - 1));
    const int l = self(self, k), r = self(self, n - k);
    ooc::Aabb box = nodes[l].box;
    box.grow(nodes[r].box.lo);
    box.grow(nodes[r].box.hi);
    box.hi.x += 0.01f * u(rng);
    nodes[id].left = l, nodes[id].right = r, nodes[id].box = box;
    return id;
  };
  const int root = make(make, leaves);
  RandomTree t;
  t.triangles = next;
  std::vector<int> queue{root};
  for (std::size_t i = 0; i < queue.size(); ++i) {
    const Node& n = nodes[std::size_t(queue[i])];
    t.boxes.push_back(n.box);
    if (n.left < 0) {
      t.links.push_back(ooc::NodeLink{n.first, n.count});
    } else {
      t.links.push_back(ooc::NodeLink{std::uint32_t(queue.size()), 0});
      queue.push_back(n.left);
      queue.push_back(n.right);
    }
  }
  return t;
}

/// Faults of the wide form `out` of `t`: an inner lane not after its node or out of range,
/// a leaf over more than `leaf_triangles` triangles that is not a binary leaf, a node of
/// fewer than two lanes but a lone root, a triangle not in exactly one leaf.
std::uint64_t form_faults(const RandomTree& t, const std::vector<ooc::WideNode>& out, std::uint32_t leaf_triangles) {
  std::uint64_t faults = 0;
  std::vector<int> covered(t.triangles, 0);
  for (std::size_t i = 0; i < out.size(); ++i) {
    std::uint32_t live = 0;
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l) {
      const std::uint32_t c = out[i].count[l], child = out[i].child[l];
      if (c == ooc::wide_empty_lane) continue;
      ++live;
      if (c == 0) {
        faults += child <= i || child >= out.size() ? 1 : 0;
        continue;
      }
      bool binary_leaf = false;
      for (const ooc::NodeLink& link : t.links) binary_leaf = binary_leaf || (!link.is_inner() && link.index == child && link.count == c);
      faults += !binary_leaf && c > leaf_triangles ? 1 : 0;
      for (std::uint32_t x = child; x < child + c && x < t.triangles; ++x) ++covered[x];
    }
    faults += live < 2 && !(i == 0 && live == 1) ? 1 : 0;
  }
  for (int c : covered) faults += c == 1 ? 0 : 1;
  return faults;
}

/// The least cost (as `wide_cost` counts it) of any collapse of `t`, by enumerating every
/// set of at most eight lanes under each wide node: the independent oracle of the
/// collapse's dynamic program.
double least_collapse_cost(const RandomTree& t, std::uint32_t leaf_triangles) {
  const std::size_t n = t.links.size();
  std::vector<std::uint32_t> count(n);
  for (std::size_t j = n; j-- > 0;)
    count[j] = t.links[j].is_inner() ? count[t.links[j].index] + count[t.links[j].index + 1] : t.links[j].count;
  const double none = std::numeric_limits<double>::infinity();
  auto leaf_cost = [&](std::size_t j) {
    const bool may = !t.links[j].is_inner() || (leaf_triangles > 1 && count[j] <= leaf_triangles);
    return may ? ooc::box_area(t.boxes[j]) * ooc::detail::wide_leaf_group_cost * double((count[j] + 3) / 4) : none;
  };
  // Every cut of subtree j into at most `most` lanes: j itself, or a cut of each child.
  auto cuts = [&](auto&& self, std::uint32_t j, std::uint32_t most) -> std::vector<std::vector<std::uint32_t>> {
    std::vector<std::vector<std::uint32_t>> all{{j}};
    if (!t.links[j].is_inner() || most < 2) return all;
    for (const auto& a : self(self, t.links[j].index, most - 1))
      for (const auto& b : self(self, t.links[j].index + 1, most - 1))
        if (a.size() + b.size() <= most) {
          std::vector<std::uint32_t> c = a;
          c.insert(c.end(), b.begin(), b.end());
          all.push_back(c);
        }
    return all;
  };
  std::vector<double> lanes_memo(n, -1.0);
  // The least cost of inner node j's lanes as a wide node, and of j as one lane.
  std::function<double(std::uint32_t)> best_lanes, best_lane;
  best_lanes = [&](std::uint32_t j) {
    if (lanes_memo[j] >= 0) return lanes_memo[j];
    double best = none;
    for (const auto& a : cuts(cuts, t.links[j].index, ooc::wide_lanes - 1))
      for (const auto& b : cuts(cuts, t.links[j].index + 1, ooc::wide_lanes - 1)) {
        if (a.size() + b.size() > ooc::wide_lanes) continue;
        double sum = 0;
        for (std::uint32_t x : a) sum += best_lane(x);
        for (std::uint32_t x : b) sum += best_lane(x);
        best = std::min(best, sum);
      }
    return lanes_memo[j] = best;
  };
  best_lane = [&](std::uint32_t j) {
    double best = leaf_cost(j);
    if (t.links[j].is_inner())
      best = std::min(best, ooc::box_area(t.boxes[j]) * ooc::detail::wide_node_cost + best_lanes(j));
    return best;
  };
  // The root's node is visited in either form: one leaf lane, or its children's lanes.
  return t.links[0].is_inner() ? std::min(leaf_cost(0), best_lanes(0)) : leaf_cost(0);
}

/// Rays whose wide and binary hits are the same bits, and rays the binary walk hits.
struct Agreement {
  std::uint64_t same = 0;
  std::uint64_t hits = 0;
};
Agreement compare_walks(const ooc::Hlbvh& h, const ooc::WideHlbvh& w, const std::vector<Ray>& rays,
                        ooc::TriangleTest test) {
  const ooc::HlbvhInCore binary(h, test);
  const ooc::HlbvhInCore wide(w, test);
  Agreement a;
  for (const Ray& r : rays) {
    const Hit x = binary.trace(r), y = wide.trace(r);
    a.same += ooc_test::same_hit(x, y) ? 1 : 0;
    a.hits += x.hit() ? 1 : 0;
  }
  return a;
}

/// `lay_corners_in_place` of `w` (widened from `h`) equals `widen_hlbvh(h, in_place)` bit
/// for bit, and leaves its argument empty.
void check_laid_in_place(const ooc::Hlbvh& h, const ooc::WideHlbvh& w, const ooc::WidenConfig& in_place) {
  const ooc::WideHlbvh direct = ooc::widen_hlbvh(h, in_place);
  ooc::WideHlbvh copy = w;
  const ooc::WideHlbvh laid = ooc::lay_corners_in_place(std::move(copy));
  CHECK(copy.treelets.empty());
  CHECK(copy.segments.empty());
  // Byte for byte (memcmp is not given the null data of an empty vector).
  auto same_bytes = [](const auto& a, const auto& b) {
    return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), sizeof(a[0]) * a.size()) == 0);
  };
  CHECK(same_bytes(laid.treelets, direct.treelets));
  CHECK(laid.segments == direct.segments);
  CHECK(laid.triangle_ids == direct.triangle_ids);
  CHECK(laid.primitive_count == direct.primitive_count);
  CHECK(same_bytes(laid.top_nodes, direct.top_nodes));
}

}  // namespace

TEST_CASE("wide: the collapse keeps every binary leaf and box, each triangle in one leaf, over the same geometry") {
  struct Case {
    std::string spec;
    std::uint64_t threshold;
    std::uint32_t leaf;
    std::uint32_t wide_leaf = 1;  // WidenConfig::leaf_triangles (the default is 3)
    bool corners_in_place = false;
  };
  const std::string bunny = std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj";
  for (const Case& c : {Case{bunny, 2048, 1}, Case{bunny, 16384, 4}, Case{"builtin:soup:triangles=5000", 512, 1},
                        Case{"builtin:shelves:copies=1:shelves=1", 4096, 1}, Case{bunny, 2048, 1, 3},
                        Case{bunny, 2048, 1, 3, true}, Case{bunny, 16384, 4, 1, true},
                        Case{"builtin:soup:triangles=5000", 512, 1, 8, true}}) {
    CAPTURE(c.spec);
    CAPTURE(c.leaf);
    CAPTURE(c.wide_leaf);
    CAPTURE(c.corners_in_place);
    const ooc::LoadedScene loaded = ooc::load_scene(c.spec);
    const ooc::Hlbvh h = ooc_test::build_hlbvh(loaded.scene.view(), c.threshold, c.leaf);
    ooc::WidenConfig widen;
    widen.leaf_triangles = c.wide_leaf;
    widen.corners_in_place = c.corners_in_place;
    const ooc::WideHlbvh w = ooc::widen_hlbvh(h, widen);
    REQUIRE(w.treelets.size() == h.treelets.size());
    CHECK(w.triangle_ids == h.triangle_ids);
    check_top(h, w);
    std::uint64_t wide_nodes = 0, binary_leaves = 0, wide_leaves = 0;
    for (std::size_t k = 0; k < h.treelets.size(); ++k) {
      check_treelet(h, w, k, std::max(c.leaf, c.wide_leaf), wide_leaves);
      wide_nodes += w.treelets[k].node_count;
      const ooc::TreeletView b = h.treelet(k);
      for (std::uint32_t j = 0; j < b.node_count; ++j) binary_leaves += b.links[j].is_inner() ? 0 : 1;
    }
    // Laying the corners in place from this form gives what widening in place gives, bit
    // for bit (and a form already in place comes back as it is).
    {
      ooc::WidenConfig in_place = widen;
      in_place.corners_in_place = true;
      check_laid_in_place(h, w, in_place);
    }
    // The binary leaves are the wide leaves (fewer when the cost makes small subtrees
    // leaves), and the collapse removes most nodes: a binary tree of n leaves has n - 1
    // inner nodes, a full 8-wide one (n - 1) / 7.
    if (c.wide_leaf == 1) CHECK(wide_leaves == binary_leaves);
    if (c.wide_leaf > 1) CHECK(wide_leaves < binary_leaves);
    CHECK(2 * wide_nodes < binary_leaves);
    MESSAGE(c.spec, " (leaf ", c.leaf, "): ", h.node_count() - h.top_links.size(), " binary treelet nodes, ", wide_nodes,
            " wide; ", h.structure_bytes(), " against ", w.structure_bytes(), " bytes");
  }
}

TEST_CASE("wide: the collapse costs no more than the greedy collapse or random ones") {
  // The least-cost collapse (Ylitie, Karras and Laine 2017) against other valid collapses
  // of the same binary treelets: the greedy one (largest area first) and eight random
  // opening orders a treelet. None may cost less; the greedy one should cost more
  // somewhere (else the cost would not be choosing anything).
  const std::string bunny = std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj";
  for (const std::string& spec : {bunny, std::string("builtin:soup:triangles=5000")})
    for (const std::uint32_t wide_leaf : {1u, 3u, 8u}) {
      CAPTURE(spec);
      CAPTURE(wide_leaf);
      const ooc::LoadedScene loaded = ooc::load_scene(spec);
      const ooc::Hlbvh h = ooc_test::build_hlbvh(loaded.scene.view(), 2048, 1);
      ooc::WidenConfig widen;
      widen.leaf_triangles = wide_leaf;
      const ooc::WideHlbvh w = ooc::widen_hlbvh(h, widen);
      std::mt19937 rng(7);
      std::uint64_t costlier_others = 0, cheaper_others = 0, greedy_costlier = 0;
      double least = 0, greedy = 0;
      for (std::size_t k = 0; k < h.treelets.size(); ++k) {
        const double ours = wide_cost(w.treelet(k).nodes, w.treelet(k).node_count), theirs = other_collapse_cost(h.treelet(k), wide_leaf, nullptr);
        least += ours;
        greedy += theirs;
        cheaper_others += theirs < ours * (1 - 1e-12) ? 1 : 0;
        greedy_costlier += theirs > ours * (1 + 1e-12) ? 1 : 0;
        for (int trial = 0; trial < 8; ++trial) {
          const double random = other_collapse_cost(h.treelet(k), wide_leaf, &rng);
          cheaper_others += random < ours * (1 - 1e-12) ? 1 : 0;
          costlier_others += random > ours * (1 + 1e-12) ? 1 : 0;
        }
      }
      CHECK(cheaper_others == 0);
      CHECK(greedy_costlier > 0);
      CHECK(costlier_others > 0);
      MESSAGE(spec, " (wide leaves of ", wide_leaf, "): cost ", least, " against the greedy collapse's ", greedy);
    }
}

TEST_CASE("wide: the collapse's cost is the least of every collapse, on small random trees") {
  // Brute force: every set of at most eight lanes under every wide node of random trees of
  // 1 to 12 leaves (1 to 4 triangles each), wide leaves of 1 to 8; and the form valid:
  // every triangle in one leaf, leaves over binary leaves or subtrees of at most the
  // wide leaf size, children after parents, two lanes a node but a lone root.
  std::mt19937 rng(2017);
  std::uint64_t trees = 0, wrong_cost = 0, bad_form = 0, root_alone = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    const std::uint32_t leaf_triangles = std::vector<std::uint32_t>{1, 2, 3, 4, 8}[rng() % 5];
    const RandomTree t = random_tree(1 + std::uint32_t(rng() % 12), rng);
    std::vector<ooc::WideNode> out;
    ooc::detail::widen_binary_tree(t.boxes.data(), t.links.data(), std::uint32_t(t.links.size()), leaf_triangles, out);
    ++trees;
    const double ours = wide_cost(out.data(), std::uint32_t(out.size())), least = least_collapse_cost(t, leaf_triangles);
    wrong_cost += std::abs(ours - least) > 1e-12 * least ? 1 : 0;
    bad_form += form_faults(t, out, leaf_triangles);
    root_alone += out[0].live_lanes() == 1 ? 1 : 0;
  }
  CHECK(wrong_cost == 0);
  CHECK(bad_form == 0);
  CHECK(root_alone > 0);  // single-leaf trees and small roots made one leaf
  MESSAGE(trees, " random trees, ", root_alone, " of them one leaf lane at the root");
}

TEST_CASE("wide: boxes with NaN or infinite coordinates still collapse to a valid form") {
  // The cost is NaN or infinite there; the form must still hold every triangle in one
  // leaf, leaves no larger than allowed (unless binary leaves), two lanes a node.
  std::mt19937 rng(5);
  std::uint64_t bad_form = 0, trees = 0;
  for (int trial = 0; trial < 200; ++trial) {
    RandomTree t = random_tree(2 + std::uint32_t(rng() % 20), rng);
    const std::size_t j = rng() % t.boxes.size();
    const float odd = trial % 2 == 0 ? std::numeric_limits<float>::quiet_NaN() : std::numeric_limits<float>::infinity();
    t.boxes[j].hi.x = odd;
    if (trial % 4 == 1) t.boxes[0].hi.y = odd;  // the root's box too
    for (const std::uint32_t leaf_triangles : {1u, 3u}) {
      std::vector<ooc::WideNode> out;
      ooc::detail::widen_binary_tree(t.boxes.data(), t.links.data(), std::uint32_t(t.links.size()), leaf_triangles, out);
      ++trees;
      bad_form += form_faults(t, out, leaf_triangles);
    }
  }
  CHECK(trees == 400);
  CHECK(bad_form == 0);
}

TEST_CASE("wide: the widening gives the same bits on one thread and on four") {
  // The treelets widen in parallel; each one's form must depend on its tree alone.
  const std::string bunny = std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj";
  const ooc::LoadedScene loaded = ooc::load_scene(bunny);
  const ooc::Hlbvh h = ooc_test::build_hlbvh(loaded.scene.view(), 2048, 1);
  const int before = omp_get_max_threads();
  ooc::WidenConfig widen;
  widen.corners_in_place = true;
  omp_set_num_threads(1);
  const ooc::WideHlbvh one = ooc::widen_hlbvh(h, widen);
  omp_set_num_threads(4);
  const ooc::WideHlbvh four = ooc::widen_hlbvh(h, widen);
  omp_set_num_threads(before);
  REQUIRE(one.treelets.size() > 4);
  CHECK(one.segments == four.segments);
  CHECK(one.top_nodes.size() == four.top_nodes.size());
  CHECK(std::memcmp(one.top_nodes.data(), four.top_nodes.data(), sizeof(ooc::WideNode) * one.top_nodes.size()) == 0);
  CHECK(std::memcmp(one.treelets.data(), four.treelets.data(), sizeof(ooc::WideTreeletSegment) * one.treelets.size()) == 0);
}

TEST_CASE("wide: the corners laid in place from the indexed form, for no triangle, one and two") {
  ooc::WidenConfig in_place;
  in_place.corners_in_place = true;
  check_laid_in_place(ooc::Hlbvh{}, ooc::widen_hlbvh(ooc::Hlbvh{}), in_place);
  for (const char* spec : {"builtin:soup:triangles=1", "builtin:soup:triangles=2"})
    for (std::uint64_t threshold : {1, 1024}) {
      CAPTURE(spec);
      CAPTURE(threshold);
      const ooc::LoadedScene loaded = ooc::load_scene(spec);
      const ooc::Hlbvh h = ooc_test::build_hlbvh(loaded.scene.view(), threshold);
      check_laid_in_place(h, ooc::widen_hlbvh(h), in_place);
    }
}

TEST_CASE("wide: the eight-lane box test gives the scalar slab test's bits lane by lane") {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> coord(-4.0f, 4.0f);
  const float inf = __builtin_huge_valf();
  // Values that meet the slab test's special cases: zero components (inverse +-inf), box
  // planes through the origin (0 * inf = NaN), flat and infinite boxes, the empty box.
  const float specials[] = {0.0f, -0.0f, 1.0f, -1.0f, inf, -inf, 1e-38f, 3e38f};
  std::uint64_t lanes = 0, differ = 0, scalar_differ = 0, met = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    auto pick = [&](bool special) { return special ? specials[rng() % 8] : coord(rng); };
    const bool odd = trial % 3 == 0;
    Ray ray{{pick(odd && rng() % 2), pick(odd && rng() % 2), pick(odd && rng() % 2)}, 0.0f,
            {pick(odd && rng() % 2), pick(odd && rng() % 2), pick(odd && rng() % 2)}, inf};
    if (!std::isfinite(ray.origin.x) || !std::isfinite(ray.origin.y) || !std::isfinite(ray.origin.z)) continue;
    if (ray.direction.x == 0 && ray.direction.y == 0 && ray.direction.z == 0) ray.direction.x = 1.0f;
    ray.tmax = (trial % 5 == 0) ? 2.0f : inf;
    const ooc::BoxRay r = ooc::make_box_ray(ray);
    const ooc::WideBoxRay wr = ooc::make_wide_box_ray(r);
    ooc::WideNode n{};
    ooc::Aabb boxes[ooc::wide_lanes];
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l) {
      ooc::Aabb& b = boxes[l];
      if ((trial + l) % 11 == 0) {
        b = ooc::Aabb::empty();
      } else {
        const bool special = (trial + l) % 4 == 0;
        float p[3], q[3];
        for (int a = 0; a < 3; ++a) {
          p[a] = pick(special && rng() % 2);
          q[a] = (rng() % 7 == 0) ? p[a] : pick(special && rng() % 2);  // some flat boxes
          if (p[a] > q[a]) std::swap(p[a], q[a]);
        }
        b = ooc::Aabb{{p[0], p[1], p[2]}, {q[0], q[1], q[2]}};
      }
      n.set_box(l, b);
    }
    float tn[ooc::wide_lanes], ts[ooc::wide_lanes];
    const std::uint32_t mask = ooc::intersect_wide(wr, n, ray.tmin, ray.tmax, tn);
    const std::uint32_t scalar = ooc::detail::intersect_wide_scalar(wr, n, ray.tmin, ray.tmax, ts);
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l) {
      float t = 0.0f;
      const bool hit = ooc::intersect_box(r, boxes[l], ray.tmin, ray.tmax, t);
      ++lanes;
      met += hit ? 1 : 0;
      const bool lane_hit = (mask >> l) & 1u, scalar_hit = (scalar >> l) & 1u;
      differ += (lane_hit != hit || (hit && std::memcmp(&tn[l], &t, sizeof t) != 0)) ? 1 : 0;
      scalar_differ += (scalar_hit != hit || (hit && std::memcmp(&ts[l], &t, sizeof t) != 0)) ? 1 : 0;
    }
  }
  CHECK(differ == 0);
  CHECK(scalar_differ == 0);
  CHECK(met > lanes / 20);  // the boxes are met often enough to compare entry distances
  CHECK(met < lanes);
}

TEST_CASE("wide: the wide walk gives the binary walk's hits bit for bit") {
  const std::string bunny = std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj";
  for (const std::string& spec : {bunny, std::string("builtin:soup:triangles=20000"),
                                  std::string("builtin:far:triangles=20000:offset=1000:size=0.05")}) {
    CAPTURE(spec);
    const ooc::LoadedScene loaded = ooc::load_scene(spec);
    const ooc::TriangleView view = loaded.scene.view();
    for (std::uint32_t leaf : {1u, 4u}) {
      CAPTURE(leaf);
      const ooc::Hlbvh h = ooc_test::build_hlbvh(view, 1024, leaf);
      std::vector<Ray> rays = ooc_test::scene_rays(view, loaded.scene.bounds(), 5000, 11 + leaf);
      for (bool in_place : {false, true}) {
        CAPTURE(in_place);
        ooc::WidenConfig widen;
        widen.leaf_triangles = leaf == 1 ? 1 : 8;  // subtrees of up to 8 as one leaf
        widen.corners_in_place = in_place;
        const ooc::WideHlbvh w = ooc::widen_hlbvh(h, widen);
        for (ooc::TriangleTest test : {ooc::TriangleTest::watertight, ooc::TriangleTest::fast}) {
          const Agreement a = compare_walks(h, w, rays, test);
          CHECK(a.same == rays.size());
          CHECK(a.hits > rays.size() / 4);
        }
      }
    }
  }
  // Rays from inside a closed mesh toward its shared vertices and edges (ties at equal t
  // broken the same way) and axis-parallel rays.
  const ooc_test::Mesh m = ooc_test::icosphere(3, 2.0f, {1.0f, 0.5f, -0.25f});
  const ooc::Scene scene = ooc_test::mesh_scene(m);
  const ooc::Hlbvh h = ooc_test::build_hlbvh(scene.view(), 256);
  std::vector<Ray> rays;
  const ooc::Vec3f o{1.0f, 0.5f, -0.25f};
  for (const ooc::Vec3f& v : m.vertices) rays.push_back(Ray{o, 0.0f, {v.x - o.x, v.y - o.y, v.z - o.z}, 1e30f});
  for (int axis = 0; axis < 3; ++axis)
    for (float sign : {1.0f, -1.0f}) {
      ooc::Vec3f d{0.0f, 0.0f, 0.0f};
      (axis == 0 ? d.x : axis == 1 ? d.y : d.z) = sign;
      for (const ooc::Vec3f& v : m.vertices) rays.push_back(Ray{v, 0.0f, d, 1e30f});
    }
  for (bool in_place : {false, true}) {
    CAPTURE(in_place);
    ooc::WidenConfig widen;
    widen.corners_in_place = in_place;
    const Agreement a = compare_walks(h, ooc::widen_hlbvh(h, widen), rays, ooc::TriangleTest::watertight);
    CHECK(a.same == rays.size());
    CHECK(a.hits > rays.size() / 2);
  }
}

TEST_CASE("wide: rays with NaN or infinite components miss, as in the binary walk, without touching unused lanes") {
  // Nodes of two and three children are common at the bottom of the collapse; such a ray
  // makes every slab NaN, the slab test ignores NaN, and only `live_lanes` keeps the walk
  // off the unused lanes.
  const ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  const ooc::Hlbvh h = ooc_test::build_hlbvh(loaded.scene.view(), 1024);
  const ooc::WideHlbvh w = ooc::widen_hlbvh(h);
  std::uint64_t partial = 0;
  for (std::size_t k = 0; k < w.treelets.size(); ++k) {
    const ooc::WideTreeletView v = w.treelet(k);
    for (std::uint32_t i = 0; i < v.node_count; ++i) partial += v.nodes[i].live_lanes() != (1u << ooc::wide_lanes) - 1u ? 1 : 0;
  }
  REQUIRE(partial > 0);
  const float nan = __builtin_nanf(""), inf = __builtin_huge_valf();
  const ooc::Vec3f c = loaded.scene.bounds().lo;
  const std::vector<Ray> rays = {Ray{{nan, c.y, c.z}, 0.0f, {1.0f, 0.0f, 0.0f}, inf},
                                 Ray{{c.x, c.y, c.z}, 0.0f, {nan, 1.0f, 0.0f}, inf},
                                 Ray{{c.x, c.y, c.z}, 0.0f, {inf, inf, inf}, inf},
                                 Ray{{c.x, c.y, c.z}, 0.0f, {-inf, inf, -inf}, inf},
                                 Ray{{c.x, c.y, c.z}, 0.0f, {1.0f, 1.0f, 1.0f}, nan},
                                 Ray{{c.x, c.y, c.z}, nan, {1.0f, 1.0f, 1.0f}, inf}};
  const Agreement a = compare_walks(h, w, rays, ooc::TriangleTest::watertight);
  CHECK(a.same == rays.size());
  const Agreement f = compare_walks(h, w, rays, ooc::TriangleTest::fast);
  CHECK(f.same == rays.size());
}

TEST_CASE("wide: the stack need is live lanes - 1 a node plus the most an inner child needs") {
  // A wide node of `live` lanes; lane 0 inner (child `child`) when `child` != 0, the rest leaves.
  auto node = [](std::uint32_t live, std::uint32_t child) {
    ooc::WideNode n{};
    for (std::uint32_t l = 0; l < ooc::wide_lanes; ++l) {
      n.set_box(l, l < live ? ooc::Aabb{{0, 0, 0}, {1, 1, 1}} : ooc::Aabb::empty());
      n.child[l] = l == 0 && child != 0 ? child : l;
      n.count[l] = l >= live ? ooc::wide_empty_lane : (l == 0 && child != 0 ? 0u : 1u);
    }
    return n;
  };
  std::uint32_t height = 0;
  // A thin path of two-lane nodes needs one entry a level, as the binary walk does.
  std::vector<ooc::WideNode> path;
  for (std::uint32_t i = 0; i < 40; ++i) path.push_back(node(2, i + 1 < 40 ? i + 1 : 0));
  CHECK(ooc::wide_tree_stack(path.data(), std::uint32_t(path.size()), &height) == 40);
  CHECK(height == 39);
  // Nodes of four live lanes need three a level; a leaf-only root needs its lanes - 1.
  std::vector<ooc::WideNode> full = {node(4, 1), node(4, 2), node(3, 0)};
  CHECK(ooc::wide_tree_stack(full.data(), 3, &height) == 3 + 3 + 2);
  CHECK(height == 2);
  const ooc::WideNode leaves = node(4, 0);
  CHECK(ooc::wide_tree_stack(&leaves, 1) == 3);
  // Full 8-lane nodes need seven a level.
  std::vector<ooc::WideNode> wide = {node(8, 1), node(8, 0)};
  CHECK(ooc::wide_tree_stack(wide.data(), 2, &height) == 7 + 7);
  CHECK(height == 1);
  // The tracers refuse a top walk that needs more than the kernels' stack arrays hold,
  // deferred large roots included, and a treelet walk beyond its capacity.
  ooc::HlbvhDepths d_edge;
  d_edge.top_stack = ooc::max_traversal_stack - 8;
  d_edge.treelet_stack = ooc::max_wide_stack;
  d_edge.treelet_stack_capacity = ooc::max_wide_stack;
  CHECK_NOTHROW(ooc::check_stack_depths(d_edge, 8));
  CHECK_THROWS_AS(ooc::check_stack_depths(d_edge, 9), std::length_error);
  d_edge.treelet_stack = ooc::max_wide_stack + 1;
  CHECK_THROWS_AS(ooc::check_stack_depths(d_edge, 0), std::length_error);
  // On a built hierarchy: the top stack one more than its tree's need (the pushed-back large
  // root), the treelets' need at most wide_lanes - 1 a level and at least one.
  const ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  const ooc::Hlbvh h = ooc_test::build_hlbvh(loaded.scene.view(), 1024);
  const ooc::WideHlbvh w = ooc::widen_hlbvh(h);
  const ooc::HlbvhDepths d = ooc::hlbvh_depths(w);
  CHECK(d.top_stack == ooc::wide_tree_stack(w.top_nodes.data(), std::uint32_t(w.top_nodes.size())) + 1);
  CHECK(d.treelet_stack_capacity == ooc::max_wide_stack);
  std::uint32_t deepest = 0;
  for (std::size_t k = 0; k < w.treelets.size(); ++k) {
    const ooc::WideTreeletView v = w.treelet(k);
    std::uint32_t hk = 0;
    const std::uint32_t need = ooc::wide_tree_stack(v.nodes, v.node_count, &hk);
    CHECK(need <= (ooc::wide_lanes - 1) * (hk + 1));
    CHECK(need >= hk + 1);
    deepest = std::max(deepest, need);
  }
  CHECK(d.treelet_stack == deepest);
}

TEST_CASE("wide: a leaf with its corners in place keeps the scalar loop's hit, four lanes at a time") {
  // The oracle: `intersect_leaf` over the same triangles indexed, the loop the indexed
  // leaves run. Leaves of 1 to 9 triangles (one to three groups of lanes), fans sharing a
  // vertex and edges (equal t, the tie-break), flat triangles, the lanes the scalar test
  // decides (scales whose edge functions overflow, 1e25, or underflow to zero, 1e-25, or
  // to subnormals, 1e-19; one whose det overflows so that t is not finite, 1e19; a far
  // offset whose t cancels), a best hit already found (the cull and the tie at its t),
  // and a tmin above 0 (the range's lower end).
  std::mt19937 rng(23);
  std::uniform_real_distribution<float> unit(-1.0f, 1.0f);
  const float scales[] = {1.0f, 1e25f, 1e-25f, 1.0f, 1e19f, 1e-19f};
  std::uint64_t trials = 0, differ = 0, hits = 0, ties = 0, scaled_hits[6] = {0, 0, 0, 0, 0, 0};
  for (int trial = 0; trial < 60000; ++trial) {
    const int kind = trial % 6;
    const float scale = scales[kind];
    const ooc::Vec3f offset = kind == 3 ? ooc::Vec3f{1e6f, -2e6f, 5e5f} : ooc::Vec3f{0.0f, 0.0f, 0.0f};
    auto point = [&] { return ooc::Vec3f{unit(rng) * scale + offset.x, unit(rng) * scale + offset.y, unit(rng) * scale + offset.z}; };
    const std::uint32_t count = 1 + rng() % 9;
    const int variant = (trial / 6) % 3;  // independent of the scale
    const bool fan = variant == 0;
    std::vector<ooc::Vec3f> vertices;
    std::vector<std::uint32_t> indices;
    const ooc::Vec3f hub = point();
    for (std::uint32_t i = 0; i < count; ++i) {
      const ooc::Vec3f a = fan ? hub : point(), b = point();
      const ooc::Vec3f c = (trial % 17 == 0) ? b : point();  // some flat triangles
      for (const ooc::Vec3f& p : {a, b, c}) {
        indices.push_back(std::uint32_t(vertices.size()));
        vertices.push_back(p);
      }
    }
    const ooc::TreeletGeometry indexed{indices.data(), vertices.data(), count, std::uint32_t(vertices.size()), 4};
    std::vector<float> block(ooc::treelet_corner_words(count));
    ooc::write_leaf_corners(block.data(), count, [&](std::uint32_t i, std::uint32_t j) { return indexed.corner(i, j); });
    // A ray from a random point at a corner, an edge's midpoint or a random point of the leaf.
    const ooc::Vec3f o = point();
    const std::uint32_t tri = rng() % count;
    const ooc::Vec3f a = indexed.corner(tri, 0), b = indexed.corner(tri, 1);
    ooc::Vec3f target = trial % 5 == 0 ? a : trial % 5 == 1 ? ooc::Vec3f{(a.x + b.x) / 2, (a.y + b.y) / 2, (a.z + b.z) / 2} : point();
    const float tmin = variant == 1 ? 0.5f : 0.0f;  // the target at t = 1
    const Ray ray{o, tmin, {target.x - o.x, target.y - o.y, target.z - o.z}, __builtin_huge_valf()};
    if (ray.direction.x == 0.0f && ray.direction.y == 0.0f && ray.direction.z == 0.0f) continue;
    const ooc::RayPrecomputed r = ooc::precompute_ray(ray);
    for (ooc::TriangleTest test : {ooc::TriangleTest::watertight, ooc::TriangleTest::fast}) {
      Hit start = ooc::miss_hit(ray.tmax);
      if (trial % 7 == 0) {  // a hit found before this leaf, at a triangle's own t sometimes
        Hit first_pass = start;
        ooc::intersect_leaf<ooc::TriangleTest::watertight>(indexed, 100, 0, count, r, tmin, first_pass);
        start.t = first_pass.hit() && (trial / 7) % 2 == 0 ? first_pass.t : 1.5f;
        start.triangle = 100 + count / 2;
      }
      Hit loop = start, lanes = start;
      const std::uint32_t first = 100;  // sorted position of the leaf's first triangle
      if (test == ooc::TriangleTest::watertight) {
        ooc::intersect_leaf<ooc::TriangleTest::watertight>(indexed, first, 0, count, r, tmin, loop);
        ooc::intersect_leaf_corners<ooc::TriangleTest::watertight>(block.data(), first, count, r, tmin, lanes);
      } else {
        ooc::intersect_leaf<ooc::TriangleTest::fast>(indexed, first, 0, count, r, tmin, loop);
        ooc::intersect_leaf_corners<ooc::TriangleTest::fast>(block.data(), first, count, r, tmin, lanes);
      }
      ++trials;
      differ += ooc_test::same_hit(loop, lanes) ? 0 : 1;
      const bool found = loop.triangle != start.triangle;
      hits += found ? 1 : 0;
      ties += found && loop.t == start.t ? 1 : 0;
      scaled_hits[kind] += found ? 1 : 0;
    }
  }
  CHECK(differ == 0);
  CHECK(hits > trials / 10);
  CHECK(ties > 0);
  for (std::uint64_t h : scaled_hits) CHECK(h > 100);  // every scale hits, the extremes included
}
