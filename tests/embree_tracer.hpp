// Embree as a closest-hit tracer with the interface the path tracer takes
// (`trace(rays, hits, n)`), for tests and for the benchmark that renders the same paths on
// Embree beside ooc's own traversal. Embree is a test and bench dependency only, so this
// lives beside the tests, not under include/.
#pragma once

#include <embree3/rtcore.h>

#include <omp.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>

#include <ooc/scene.hpp>
#include <ooc/trace/ray.hpp>

#include "embree_trees.hpp"

namespace ooc_test {

/// Closest hits through Embree's rtcIntersect1 on a committed copy of a scene's triangles.
/// Hits carry the scene triangle id and ooc's geometric normal (c1 - c0) x (c2 - c0),
/// computed from the scene's own corners so that it does not depend on Embree's winding
/// convention. Rays are traced in parallel over `threads` OpenMP threads (0: the OpenMP
/// default); each ray's result depends only on that ray.
class EmbreeTracer {
 public:
  /// Builds Embree's tree (RTC_BUILD_QUALITY_HIGH: the best traversal, as a baseline
  /// should be) over `scene`'s triangles, on an Embree device of its own with `threads`
  /// build threads (0: Embree's default); `scene` must outlive the tracer.
  explicit EmbreeTracer(const ooc::Scene& scene, int threads = 0, RTCBuildQuality quality = RTC_BUILD_QUALITY_HIGH)
      : device_(threads > 0 ? "threads=" + std::to_string(threads) : std::string()),
        view_(scene.view()),
        scene_(device_.get(), view_, quality),
        threads_(threads) {
    scene_.commit();
  }

  /// Closest hits of rays[0, n) into hits[0, n).
  void trace(const ooc::Ray* rays, ooc::Hit* hits, std::uint64_t n) const {
    const std::int64_t count = std::int64_t(n);
    const int threads = threads_ > 0 ? threads_ : omp_get_max_threads();
#pragma omp parallel for schedule(dynamic, 1024) num_threads(threads)
    for (std::int64_t i = 0; i < count; ++i) hits[i] = trace_one(rays[i]);
  }

  /// The closest hit of one ray.
  ooc::Hit trace_one(const ooc::Ray& ray) const {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    RTCRayHit rh;
    rh.ray.org_x = ray.origin.x;
    rh.ray.org_y = ray.origin.y;
    rh.ray.org_z = ray.origin.z;
    rh.ray.tnear = ray.tmin;
    rh.ray.dir_x = ray.direction.x;
    rh.ray.dir_y = ray.direction.y;
    rh.ray.dir_z = ray.direction.z;
    rh.ray.time = 0.0f;
    rh.ray.tfar = ray.tmax;
    rh.ray.mask = 0xFFFFFFFFu;
    rh.ray.id = 0;
    rh.ray.flags = 0;
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.primID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    rtcIntersect1(scene_.get(), &context, &rh);
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return ooc::miss_hit(ray.tmax);
    const std::uint32_t tri = rh.hit.primID;
    const ooc::Vec3f a = view_.corner(tri, 0), b = view_.corner(tri, 1), c = view_.corner(tri, 2);
    const ooc::Vec3f e1{b.x - a.x, b.y - a.y, b.z - a.z}, e2{c.x - a.x, c.y - a.y, c.z - a.z};
    const ooc::Vec3f normal{e1.y * e2.z - e1.z * e2.y, e1.z * e2.x - e1.x * e2.z, e1.x * e2.y - e1.y * e2.x};
    return ooc::Hit{rh.ray.tfar, rh.hit.u, rh.hit.v, tri, normal};
  }

  /// The Embree scene.
  RTCScene scene() const { return scene_.get(); }

 private:
  EmbreeDevice device_;
  ooc::TriangleView view_;
  EmbreeScene scene_;
  int threads_;
};

/// Embree's closest hits of `rays` (robust mode, a MEDIUM tree, one thread) on the scene's
/// triangles, without normals: the oracle of the traversal and extremes tests.
inline std::vector<ooc::Hit> embree_hits(const ooc::TriangleView& view, const std::vector<ooc::Ray>& rays) {
  EmbreeDevice device("threads=1");
  EmbreeScene scene(device.get(), view, RTC_BUILD_QUALITY_MEDIUM);
  rtcSetSceneFlags(scene.get(), RTC_SCENE_FLAG_ROBUST);
  scene.commit();
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  std::vector<ooc::Hit> hits(rays.size());
  for (std::size_t i = 0; i < rays.size(); ++i) {
    const ooc::Ray& r = rays[i];
    RTCRayHit rh;
    rh.ray.org_x = r.origin.x;
    rh.ray.org_y = r.origin.y;
    rh.ray.org_z = r.origin.z;
    rh.ray.dir_x = r.direction.x;
    rh.ray.dir_y = r.direction.y;
    rh.ray.dir_z = r.direction.z;
    rh.ray.tnear = r.tmin;
    rh.ray.tfar = r.tmax;
    rh.ray.time = 0.0f;
    rh.ray.mask = 0xFFFFFFFFu;
    rh.ray.id = 0;
    rh.ray.flags = 0;
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    rtcIntersect1(scene.get(), &context, &rh);
    hits[i] = rh.hit.geomID == RTC_INVALID_GEOMETRY_ID ? ooc::miss_hit(r.tmax)
                                                       : ooc::Hit{rh.ray.tfar, rh.hit.u, rh.hit.v, rh.hit.primID, {0, 0, 0}};
  }
  return hits;
}

}  // namespace ooc_test
