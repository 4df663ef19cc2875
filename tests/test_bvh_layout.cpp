// The HLBVH output layout (bvh/hlbvh.hpp) and its in-core reference (bvh/hlbvh_reference.hpp):
// laying out the reference tree and reading it back in canonical form gives the same tree
// for every threshold and leaf size; each treelet's local geometry reproduces the scene's
// triangles; the byte figures follow the layout; damaged layouts are refused.
#include <doctest/doctest.h>

#include <cstdint>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/scene.hpp>

namespace {

struct Built {
  ooc::LoadedScene loaded;
  ooc::ReferenceInput input;
  std::vector<std::uint32_t> ids;
};

Built bunny() {
  Built b;
  b.loaded = ooc::load_scene(std::string(OOC_SOURCE_DIR) + "/data/stanford-bunny.obj");
  b.input = ooc::prepare_reference_input(b.loaded.scene.view());
  b.ids.assign(b.input.triangles.begin(), b.input.triangles.end());
  return b;
}

}  // namespace

TEST_CASE("hlbvh layout: the reference tree survives the layout, for every threshold and leaf size") {
  const Built b = bunny();
  const ooc::TriangleView view = b.loaded.scene.view();
  for (std::uint32_t leaf : {1u, 4u}) {
    ooc::ReferenceBuildConfig config;
    config.leaf_size = leaf;
    const ooc::BvhTree tree = ooc::build_reference_tree(b.input.codes, b.input.boxes, config);
    for (std::uint64_t threshold : {std::uint64_t(1), std::uint64_t(64), std::uint64_t(16384), std::uint64_t(1) << 40}) {
      CAPTURE(leaf);
      CAPTURE(threshold);
      const ooc::Hlbvh h = ooc::layout_hlbvh(tree, view, b.ids.data(), threshold);
      const ooc::BvhTree back = ooc::hlbvh_canonical_tree(h);
      CHECK(ooc::same_tree(back, tree));
      // Top nodes are exactly the nodes above the threshold; each large root has a treelet.
      std::uint64_t above = 0, large = 0;
      const std::uint64_t t = ooc::effective_large_root_threshold(threshold, leaf);
      for (const ooc::BvhNode& node : tree.nodes) {
        above += node.count > t ? 1 : 0;
        large += node.count <= t && (node.parent == ooc::bvh_no_node || tree.nodes[node.parent].count > t) ? 1 : 0;
      }
      CHECK(h.top_links.size() == above + large);
      CHECK(h.treelets.size() == large);
      CHECK(h.node_count() == tree.nodes.size() + large);
      // Treelets tile the sorted primitives in order; local geometry gives the scene's corners.
      std::uint64_t next = 0, words = 0;
      bool corners_match = true;
      for (std::size_t k = 0; k < h.treelets.size(); ++k) {
        const ooc::TreeletSegment& s = h.treelets[k];
        CHECK(s.first_primitive == next);
        CHECK(s.offset == words);
        next += s.triangle_count;
        words += s.words();
        const ooc::TreeletView v = h.treelet(k);
        for (std::uint32_t tri = 0; tri < s.triangle_count; ++tri)
          for (std::uint32_t c = 0; c < 3; ++c) {
            const ooc::Vec3f a = v.corner(tri, c), e = view.corner(b.ids[s.first_primitive + tri], c);
            corners_match = corners_match && a.x == e.x && a.y == e.y && a.z == e.z;
          }
      }
      CHECK(corners_match);
      CHECK(next == tree.primitive_count);
      CHECK(words == h.segments.size());
      CHECK(h.structure_bytes() == 32 * h.top_links.size() + 4 * words);
    }
  }
}

TEST_CASE("hlbvh layout: one and two triangles, and no triangle") {
  ooc::Scene scene = ooc::Scene::allocate(ooc::SceneLayout::make(4, 2));
  float* p = scene.mutable_positions();
  const float xyz[12] = {0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 1};
  for (int i = 0; i < 12; ++i) p[i] = xyz[i];
  std::uint32_t* idx = static_cast<std::uint32_t*>(scene.mutable_indices());
  const std::uint32_t tris[6] = {0, 1, 2, 1, 3, 2};
  for (int i = 0; i < 6; ++i) idx[i] = tris[i];
  scene.set_bounds(scene.compute_bounds());
  const ooc::ReferenceInput in = ooc::prepare_reference_input(scene.view());
  std::vector<std::uint32_t> ids(in.triangles.begin(), in.triangles.end());
  for (std::uint64_t n : {0u, 1u, 2u}) {
    std::vector<std::uint64_t> codes(in.codes.begin(), in.codes.begin() + n);
    std::vector<ooc::Aabb> boxes(in.boxes.begin(), in.boxes.begin() + n);
    const ooc::BvhTree tree = ooc::build_reference_tree(codes, boxes);
    for (std::uint64_t threshold : {1u, 16u}) {
      const ooc::Hlbvh h = ooc::layout_hlbvh(tree, scene.view(), ids.data(), threshold);
      CHECK(ooc::same_tree(ooc::hlbvh_canonical_tree(h), tree));
      CHECK(h.treelets.size() == (n == 0 ? 0 : (threshold >= n ? 1 : n)));
    }
  }
}

TEST_CASE("hlbvh layout: damaged layouts are refused") {
  const Built b = bunny();
  const ooc::BvhTree tree = ooc::build_reference_tree(b.input.codes, b.input.boxes);
  const ooc::Hlbvh good = ooc::layout_hlbvh(tree, b.loaded.scene.view(), b.ids.data(), 256);
  REQUIRE(good.treelets.size() > 2);
  {
    ooc::Hlbvh h = good;
    for (ooc::NodeLink& link : h.top_links)
      if (link.is_treelet()) { link.index = 0; }
    CHECK_THROWS_AS(ooc::hlbvh_canonical_tree(h), std::invalid_argument);  // a treelet named twice
  }
  {
    ooc::Hlbvh h = good;
    h.top_links[0].index = std::uint32_t(h.top_links.size());
    CHECK_THROWS_AS(ooc::hlbvh_canonical_tree(h), std::invalid_argument);
  }
  {
    ooc::Hlbvh h = good;
    h.top_boxes.back().hi.x += 1.0f;  // a top leaf no longer equals its treelet's root
    CHECK_THROWS_AS(ooc::hlbvh_canonical_tree(h), std::invalid_argument);
  }
}
