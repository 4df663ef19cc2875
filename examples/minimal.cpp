// The shortest use of ooc: load a scene, build its HLBVH through a 32 MiB device arena,
// and trace a few rays through the out-of-core tracer. Run: minimal [model.obj]
#include <ooc/ooc.hpp>

#include <cstdio>
#include <string>

int main(int argc, char** argv) {
  const std::string spec = argc > 1 ? argv[1] : "builtin:shelves:copies=3:shelves=1";
  try {
    const ooc::LoadedScene loaded = ooc::load_scene(spec);  // .obj, scene cache or builtin:
    const ooc::Scene& scene = loaded.scene;

    ooc::CpuSimtDevice device;                                        // the CPU SIMT back end
    ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 32ull << 20);  // all the device memory there is
    const ooc::Hlbvh bvh = ooc::build_hlbvh(arena, scene);            // §5, out-of-core

    ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, bvh);          // §6, treelets paged in on demand
    // Four rays from the scene's own view (a built-in scene) or from in front of its
    // bounds, towards points across the middle of the scene.
    const ooc::Aabb b = scene.bounds();
    const ooc::Vec3f centre = b.center();
    const ooc::Vec3f eye = loaded.has_view ? loaded.eye : ooc::Vec3f{centre.x, centre.y, b.hi.z + (b.hi.z - b.lo.z)};
    ooc::Ray rays[4];
    for (int i = 0; i < 4; ++i) {
      const ooc::Vec3f target{b.lo.x + (b.hi.x - b.lo.x) * (0.2f + 0.2f * float(i)), centre.y, centre.z};
      rays[i] = ooc::Ray{eye, 0.0f, {target.x - eye.x, target.y - eye.y, target.z - eye.z}, 1e30f};
    }
    ooc::Hit hits[4];
    tracer.trace(rays, hits, 4);

    std::printf("%s: %llu triangles, %llu nodes\n", spec.c_str(), (unsigned long long)scene.triangle_count(),
                (unsigned long long)bvh.node_count());
    for (int i = 0; i < 4; ++i)
      if (hits[i].hit())
        std::printf("ray %d hits triangle %u at t = %g\n", i, hits[i].triangle, double(hits[i].t));
      else
        std::printf("ray %d misses\n", i);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "minimal: %s\n", e.what());
    return 1;
  }
}
