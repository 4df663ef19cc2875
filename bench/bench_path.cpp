// The path tracer of §7 (diffuse, 5 bounces, Russian roulette, sun + camera light by NEE)
// rendering frames through a closest-hit tracer: here Embree's rtcIntersect1 (the "same
// path tracer on Embree" baseline of issue 7 point 6); ooc's out-of-core traversal joins
// through the same function template once it lands (see OOC TRACER below), so both rows
// come from one binary and one integrator.
//
//   path_embree/scene   one frame (one sample per pixel, 512 x 384) per iteration
//
// Counters: paths/s (shown as M/s: the Mpaths/s), rays/s over every ray the frame
// traced (camera, bounce, shadow), rays per path, and the share of the frame spent inside
// the tracer (the rest is the integrator's kernels). Scenes: 0 = the bunny (69,451
// triangles) outside, framed by default; 1 = the default builtin:shelves (15 bunnies,
// 1.04M triangles) from the room's own camera, inside the closed box; 2 = 58 bunnies
// (4.0M triangles), the target size.
#include <benchmark/benchmark.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>

#include <ooc/device.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/camera.hpp>
#include <ooc/trace/path_tracer.hpp>

#include "embree_tracer.hpp"

namespace {

constexpr std::uint32_t width = 512, height = 384;
constexpr int threads = 2;  // the 2-core machine of the targets

struct BenchScene {
  ooc::Scene scene;
  ooc::Camera camera;
  std::string name;
};

const BenchScene& scene_of(std::int64_t which) {
  static std::map<std::int64_t, std::unique_ptr<BenchScene>> scenes;
  auto& slot = scenes[which];
  if (slot) return *slot;
  slot = std::make_unique<BenchScene>();
  if (which == 0) {
    slot->name = "bunny";
    slot->scene = ooc::load_scene(std::string(OOC_DATA_DIR) + "/stanford-bunny.obj").scene;
    slot->camera = ooc::frame_scene(slot->scene.bounds(), float(width) / float(height));
  } else {
    const std::string spec = which == 1 ? std::string("builtin:shelves") : std::string("builtin:shelves:copies=58");
    slot->name = which == 1 ? "shelves-1M" : "shelves-4M";
    slot->scene = ooc::load_scene(spec).scene;
    const ooc::ProceduralPlan plan = ooc::plan_procedural(spec);
    slot->camera.eye = plan.eye;
    slot->camera.target = plan.target;
    slot->camera.fov_y = 50.0f;
  }
  return *slot;
}

// OOC TRACER: the one place a tracer enters. Any type with
// `void trace(const ooc::Ray*, ooc::Hit*, std::uint64_t)` fits; when
// include/ooc/trace/hlbvh_tracer.hpp lands, add beside BM_path_embree
//
//     void BM_path_ooc(benchmark::State& state) {
//       ... build the hierarchy of scene_of(state.range(0)).scene through an arena ...
//       struct Adapter { ooc::HlbvhTracer<...>* t; ooc::TraceStats stats;
//         void trace(const ooc::Ray* r, ooc::Hit* h, std::uint64_t n) { t->trace(r, h, n, &stats); } };
//       Adapter adapter{&tracer};
//       render_frames(state, adapter, scene_of(state.range(0)));
//     }
//     BENCHMARK(BM_path_ooc)->ArgName("scene")->DenseRange(0, 2)->Unit(benchmark::kMillisecond)->UseRealTime();
//
// so the two rows differ only in the tracer.
template <class Tracer>
void render_frames(benchmark::State& state, const Tracer& tracer, const BenchScene& bench) {
  ooc::CpuSimtOptions options;
  options.threads = threads;
  ooc::CpuSimtDevice device(options);
  ooc::PathTracerConfig config;
  config.width = width;
  config.height = height;
  ooc::PathTracer<ooc::CpuSimtDevice> pt(device, bench.camera, config);
  pt.render_frame(tracer);  // warm: page in the scene and the host arrays
  pt.reset();
  for (auto _ : state) benchmark::DoNotOptimize(pt.render_frame(tracer).seconds);
  double rays = 0, trace_seconds = 0, seconds = 0;
  for (const ooc::FrameStats& fs : pt.frame_stats()) {
    rays += double(fs.rays());
    trace_seconds += fs.trace_seconds;
    seconds += fs.seconds;
  }
  const double frames = double(pt.frames());
  state.SetLabel(bench.name);
  state.counters["paths"] = benchmark::Counter(double(pt.pixels()), benchmark::Counter::kIsIterationInvariantRate);
  state.counters["rays"] = benchmark::Counter(rays / frames, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["rays_per_path"] = rays / frames / double(pt.pixels());
  state.counters["trace_share"] = seconds > 0 ? trace_seconds / seconds : 0.0;
  state.counters["triangles"] = double(bench.scene.triangle_count());
}

// Embree's tree of each scene, built once (Google Benchmark may run a case more than once).
const ooc_test::EmbreeTracer& embree_of(std::int64_t which) {
  static std::map<std::int64_t, std::unique_ptr<ooc_test::EmbreeTracer>> tracers;
  auto& slot = tracers[which];
  if (!slot) slot = std::make_unique<ooc_test::EmbreeTracer>(scene_of(which).scene, threads);
  return *slot;
}

void BM_path_embree(benchmark::State& state) {
  const BenchScene& bench = scene_of(state.range(0));
  const ooc_test::EmbreeTracer& tracer = embree_of(state.range(0));
  render_frames(state, tracer, bench);
}

}  // namespace

BENCHMARK(BM_path_embree)->ArgName("scene")->DenseRange(0, 2)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
