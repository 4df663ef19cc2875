// SAH cost against hand-computed trees (areas relative to the root, inner nodes and
// triangles cost 1), the zero-area fallbacks (segment, point) and a flat scene; and
// Embree's trees built with rtcBuildBVH convert to canonical form, validate, and are
// costed by the same formula.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/scene.hpp>

#include "bvh_test_util.hpp"
#include "embree_trees.hpp"

namespace {

// Four primitives along x: box i is [i, i + 0.5] x extent_y x extent_z; codes 1, 2, 4, 5
// give the tree ((0, 1), (2, 3)).
ooc::BvhTree four(float ey, float ez, std::uint32_t leaf, std::vector<ooc::Aabb>* boxes_out = nullptr) {
  std::vector<ooc::Aabb> boxes(4);
  for (int i = 0; i < 4; ++i) boxes[i] = ooc::Aabb{{float(i), 0, 0}, {float(i) + 0.5f, ey, ez}};
  if (boxes_out != nullptr) *boxes_out = boxes;
  ooc::ReferenceBuildConfig config;
  config.leaf_size = leaf;
  return ooc::build_reference_tree({1, 2, 4, 5}, boxes, config);
}

}  // namespace

TEST_CASE("bvh sah: hand-computed costs") {
  // Areas: root 2(3.5 + 1 + 3.5) = 16, the two inner children 8, the leaves 4.
  // 1 (root) + 2 * 8/16 (inner) + 4 * 4/16 * 1 (leaves) = 3.
  CHECK(ooc::sah_cost(four(1, 1, 1)) == doctest::Approx(3.0).epsilon(1e-12));
  // Leaves of 2: 1 + 2 * (8/16 * 2 triangles) = 3.
  CHECK(ooc::sah_cost(four(1, 1, 2)) == doctest::Approx(3.0).epsilon(1e-12));
  // Other costs: inner 2, triangle 3: 2 + 2 * 0.5 * 2 + 4 * 0.25 * 3 = 7.
  ooc::SahCosts costs;
  costs.inner_cost = 2;
  costs.primitive_cost = 3;
  CHECK(ooc::sah_cost(four(1, 1, 1), costs) == doctest::Approx(7.0).epsilon(1e-12));
  // One leaf of all four: 4 triangles at ratio 1.
  CHECK(ooc::sah_cost(four(1, 1, 4)) == doctest::Approx(4.0).epsilon(1e-12));
  CHECK(ooc::box_area(ooc::Aabb{{0, 0, 0}, {1, 2, 3}}) == 22.0);
  CHECK(ooc::box_area(ooc::Aabb::empty()) == 0.0);
  CHECK(ooc::sah_cost(ooc::BvhTree{}) == 0.0);
}

TEST_CASE("bvh sah: flat, segment and point scenes never give NaN") {
  // Flat (z extent 0): areas 2 dx dy: root 7, inner 3, leaves 1: 1 + 2 * 3/7 + 4 * 1/7.
  CHECK(ooc::sah_cost(four(1, 0, 1)) == doctest::Approx(1.0 + 10.0 / 7.0).epsilon(1e-12));
  // A segment (zero area): half perimeters 3.5, 1.5, 0.5: 1 + 2 * 1.5/3.5 + 4 * 0.5/3.5.
  CHECK(ooc::sah_cost(four(0, 0, 1)) == doctest::Approx(1.0 + 5.0 / 3.5).epsilon(1e-12));
  // A point: every ratio 1, so inner nodes plus triangles: 3 + 4.
  const std::vector<ooc::Aabb> point(4, ooc::Aabb{{2, 2, 2}, {2, 2, 2}});
  const ooc::BvhTree tree = ooc::build_reference_tree({1, 2, 4, 5}, point);
  CHECK(ooc::sah_cost(tree) == 7.0);
  // Boxes near FLT_MAX do not overflow.
  const float big = 3.0e38f;
  const std::vector<ooc::Aabb> huge = {ooc::Aabb{{-big, -big, -big}, {0, 0, 0}}, ooc::Aabb{{0, 0, 0}, {big, big, big}}};
  const double cost = ooc::sah_cost(ooc::build_reference_tree({0, 1}, huge));
  CHECK(std::isfinite(cost));
  CHECK(cost == doctest::Approx(1.5).epsilon(1e-9));  // 1 + 2 * 1/4
}

TEST_CASE("bvh sah: Embree trees convert to canonical form, validate and are costed alike") {
  ooc_test::EmbreeDevice device("threads=2");
  auto run = [&](const std::vector<ooc::Aabb>& boxes, RTCBuildQuality quality, std::uint32_t leaf) {
    CAPTURE(boxes.size());
    CAPTURE(int(quality));
    CAPTURE(leaf);
    ooc_test::EmbreeTree et = ooc_test::build_embree_tree(device.get(), boxes.data(), boxes.size(), quality, leaf);
    // The order is a permutation of the input primitives.
    std::vector<std::uint64_t> sorted = et.order;
    std::sort(sorted.begin(), sorted.end());
    bool permutation = sorted.size() == boxes.size();
    for (std::size_t i = 0; permutation && i < sorted.size(); ++i) permutation = sorted[i] == i;
    CHECK(permutation);
    auto box_of = [&](std::uint64_t i) { return boxes[et.order[i]]; };
    ooc::ValidateOptions options;
    options.leaf_size = leaf;
    const ooc::BvhValidation report = ooc::validate_tree(et.tree, box_of, options);
    CHECK_MESSAGE(report.ok(), report.summary());
    // Refit with our unions: tight, and the same cost as with Embree's own boxes.
    ooc::BvhTree refit = et.tree;
    ooc::refit_tree_boxes(refit, box_of);
    options.tight_boxes = true;
    CHECK(ooc::validate_tree(refit, box_of, options).ok());
    const double cost = ooc::sah_cost(et.tree), refit_cost = ooc::sah_cost(refit);
    CHECK(std::isfinite(cost));
    CHECK(refit_cost == doctest::Approx(cost).epsilon(1e-5));
    return refit_cost;
  };
  for (std::uint32_t leaf : {1u, 4u}) {
    for (RTCBuildQuality q : {RTC_BUILD_QUALITY_LOW, RTC_BUILD_QUALITY_MEDIUM, RTC_BUILD_QUALITY_HIGH}) {
      run(ooc_test::random_boxes(1, 81), q, leaf);
      run(ooc_test::random_boxes(2, 82), q, leaf);
      run(ooc_test::random_boxes(3000, 83), q, leaf);
      run(std::vector<ooc::Aabb>(500, ooc::Aabb{{1, 1, 1}, {2, 2, 2}}), q, leaf);  // identical triangles
    }
  }
  CHECK(ooc_test::build_embree_tree(device.get(), nullptr, 0, RTC_BUILD_QUALITY_LOW).tree.nodes.empty());

  // The bunny: Embree's SAH builder beats the radix tree by the same formula.
  ooc::LoadedScene loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  const ooc::ReferenceInput in = ooc::prepare_reference_input(loaded.scene.view());
  const ooc::BvhTree ours = ooc::build_reference_tree(in.codes, in.boxes);
  const double ours_cost = ooc::sah_cost(ours);
  const double low = run(in.boxes, RTC_BUILD_QUALITY_LOW, 1);
  const double medium = run(in.boxes, RTC_BUILD_QUALITY_MEDIUM, 1);
  MESSAGE("bunny SAH: radix tree " << ours_cost << ", Embree LOW " << low << ", MEDIUM " << medium);
  CHECK(medium < ours_cost);
  CHECK(medium < low);
}
