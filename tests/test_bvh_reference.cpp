// The in-core reference builder equals a second, independent formulation (recursive,
// linear-scan splits) node for node on random, duplicated and all-equal codes, tiny sizes
// and leaf sizes 1, 4 and 16; it has 2N - 1 nodes for leaf size 1 and passes the
// validator with tight boxes; canonical form, canonicalization and checksums behave; and
// on the bunny, the device setup stage and the serial reference input agree.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>
#include <random>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>

#include "backends.hpp"
#include "bvh_test_util.hpp"

namespace {

ooc::BvhTree build(const std::vector<std::uint64_t>& codes, const std::vector<ooc::Aabb>& boxes, std::uint32_t leaf) {
  ooc::ReferenceBuildConfig config;
  config.leaf_size = leaf;
  return ooc::build_reference_tree(codes, boxes, config);
}

void check_against_oracle(const std::vector<std::uint64_t>& codes, const std::vector<ooc::Aabb>& boxes,
                          std::uint32_t leaf) {
  CAPTURE(codes.size());
  CAPTURE(leaf);
  const ooc::BvhTree tree = build(codes, boxes, leaf);
  ooc_test::RecursiveRadixTree oracle(codes, boxes, leaf);
  CHECK(ooc_test::differences(tree, oracle.nodes()) == 0);
  ooc::ValidateOptions options;
  options.leaf_size = leaf;
  options.tight_boxes = true;
  const ooc::BvhValidation report = ooc::validate_tree(tree, boxes, options);
  CHECK_MESSAGE(report.ok(), report.summary());
  if (leaf == 1) CHECK(tree.nodes.size() == ooc::bvh_max_nodes(codes.size()));
  CHECK(tree.primitive_count == codes.size());
}

}  // namespace

TEST_CASE("bvh reference: the split rule, by hand") {
  // Highest differing bit of 0b0001 and 0b1100 is bit 3: the first code with it set.
  const std::uint64_t codes[] = {0b0001, 0b0010, 0b0111, 0b1000, 0b1100};
  CHECK(ooc::radix_tree_split(codes, 0, 5) == 3);
  // [0b0001, 0b0111]: bit 2, first set at index 2.
  CHECK(ooc::radix_tree_split(codes, 0, 3) == 2);
  // [0b0001, 0b0010]: bit 1, index 1.
  CHECK(ooc::radix_tree_split(codes, 0, 2) == 1);
  // Equal codes split by count at first + count / 2.
  const std::uint64_t same[] = {7, 7, 7, 7, 7, 7, 7};
  CHECK(ooc::radix_tree_split(same, 0, 7) == 3);
  CHECK(ooc::radix_tree_split(same, 2, 5) == 4);
  CHECK(ooc::radix_tree_split(same, 0, 2) == 1);
  // A range whose ends differ splits by bits even when it has duplicates inside.
  const std::uint64_t dup[] = {4, 4, 4, 4, 5};
  CHECK(ooc::radix_tree_split(dup, 0, 5) == 4);
  // The top bit.
  const std::uint64_t top[] = {0, ~std::uint64_t(0)};
  CHECK(ooc::radix_tree_split(top, 0, 2) == 1);
}

TEST_CASE("bvh reference: a hand-built tree of four primitives") {
  const std::vector<std::uint64_t> codes = {1, 2, 4, 5};
  std::vector<ooc::Aabb> boxes(4);
  for (int i = 0; i < 4; ++i) boxes[i] = ooc::Aabb{{float(i), 0, 0}, {float(i) + 0.5f, 1, 1}};
  const ooc::BvhTree tree = build(codes, boxes, 1);
  // 001 and 101 differ first at bit 2 (split at index 2), 01 | 10 at bit 1, 100 | 101 at
  // bit 0: ((0, 1), (2, 3)), stored in pre-order.
  REQUIRE(tree.nodes.size() == 7);
  const std::uint64_t first[] = {0, 0, 0, 1, 2, 2, 3}, count[] = {4, 2, 1, 1, 2, 1, 1};
  const std::uint32_t left[] = {1, 2, ooc::bvh_no_node, ooc::bvh_no_node, 5, ooc::bvh_no_node, ooc::bvh_no_node};
  const std::uint32_t right[] = {4, 3, ooc::bvh_no_node, ooc::bvh_no_node, 6, ooc::bvh_no_node, ooc::bvh_no_node};
  for (int i = 0; i < 7; ++i) {
    CAPTURE(i);
    CHECK(tree.nodes[i].first == first[i]);
    CHECK(tree.nodes[i].count == count[i]);
    CHECK(tree.nodes[i].left == left[i]);
    CHECK(tree.nodes[i].right == right[i]);
  }
  CHECK(tree.nodes[0].box == ooc::Aabb{{0, 0, 0}, {3.5f, 1, 1}});
  CHECK(tree.nodes[4].box == ooc::Aabb{{2, 0, 0}, {3.5f, 1, 1}});
  CHECK(tree.nodes[3].parent == 1);
  CHECK(tree.nodes[0].parent == ooc::bvh_no_node);
}

TEST_CASE("bvh reference: equals the recursive oracle on random, duplicated and equal codes") {
  for (std::uint32_t leaf : {1u, 4u, 16u}) {
    // Tiny sizes.
    for (std::uint64_t n : {0u, 1u, 2u, 3u, 5u, 17u}) {
      check_against_oracle(ooc_test::random_sorted_codes(n, 60, n + 1), ooc_test::random_boxes(n, n + 7), leaf);
    }
    // Distinct-ish 60-bit codes, many duplicates (6 bits), pairs of duplicates, 64-bit codes.
    check_against_oracle(ooc_test::random_sorted_codes(3001, 60, 11), ooc_test::random_boxes(3001, 12), leaf);
    check_against_oracle(ooc_test::random_sorted_codes(2500, 6, 13), ooc_test::random_boxes(2500, 14), leaf);
    check_against_oracle(ooc_test::random_sorted_codes(999, 64, 15), ooc_test::random_boxes(999, 16), leaf);
    std::vector<std::uint64_t> pairs = ooc_test::random_sorted_codes(700, 60, 17);
    for (std::size_t i = 1; i < pairs.size(); i += 2) pairs[i] = pairs[i - 1];
    check_against_oracle(pairs, ooc_test::random_boxes(700, 18), leaf);
    // All equal (max value too), and all-equal runs between distinct codes.
    check_against_oracle(std::vector<std::uint64_t>(4097, 0), ooc_test::random_boxes(4097, 19), leaf);
    check_against_oracle(std::vector<std::uint64_t>(33, ~std::uint64_t(0)), ooc_test::random_boxes(33, 20), leaf);
    std::vector<std::uint64_t> runs;
    for (std::uint64_t v = 0; v < 5; ++v) runs.insert(runs.end(), 100 + 37 * v, v << 40);
    check_against_oracle(runs, ooc_test::random_boxes(runs.size(), 21), leaf);
  }
}

TEST_CASE("bvh reference: thousands of equal codes give a balanced tree, split at the middle") {
  const std::uint64_t n = 10000;
  const std::vector<std::uint64_t> codes(n, 12345);
  const std::vector<ooc::Aabb> boxes(n, ooc::Aabb{{0, 0, 0}, {1, 1, 1}});  // identical triangles
  const ooc::BvhTree tree = build(codes, boxes, 1);
  CHECK(tree.nodes.size() == 2 * n - 1);
  CHECK(ooc_test::tree_depth(tree) == 14);  // ceil(log2(10000))
  REQUIRE(!tree.nodes.empty());
  CHECK(tree.nodes[tree.nodes[0].left].count == n / 2);
  CHECK(tree.nodes[tree.nodes[0].right].count == n - n / 2);
  // Odd count: the left child gets floor(count / 2).
  const ooc::BvhTree odd = build(std::vector<std::uint64_t>(7, 1), std::vector<ooc::Aabb>(7, boxes[0]), 1);
  CHECK(odd.nodes[odd.nodes[0].left].count == 3);
  CHECK(odd.nodes[odd.nodes[0].right].count == 4);
}

TEST_CASE("bvh reference: leaves hold at most leaf_size primitives and splits stop at leaf_size") {
  const auto codes = ooc_test::random_sorted_codes(5000, 60, 31);
  const auto boxes = ooc_test::random_boxes(5000, 32);
  for (std::uint32_t leaf = 1; leaf <= 16; ++leaf) {
    const ooc::BvhTree tree = build(codes, boxes, leaf);
    std::uint64_t too_big = 0, splittable_leaf = 0, covered = 0;
    for (const ooc::BvhNode& node : tree.nodes) {
      if (node.is_leaf()) {
        too_big += node.count > leaf ? 1 : 0;
        covered += node.count;
      } else {
        splittable_leaf += node.count <= leaf ? 1 : 0;  // an inner node that should be a leaf
      }
    }
    CHECK(too_big == 0);
    CHECK(splittable_leaf == 0);
    CHECK(covered == 5000);
    CHECK(tree.leaf_size == leaf);
  }
}

TEST_CASE("bvh reference: bad input is refused with a message") {
  const std::vector<std::uint64_t> unsorted = {1, 3, 2};
  const auto boxes = ooc_test::random_boxes(3, 1);
  CHECK_THROWS_WITH_AS(build(unsorted, boxes, 1), doctest::Contains("not sorted at index 2"), std::invalid_argument);
  CHECK_THROWS_AS(build({1, 2, 3}, boxes, 0), std::invalid_argument);
  CHECK_THROWS_AS(ooc::build_reference_tree({1, 2}, boxes), std::invalid_argument);
}

TEST_CASE("bvh reference: building into a used tree reuses it and gives the same tree") {
  const auto codes = ooc_test::random_sorted_codes(2000, 60, 41);
  const auto boxes = ooc_test::random_boxes(2000, 42);
  const ooc::BvhTree fresh = build(codes, boxes, 1);
  ooc::BvhTree reused = build(ooc_test::random_sorted_codes(3000, 8, 43), ooc_test::random_boxes(3000, 44), 4);
  const ooc::BvhNode* storage = reused.nodes.data();
  ooc::build_reference_tree_into(reused, codes.data(), codes.size(), [&](std::uint64_t i) { return boxes[i]; });
  CHECK(ooc::same_tree(fresh, reused));
  CHECK(reused.nodes.data() == storage);
  ooc::build_reference_tree_into(reused, codes.data(), 0, [&](std::uint64_t i) { return boxes[i]; });
  CHECK(reused.nodes.empty());
  CHECK(reused.primitive_count == 0);
}

TEST_CASE("bvh tree: checksums are equal for equal trees and differ for one changed bit") {
  const auto codes = ooc_test::random_sorted_codes(1500, 60, 51);
  const auto boxes = ooc_test::random_boxes(1500, 52);
  const ooc::BvhTree a = build(codes, boxes, 1), b = build(codes, boxes, 1);
  CHECK(ooc::same_tree(a, b));
  CHECK(ooc::tree_checksum(a) == ooc::tree_checksum(b));
  // One box bit of one node.
  for (std::size_t node : {std::size_t(0), std::size_t(1), a.nodes.size() / 2, a.nodes.size() - 1}) {
    for (int coordinate = 0; coordinate < 6; ++coordinate) {
      ooc::BvhTree c = a;
      float* f = &c.nodes[node].box.lo.x + coordinate;
      std::uint32_t u;
      std::memcpy(&u, f, 4);
      u ^= 1u;  // the lowest mantissa bit
      std::memcpy(f, &u, 4);
      CHECK_FALSE(ooc::same_tree(a, c));
      CHECK(ooc::tree_checksum(a) != ooc::tree_checksum(c));
    }
  }
  // -0 and +0 are different bits.
  ooc::BvhTree z1 = a, z2 = a;
  z1.nodes[3].box.lo.x = 0.0f;
  z2.nodes[3].box.lo.x = -0.0f;
  CHECK(ooc::tree_checksum(z1) != ooc::tree_checksum(z2));
  // Other topology (leaf size), other ranges, other primitive counts.
  CHECK(ooc::tree_checksum(a) != ooc::tree_checksum(build(codes, boxes, 2)));
  ooc::BvhTree d = a;
  d.nodes.back().first ^= 1;
  CHECK(ooc::tree_checksum(a) != ooc::tree_checksum(d));
  ooc::BvhTree e = a;
  e.primitive_count += 1;
  CHECK(ooc::tree_checksum(a) != ooc::tree_checksum(e));
  // The empty tree has a fixed checksum, different from a one-primitive tree's.
  const ooc::BvhTree empty = build({}, {}, 1);
  CHECK(ooc::tree_checksum(empty) == ooc::tree_checksum(build({}, {}, 4)));
  CHECK(ooc::tree_checksum(empty) != ooc::tree_checksum(build({5}, ooc_test::random_boxes(1, 3), 1)));
}

TEST_CASE("bvh tree: canonicalization of a tree stored in BFS order gives the canonical tree back") {
  for (std::uint32_t leaf : {1u, 4u}) {
    const auto codes = ooc_test::random_sorted_codes(1200, 12, 61);
    const auto boxes = ooc_test::random_boxes(1200, 62);
    const ooc::BvhTree tree = build(codes, boxes, leaf);
    // Relabel in breadth-first order with the children swapped in storage order, and
    // scramble the parent links (canonicalization recomputes them).
    std::vector<std::uint32_t> bfs{0}, label(tree.nodes.size());
    for (std::size_t k = 0; k < bfs.size(); ++k) {
      const ooc::BvhNode& node = tree.nodes[bfs[k]];
      if (!node.is_leaf()) {
        bfs.push_back(node.right);
        bfs.push_back(node.left);
      }
    }
    REQUIRE(bfs.size() == tree.nodes.size());
    // Reverse BFS order: the root is last.
    for (std::size_t k = 0; k < bfs.size(); ++k) label[bfs[k]] = std::uint32_t(bfs.size() - 1 - k);
    std::vector<ooc::BvhNode> stored(tree.nodes.size());
    for (std::size_t i = 0; i < tree.nodes.size(); ++i) {
      ooc::BvhNode node = tree.nodes[i];
      if (!node.is_leaf()) {
        node.left = label[node.left];
        node.right = label[node.right];
      }
      node.parent = 12345;
      stored[label[i]] = node;
    }
    const ooc::BvhTree back = ooc::canonicalize_tree(stored, label[0], tree.primitive_count, leaf);
    CHECK(ooc::same_tree(back, tree));
    CHECK(ooc::tree_checksum(back) == ooc::tree_checksum(tree));
    // Ranges kept in leaves only: inner ranges are derived.
    std::vector<ooc::BvhNode> leaf_ranges = stored;
    for (ooc::BvhNode& node : leaf_ranges)
      if (!node.is_leaf()) node.first = node.count = 999999;
    CHECK(ooc::same_tree(ooc::canonicalize_tree(leaf_ranges, label[0], tree.primitive_count, leaf, true), tree));
    CHECK_FALSE(ooc::same_tree(ooc::canonicalize_tree(leaf_ranges, label[0], tree.primitive_count, leaf), tree));
    // A node no link reaches is refused.
    std::vector<ooc::BvhNode> extra = stored;
    extra.push_back(stored[0]);
    CHECK_THROWS_WITH_AS(ooc::canonicalize_tree(extra, label[0], tree.primitive_count, leaf),
                         doctest::Contains("1 of"), std::invalid_argument);
    // Broken links are refused.
    std::vector<ooc::BvhNode> cyclic = stored;
    cyclic[label[tree.nodes[0].left]].left = label[0];
    cyclic[label[tree.nodes[0].left]].right = label[tree.nodes[0].right];
    CHECK_THROWS_AS(ooc::canonicalize_tree(cyclic, label[0], tree.primitive_count, leaf), std::invalid_argument);
    std::vector<ooc::BvhNode> one_child = stored;
    one_child[label[0]].right = ooc::bvh_no_node;
    CHECK_THROWS_AS(ooc::canonicalize_tree(one_child, label[0], tree.primitive_count, leaf), std::invalid_argument);
  }
}

TEST_CASE("bvh reference: the bunny's Morton codes from the device setup stage") {
  ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  const ooc::Scene& scene = loaded.scene;
  const std::uint64_t n = scene.triangle_count();
  REQUIRE(n > 60000);
  // Device setup: codes and boxes per triangle, then a stable sort by code.
  auto device = ooc_test::make_device(2);
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 64ull << 20);
  std::vector<ooc::Aabb> boxes(n);
  std::vector<std::uint64_t> codes(n);
  ooc::compute_scene_setup(arena, scene, ooc::SetupOutputs{boxes.data(), nullptr, codes.data()});
  std::vector<std::uint64_t> order(n);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](std::uint64_t a, std::uint64_t b) { return codes[a] < codes[b]; });
  std::vector<std::uint64_t> sorted_codes(n);
  std::vector<ooc::Aabb> sorted_boxes(n);
  for (std::uint64_t i = 0; i < n; ++i) {
    sorted_codes[i] = codes[order[i]];
    sorted_boxes[i] = boxes[order[i]];
  }
  // The serial reference input is the same order, codes and boxes.
  const ooc::ReferenceInput serial = ooc::prepare_reference_input(scene.view());
  CHECK(serial.codes == sorted_codes);
  CHECK(serial.triangles == order);
  CHECK(std::memcmp(serial.boxes.data(), sorted_boxes.data(), n * sizeof(ooc::Aabb)) == 0);
  CHECK(serial.bounds == scene.bounds());

  for (std::uint32_t leaf : {1u, 4u}) {
    const ooc::BvhTree tree = build(sorted_codes, sorted_boxes, leaf);
    ooc_test::RecursiveRadixTree oracle(sorted_codes, sorted_boxes, leaf);
    CHECK(ooc_test::differences(tree, oracle.nodes()) == 0);
    ooc::ValidateOptions options;
    options.leaf_size = leaf;
    options.tight_boxes = true;
    const ooc::BvhValidation report = ooc::validate_tree(tree, sorted_boxes, options);
    CHECK_MESSAGE(report.ok(), report.summary());
    if (leaf == 1) CHECK(tree.nodes.size() == 2 * n - 1);
    CHECK(tree.nodes[0].box == scene.bounds());
    const double sah = ooc::sah_cost(tree);
    CHECK(std::isfinite(sah));
    CHECK(sah > 1.0);
  }
}

TEST_CASE("bvh reference: identical, coplanar and far procedural scenes") {
  for (const char* spec : {"builtin:identical:triangles=3000", "builtin:coplanar:triangles=4000",
                           "builtin:far:triangles=3000", "builtin:soup:triangles=1", "builtin:soup:triangles=2"}) {
    CAPTURE(spec);
    const ooc::Scene scene = ooc::load_scene(spec).scene;
    const ooc::ReferenceInput in = ooc::prepare_reference_input(scene.view());
    for (std::uint32_t leaf : {1u, 4u}) {
      const ooc::BvhTree tree = build(in.codes, in.boxes, leaf);
      ooc::ValidateOptions options;
      options.leaf_size = leaf;
      options.tight_boxes = true;
      const ooc::BvhValidation report = ooc::validate_tree(tree, in.boxes, options);
      CHECK_MESSAGE(report.ok(), report.summary());
      ooc_test::RecursiveRadixTree oracle(in.codes, in.boxes, leaf);
      CHECK(ooc_test::differences(tree, oracle.nodes()) == 0);
      CHECK(std::isfinite(ooc::sah_cost(tree)));
      if (leaf == 1) CHECK(tree.nodes.size() == 2 * scene.triangle_count() - 1);
    }
    if (std::string(spec).find("identical") != std::string::npos) {
      // Every code equal: a balanced tree by count, depth ceil(log2 3000) = 12.
      CHECK(in.codes.front() == in.codes.back());
      CHECK(ooc_test::tree_depth(build(in.codes, in.boxes, 1)) == 12);
    }
  }
}
