// The path tracer of §7 (diffuse, 5 bounces, Russian roulette, sun + camera light by NEE)
// rendering frames through a closest-hit tracer: ooc's out-of-core traversal in-core (a
// slot for every treelet) beside Embree's rtcIntersect1 (the "same path tracer on Embree"
// baseline of issue 7 point 6). Both rows go through one function template (OOC TRACER
// below) on the same device, so they differ only in the tracer.
//
//   path_ooc/scene/corners  one frame (one sample per pixel, 512 x 384) per iteration, HlbvhTracer
//                       over the 8-wide form, its leaves indexed (corners 0) or with their
//                       corners in place (1, WidenConfig::corners_in_place)
//   path_embree/scene   the same frame through ooc_test::EmbreeTracer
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
#include <utility>

#include <ooc/bvh.hpp>
#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/camera.hpp>
#include <ooc/trace/hlbvh_tracer.hpp>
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
    const ooc::LoadedScene loaded = ooc::load_scene(spec);
    slot->scene = loaded.scene;
    slot->camera.eye = loaded.eye;  // the scene's own view, as ooc_trace takes it
    slot->camera.target = loaded.target;
    slot->camera.fov_y = 60.0f;
  }
  return *slot;
}

// OOC TRACER: the one place a tracer enters. Any type with
// `void trace(const ooc::Ray*, ooc::Hit*, std::uint64_t)` fits: ooc's HlbvhTracer (its
// TraceStats* argument defaults to none) and Embree's adapter alike.
template <class Tracer>
void render_frames(benchmark::State& state, ooc::CpuSimtDevice& device, Tracer& tracer, const BenchScene& bench) {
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

ooc::CpuSimtDevice make_device() {
  ooc::CpuSimtOptions options;
  options.threads = threads;
  return ooc::CpuSimtDevice(options);
}

// Arena of the ooc row: the build's working set and then the tracer's resident treelets.
constexpr std::uint64_t arena_bytes = std::uint64_t(3) << 30;

// The HLBVH of each scene, built once through an arena (Google Benchmark may run a case
// more than once).
const ooc::Hlbvh& hlbvh_of(std::int64_t which) {
  static std::map<std::int64_t, std::unique_ptr<ooc::Hlbvh>> hierarchies;
  auto& slot = hierarchies[which];
  if (!slot) {
    ooc::CpuSimtDevice device = make_device();
    ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, arena_bytes);
    slot = std::make_unique<ooc::Hlbvh>(ooc::build_hlbvh(arena, scene_of(which).scene));
  }
  return *slot;
}

// The 8-wide form the tracer walks, its leaves indexed (0) or with their corners in place (1).
const ooc::WideHlbvh& wide_of(std::int64_t which, std::int64_t corners) {
  static std::map<std::pair<std::int64_t, std::int64_t>, std::unique_ptr<ooc::WideHlbvh>> forms;
  auto& slot = forms[{which, corners}];
  if (!slot) {
    ooc::WidenConfig config;
    config.corners_in_place = corners != 0;
    slot = std::make_unique<ooc::WideHlbvh>(ooc::widen_hlbvh(hlbvh_of(which), config));
  }
  return *slot;
}

void BM_path_ooc(benchmark::State& state) {
  const BenchScene& bench = scene_of(state.range(0));
  const ooc::WideHlbvh& h = wide_of(state.range(0), state.range(1));
  ooc::CpuSimtDevice device = make_device();
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, arena_bytes);
  ooc::HlbvhTracer<ooc::CpuSimtDevice> tracer(arena, h);  // in-core: a slot for every treelet
  render_frames(state, device, tracer, bench);
  state.counters["resident_bytes"] = double(tracer.resident_bytes());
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
  ooc::CpuSimtDevice device = make_device();
  render_frames(state, device, tracer, bench);
}

}  // namespace

BENCHMARK(BM_path_ooc)
    ->ArgsProduct({{0, 1, 2}, {0, 1}})
    ->ArgNames({"scene", "corners"})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_path_embree)->ArgName("scene")->DenseRange(0, 2)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
