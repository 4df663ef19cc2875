// The validator passes correct trees and catches every kind of corruption injected into
// one: a primitive missing, a primitive in two leaves, a box shrunk (inner and leaf), a
// child or parent link broken, a cycle, an orphan, a leaf too large, a node out of
// canonical order, the wrong node count, NaN boxes; and it says so in words.
#include <doctest/doctest.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>

#include "bvh_test_util.hpp"

namespace {

struct Fixture {
  std::vector<std::uint64_t> codes = ooc_test::random_sorted_codes(257, 60, 71);
  std::vector<ooc::Aabb> boxes = ooc_test::random_boxes(257, 72);
  ooc::BvhTree tree;
  explicit Fixture(std::uint32_t leaf = 1) {
    ooc::ReferenceBuildConfig config;
    config.leaf_size = leaf;
    tree = ooc::build_reference_tree(codes, boxes, config);
  }
  // First leaf and first inner node below the root.
  std::size_t a_leaf() const {
    for (std::size_t i = 0; i < tree.nodes.size(); ++i)
      if (tree.nodes[i].is_leaf()) return i;
    return 0;
  }
  std::size_t an_inner_below_root() const {
    for (std::size_t i = 1; i < tree.nodes.size(); ++i)
      if (!tree.nodes[i].is_leaf()) return i;
    return 0;
  }
};

ooc::BvhValidation check(const ooc::BvhTree& tree, const std::vector<ooc::Aabb>& boxes, std::uint32_t leaf = 1,
                         bool tight = false) {
  ooc::ValidateOptions options;
  options.leaf_size = leaf;
  options.tight_boxes = tight;
  return ooc::validate_tree(tree, boxes, options);
}

// The report fails and one of its messages contains `words`.
void expect_failure(const ooc::BvhValidation& report, const std::string& words) {
  CAPTURE(words);
  CAPTURE(report.summary());
  CHECK_FALSE(report.ok());
  bool found = false;
  for (const std::string& m : report.messages) found = found || m.find(words) != std::string::npos;
  CHECK(found);
}

}  // namespace

TEST_CASE("bvh validate: correct trees pass, empty and single ones included") {
  Fixture f;
  const ooc::BvhValidation report = check(f.tree, f.boxes, 1, true);
  CHECK_MESSAGE(report.ok(), report.summary());
  CHECK(report.summary() == "valid");
  Fixture f4(4);
  CHECK(check(f4.tree, f4.boxes, 4, true).ok());
  CHECK(check(f4.tree, f4.boxes, 16, true).ok());
  CHECK(check(ooc::build_reference_tree({}, {}), {}).ok());
  const auto one = ooc_test::random_boxes(1, 5);
  const ooc::BvhTree single = ooc::build_reference_tree({9}, one);
  REQUIRE(single.nodes.size() == 1);
  CHECK(check(single, one, 1, true).ok());
}

TEST_CASE("bvh validate: a primitive missing from every leaf") {
  Fixture f;
  // The leftmost leaf moves onto its neighbour's primitive: its own is in no leaf.
  ooc::BvhTree t = f.tree;
  const std::size_t leaf = f.a_leaf();
  t.nodes[leaf].first += 1;  // now covers the primitive of the next leaf; its own is lost
  const ooc::BvhValidation report = check(t, f.boxes);
  expect_failure(report, "primitive " + std::to_string(f.tree.nodes[leaf].first) + " is in no leaf");
  expect_failure(report, "in 2 leaves");
  expect_failure(report, "do not partition");
}

TEST_CASE("bvh validate: a primitive in two leaves is named by the coverage count") {
  Fixture f(4);
  // A leaf grows over its neighbour's first primitive (box grown too, so only the
  // overlap is wrong).
  ooc::BvhTree t = f.tree;
  std::size_t leaf = 0;
  for (std::size_t i = 0; i < t.nodes.size(); ++i)
    if (t.nodes[i].is_leaf() && t.nodes[i].count < 4 && t.nodes[i].first + t.nodes[i].count < f.codes.size()) {
      leaf = i;
      break;
    }
  REQUIRE(leaf != 0);
  t.nodes[leaf].count += 1;
  t.nodes[leaf].box.grow(f.boxes[t.nodes[leaf].first + t.nodes[leaf].count - 1]);
  const ooc::BvhValidation report = check(t, f.boxes, 4);
  expect_failure(report, "is in 2 leaves");
}

TEST_CASE("bvh validate: a shrunk box, inner or leaf") {
  Fixture f;
  {
    ooc::BvhTree t = f.tree;
    t.nodes[0].box.hi.x = std::nextafter(t.nodes[0].box.hi.x, 0.0f);
    expect_failure(check(t, f.boxes), "node 0: box");
  }
  {
    ooc::BvhTree t = f.tree;
    const std::size_t inner = f.an_inner_below_root();
    t.nodes[inner].box.lo.y = std::nextafter(t.nodes[inner].box.lo.y, 10.0f);
    expect_failure(check(t, f.boxes), "node " + std::to_string(inner) + ": box");
  }
  {
    ooc::BvhTree t = f.tree;
    const std::size_t leaf = f.a_leaf();
    t.nodes[leaf].box.hi.z = std::nextafter(t.nodes[leaf].box.hi.z, 0.0f);
    expect_failure(check(t, f.boxes), "does not enclose primitive");
  }
  {
    // A box grown a little still encloses, but is not tight.
    ooc::BvhTree t = f.tree;
    const std::size_t leaf = f.a_leaf();
    t.nodes[leaf].box.lo.x -= 0.25f;
    CHECK(check(t, f.boxes).ok());
    expect_failure(check(t, f.boxes, 1, true), "is not the union");
  }
  {
    ooc::BvhTree t = f.tree;
    t.nodes[5].box.lo.x = std::numeric_limits<float>::quiet_NaN();
    expect_failure(check(t, f.boxes), "NaN");
  }
}

TEST_CASE("bvh validate: broken links") {
  Fixture f;
  const std::size_t inner = f.an_inner_below_root();
  {
    ooc::BvhTree t = f.tree;
    t.nodes[t.nodes[inner].left].parent = 0;
    expect_failure(check(t, f.boxes), "names parent 0");
  }
  {
    ooc::BvhTree t = f.tree;
    t.nodes[inner].right = std::uint32_t(t.nodes.size() + 3);
    expect_failure(check(t, f.boxes), "out of range");
  }
  {
    ooc::BvhTree t = f.tree;
    t.nodes[inner].right = ooc::bvh_no_node;
    expect_failure(check(t, f.boxes), "has one child");
  }
  {
    // A cycle: a child points back at the root.
    ooc::BvhTree t = f.tree;
    const std::uint32_t child = t.nodes[inner].left;
    if (t.nodes[child].is_leaf()) {
      t.nodes[child].left = 0;
      t.nodes[child].right = 1;
    } else {
      t.nodes[child].right = 0;
    }
    expect_failure(check(t, f.boxes), "reached twice");
  }
  {
    // Both children the same node: the other subtree is orphaned.
    ooc::BvhTree t = f.tree;
    const std::uint32_t lost = t.nodes[inner].right;
    t.nodes[inner].right = t.nodes[inner].left;
    const ooc::BvhValidation report = check(t, f.boxes);
    expect_failure(report, "both children");
    expect_failure(report, "node " + std::to_string(lost) + " is not reachable");
  }
  {
    ooc::BvhTree t = f.tree;
    t.nodes[0].parent = 3;
    expect_failure(check(t, f.boxes), "the root has parent 3");
  }
}

TEST_CASE("bvh validate: shape, leaf size and canonical order") {
  Fixture f(4);
  // Leaves of up to 4 are too large for leaf size 2, and leaf size 1 wants 2n - 1 nodes.
  expect_failure(check(f.tree, f.boxes, 2), "exceeds leaf size 2");
  expect_failure(check(f.tree, f.boxes, 1), "expected 2n - 1");
  Fixture g;
  ooc::BvhTree t = g.tree;
  // Swap the children of the root: the right subtree's root is now visited first.
  std::swap(t.nodes[0].left, t.nodes[0].right);
  const ooc::BvhValidation swapped = check(t, g.boxes);
  expect_failure(swapped, "not in canonical order");
  expect_failure(swapped, "do not partition");
  // The order check can be switched off for trees not yet canonicalized; the ranges still fail.
  ooc::ValidateOptions options;
  options.canonical_order = false;
  const ooc::BvhValidation unordered = ooc::validate_tree(t, g.boxes, options);
  CHECK_FALSE(unordered.ok());
  for (const std::string& m : unordered.messages) CHECK(m.find("canonical") == std::string::npos);
  // Root range and primitive count.
  ooc::BvhTree u = g.tree;
  u.primitive_count += 1;
  expect_failure(ooc::validate_tree(u, [&](std::uint64_t i) { return g.boxes[i % g.boxes.size()]; }), "the root covers");
  expect_failure(check(g.tree, std::vector<ooc::Aabb>(3)), "boxes were given");
  ooc::BvhTree none = g.tree;
  none.nodes.clear();
  expect_failure(check(none, g.boxes), "no nodes for 257 primitives");
}

TEST_CASE("bvh validate: failures past max_messages are counted, not described") {
  Fixture f;
  ooc::BvhTree t = f.tree;
  for (ooc::BvhNode& node : t.nodes) node.box = ooc::Aabb{{0, 0, 0}, {0, 0, 0}};
  ooc::ValidateOptions options;
  options.max_messages = 3;
  const ooc::BvhValidation report = ooc::validate_tree(t, f.boxes, options);
  CHECK(report.messages.size() == 3);
  CHECK(report.failures >= f.boxes.size());
  CHECK(report.summary().find("...") != std::string::npos);
}
