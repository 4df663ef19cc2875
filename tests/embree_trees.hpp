// Embree reference trees for the bvh tests and benchmarks (Embree is a test and bench
// dependency, never the library's, so this helper lives beside the tests, not under
// include/). It builds binary trees over the same primitive boxes with rtcBuildBVH
// (RTC_BUILD_QUALITY_LOW is Embree's Morton builder, MEDIUM its binned SAH builder; HIGH
// without a split callback is the binned SAH builder too) and converts them to ooc's
// canonical form, so that one SAH formula and one validator serve both trees (issue 6
// points 8-9). It also fills Embree triangle scenes for timing rtcCommitScene.
#pragma once

#include <embree3/rtcore.h>

#include <cstdint>
#include <cstring>
#include <new>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/scene.hpp>

namespace ooc_test {

/// An Embree device (RAII); `config` as rtcNewDevice takes it, e.g. "threads=2".
class EmbreeDevice {
 public:
  explicit EmbreeDevice(const std::string& config = "") : device_(rtcNewDevice(config.empty() ? nullptr : config.c_str())) {
    if (device_ == nullptr) throw std::runtime_error("embree: rtcNewDevice failed (" + config + ")");
  }
  ~EmbreeDevice() { rtcReleaseDevice(device_); }
  EmbreeDevice(const EmbreeDevice&) = delete;
  EmbreeDevice& operator=(const EmbreeDevice&) = delete;
  /// The handle.
  RTCDevice get() const { return device_; }

 private:
  RTCDevice device_;
};

/// An Embree tree converted to canonical form: the tree's sorted position i holds the
/// primitive `order[i]` (Embree reorders primitives; leaves list them in depth-first
/// order, left first), and boxes are Embree's own (tight after `refit_tree_boxes`).
struct EmbreeTree {
  ooc::BvhTree tree;                ///< Canonical form.
  std::vector<std::uint64_t> order;  ///< Input primitive at each position of the tree.
};

namespace detail {

struct EmbreeInner {
  std::uint32_t leaf;  // 0
  void* children[2];
  ooc::Aabb bounds[2];
};
struct EmbreeLeaf {
  std::uint32_t leaf;  // 1
  std::uint32_t count;
  // The `count` primitive ids follow the header in the same allocation.
  std::uint32_t* prims() { return reinterpret_cast<std::uint32_t*>(this + 1); }
  const std::uint32_t* prims() const { return reinterpret_cast<const std::uint32_t*>(this + 1); }
};

inline void* embree_create_node(RTCThreadLocalAllocator alloc, unsigned int child_count, void*) {
  if (child_count != 2) return nullptr;  // maxBranchingFactor is 2
  void* p = rtcThreadLocalAlloc(alloc, sizeof(EmbreeInner), 16);
  EmbreeInner* node = new (p) EmbreeInner{};
  node->leaf = 0;
  return node;
}
inline void embree_set_children(void* node_ptr, void** children, unsigned int child_count, void*) {
  EmbreeInner* node = static_cast<EmbreeInner*>(node_ptr);
  for (unsigned int c = 0; c < child_count && c < 2; ++c) node->children[c] = children[c];
}
inline void embree_set_bounds(void* node_ptr, const RTCBounds** bounds, unsigned int child_count, void*) {
  EmbreeInner* node = static_cast<EmbreeInner*>(node_ptr);
  for (unsigned int c = 0; c < child_count && c < 2; ++c)
    node->bounds[c] = ooc::Aabb{{bounds[c]->lower_x, bounds[c]->lower_y, bounds[c]->lower_z},
                                {bounds[c]->upper_x, bounds[c]->upper_y, bounds[c]->upper_z}};
}
inline void* embree_create_leaf(RTCThreadLocalAllocator alloc, const RTCBuildPrimitive* prims, size_t count, void*) {
  void* p = rtcThreadLocalAlloc(alloc, sizeof(EmbreeLeaf) + sizeof(std::uint32_t) * count, 16);
  EmbreeLeaf* leaf = static_cast<EmbreeLeaf*>(p);
  leaf->leaf = 1;
  leaf->count = std::uint32_t(count);
  for (size_t i = 0; i < count; ++i) leaf->prims()[i] = prims[i].primID;
  return leaf;
}

}  // namespace detail

/// Builds Embree's binary tree over `boxes[0, n)` (primitive i has box boxes[i]) with
/// rtcBuildBVH at `quality`, leaves of 1 to `leaf_size` primitives, traversal and
/// intersection costs 1 (the SAH formula's), and converts it to canonical form with
/// Embree's boxes (root box: the union of its children's). Throws on an Embree error.
inline EmbreeTree build_embree_tree(RTCDevice device, const ooc::Aabb* boxes, std::uint64_t n, RTCBuildQuality quality,
                                    std::uint32_t leaf_size = 1) {
  EmbreeTree out;
  out.tree.primitive_count = n;
  out.tree.leaf_size = leaf_size;
  if (n == 0) return out;
  if (n > 0xFFFFFFFFull) throw std::invalid_argument("embree: too many primitives for 32-bit primitive ids");
  std::vector<RTCBuildPrimitive> prims(n);
  for (std::uint64_t i = 0; i < n; ++i) {
    RTCBuildPrimitive& p = prims[i];
    p.lower_x = boxes[i].lo.x;
    p.lower_y = boxes[i].lo.y;
    p.lower_z = boxes[i].lo.z;
    p.upper_x = boxes[i].hi.x;
    p.upper_y = boxes[i].hi.y;
    p.upper_z = boxes[i].hi.z;
    p.geomID = 0;
    p.primID = std::uint32_t(i);
  }
  RTCBVH bvh = rtcNewBVH(device);
  RTCBuildArguments args = rtcDefaultBuildArguments();
  args.buildQuality = quality;
  args.maxBranchingFactor = 2;
  args.maxDepth = 1024;
  args.sahBlockSize = 1;
  args.minLeafSize = 1;
  args.maxLeafSize = leaf_size;
  args.traversalCost = 1.0f;
  args.intersectionCost = 1.0f;
  args.bvh = bvh;
  args.primitives = prims.data();
  args.primitiveCount = n;
  args.primitiveArrayCapacity = n;  // no room: no spatial splits, each primitive in one leaf
  args.createNode = detail::embree_create_node;
  args.setNodeChildren = detail::embree_set_children;
  args.setNodeBounds = detail::embree_set_bounds;
  args.createLeaf = detail::embree_create_leaf;
  void* root = rtcBuildBVH(&args);
  if (root == nullptr) {
    rtcReleaseBVH(bvh);
    throw std::runtime_error("embree: rtcBuildBVH failed (error " + std::to_string(int(rtcGetDeviceError(device))) + ")");
  }

  // Depth-first pre-order, left first: the canonical order, so nodes are appended as met.
  std::vector<ooc::BvhNode>& nodes = out.tree.nodes;
  nodes.reserve(2 * n);
  out.order.reserve(n);
  struct Item {
    const void* ptr;
    std::uint32_t parent;
    bool right;
    ooc::Aabb box;
  };
  std::vector<Item> stack{{root, ooc::bvh_no_node, false, ooc::Aabb::empty()}};
  while (!stack.empty()) {
    const Item item = stack.back();
    stack.pop_back();
    const std::uint32_t at = std::uint32_t(nodes.size());
    ooc::BvhNode node;
    node.parent = item.parent;
    node.box = item.box;
    if (static_cast<const detail::EmbreeLeaf*>(item.ptr)->leaf == 1) {
      const detail::EmbreeLeaf* leaf = static_cast<const detail::EmbreeLeaf*>(item.ptr);
      node.first = out.order.size();
      node.count = leaf->count;
      for (std::uint32_t i = 0; i < leaf->count; ++i) out.order.push_back(leaf->prims()[i]);
    }
    nodes.push_back(node);
    if (item.parent != ooc::bvh_no_node) (item.right ? nodes[item.parent].right : nodes[item.parent].left) = at;
    if (static_cast<const detail::EmbreeLeaf*>(item.ptr)->leaf == 0) {
      const detail::EmbreeInner* inner = static_cast<const detail::EmbreeInner*>(item.ptr);
      stack.push_back({inner->children[1], at, true, inner->bounds[1]});
      stack.push_back({inner->children[0], at, false, inner->bounds[0]});
    }
  }
  rtcReleaseBVH(bvh);
  // Inner ranges from their children (children come after their parent in pre-order);
  // the root's box is not given by a parent: the union of its children's, or of its
  // primitives' when it is a leaf.
  for (std::size_t i = nodes.size(); i-- > 0;) {
    ooc::BvhNode& node = nodes[i];
    if (node.is_leaf()) continue;
    node.first = nodes[node.left].first;
    node.count = nodes[node.left].count + nodes[node.right].count;
  }
  ooc::BvhNode& top = nodes[0];
  top.box = ooc::Aabb::empty();
  if (top.is_leaf()) {
    for (std::uint64_t p = 0; p < top.count; ++p) top.box.grow(boxes[out.order[p]]);
  } else {
    top.box.grow(nodes[top.left].box);
    top.box.grow(nodes[top.right].box);
  }
  return out;
}

/// An Embree triangle scene (RAII), filled but not committed, so that a benchmark times
/// rtcCommitScene alone.
class EmbreeScene {
 public:
  /// A scene of `view`'s triangles (vertex and index buffers copied) built at `quality`.
  EmbreeScene(RTCDevice device, const ooc::TriangleView& view, RTCBuildQuality quality) : scene_(rtcNewScene(device)) {
    rtcSetSceneBuildQuality(scene_, quality);
    RTCGeometry geom = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
    rtcSetGeometryBuildQuality(geom, quality);
    float* vertices = static_cast<float*>(
        rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), view.vertex_count));
    std::memcpy(vertices, view.positions, view.vertex_count * 3 * sizeof(float));
    std::uint32_t* indices = static_cast<std::uint32_t*>(rtcSetNewGeometryBuffer(
        geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(std::uint32_t), view.triangle_count));
    for (std::uint64_t t = 0; t < view.triangle_count; ++t)
      for (std::uint32_t c = 0; c < 3; ++c) indices[3 * t + c] = std::uint32_t(view.vertex_index(t, c));
    rtcCommitGeometry(geom);
    rtcAttachGeometry(scene_, geom);
    rtcReleaseGeometry(geom);
  }
  ~EmbreeScene() { rtcReleaseScene(scene_); }
  EmbreeScene(const EmbreeScene&) = delete;
  EmbreeScene& operator=(const EmbreeScene&) = delete;
  /// Builds Embree's acceleration structure.
  void commit() { rtcCommitScene(scene_); }
  /// The handle.
  RTCScene get() const { return scene_; }

 private:
  RTCScene scene_;
};

}  // namespace ooc_test
