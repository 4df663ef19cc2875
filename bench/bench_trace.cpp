// Closest-hit rates of ooc's traversal (§6) beside Embree's rtcIntersect1 on the same rays
// and triangles (issue 7 point 6), 2 threads each:
//
//   BM_trace/scene/tracer/rays
//     scene   0 = the bunny (69,451 triangles, framed from outside), 1 = builtin:shelves with
//             58 bunnies (4.0M triangles, the room's own camera); 2 = scene 1's triangles
//             and rays with the hierarchy a renderer would pick: SAH treelets (16 bins),
//             the SAH top and leaves of up to 2 triangles (build_hlbvh; 1 and 0 take the
//             paper's radix tree, leaf size 1)
//     tracer  0 = Embree rtcIntersect1 (RTC_BUILD_QUALITY_HIGH, OpenMP over rays)
//             1 = ooc host in-core (HlbvhInCore over the 8-wide treelets, OpenMP over rays:
//                 the traversal alone)
//             2 = ooc out-of-core tracer (8-wide treelets) on the CPU SIMT device, budget =
//                 every treelet (in-core)
//             3 = the same at segment budget = 1/4 of the total treelet bytes
//             4 = the same at 1/16
//             5, 6 = 1/4 and 1/16 serving the most requested treelets first (ServeOrder)
//             7, 8 = 1/4 and 1/16 with rays suspending at their first missing treelet
//                    (deferred_treelets = 0, §6 as the paper gives it; 2-6 pass over up to 8)
//             9 = 1 on the build's binary treelets (HlbvhInCore<Hlbvh>: the A/B of the wide walk)
//            10 = 2 on the binary treelets (HlbvhTracer<Device, Hlbvh>)
//            11-14 = 1-4 with the leaves' corners in place (WidenConfig::corners_in_place)
//     rays    0 = primary (pinhole camera, 512 x 384, pixel centres)
//             1 = diffuse bounce (from the primary hits, cosine-distributed about the normal)
//
// Counters: rays/s (the Mrays/s figure), x_embree (this rate over Embree's on the same rays,
// Embree timed again right before each run), rounds, segment uploads and bytes up per frame (one frame =
// one call over all rays; treelets stay resident from frame to frame, as in a render),
// resident device bytes, and for every ooc tracer but 9 `same_hits` (1: the hits are the
// bits of tracer 9's, the binary host walk). Hierarchies (built once per process): scenes 0 and 1 the
// reference tree (leaf size 1) in the HLBVH layout at the paper's large-root threshold
// (16384), which is what the out-of-core build emits; scene 2 the out-of-core build's
// SAH options (issue 8).
#include <benchmark/benchmark.h>

#include <omp.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/camera.hpp>
#include <ooc/trace/hlbvh_tracer.hpp>
#include <ooc/trace/random.hpp>
#include <ooc/trace/traverse.hpp>
#include <ooc/trace/wide_bvh.hpp>

#include "bounce_rays.hpp"
#include "embree_tracer.hpp"

namespace {

constexpr std::uint32_t width = 512, height = 384;
constexpr int threads = 2;  // the 2-core machine of the targets
constexpr std::uint64_t large_root_threshold = 16384;

struct BenchScene {
  std::string name;
  ooc::Scene scene;
  ooc::Camera camera;
  ooc::Hlbvh hlbvh;
  ooc::WideHlbvh wide;  // hlbvh's treelets 8-wide (what the tracers walk by default)
  ooc::WideHlbvh wide_corners;  // the same with the leaves' corners in place
  std::unique_ptr<ooc_test::EmbreeTracer> embree;
  std::vector<ooc::Ray> rays[2];  // primary, bounce
};

// Embree's rays a second on `rays`, as ours are taken: the mean over the frames of at
// least a quarter of a second, after one frame to warm the caches.
double embree_rate(const BenchScene& s, const std::vector<ooc::Ray>& rays) {
  std::vector<ooc::Hit> hits(rays.size());
  s.embree->trace(rays.data(), hits.data(), rays.size());  // warm
  const double start = omp_get_wtime();
  std::uint64_t frames = 0;
  double elapsed = 0;
  do {
    s.embree->trace(rays.data(), hits.data(), rays.size());
    ++frames;
    elapsed = omp_get_wtime() - start;
  } while (elapsed < 0.25);
  return double(rays.size()) * double(frames) / elapsed;
}

const BenchScene& scene_of(std::int64_t which) {
  static std::map<std::int64_t, std::unique_ptr<BenchScene>> scenes;
  auto& slot = scenes[which];
  if (slot) return *slot;
  slot = std::make_unique<BenchScene>();
  BenchScene& s = *slot;
  if (which == 0) {
    s.name = "bunny";
    s.scene = ooc::load_scene(std::string(OOC_DATA_DIR) + "/stanford-bunny.obj").scene;
    s.camera = ooc::frame_scene(s.scene.bounds(), float(width) / float(height));
  } else {
    const std::string spec = "builtin:shelves:copies=58";
    s.name = which == 1 ? "shelves-4M" : "shelves-4M-sah";
    s.scene = ooc::load_scene(spec).scene;
    const ooc::ProceduralPlan plan = ooc::plan_procedural(spec);
    s.camera.eye = plan.eye;
    s.camera.target = plan.target;
    s.camera.fov_y = 50.0f;
  }
  if (which == 2) {
    ooc::CpuSimtDevice device;
    ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 8 * s.scene.bytes());
    ooc::HlbvhBuildConfig config;
    config.treelet_sah_bins = 16;
    config.top_sah = true;
    config.leaf_size = 2;
    s.hlbvh = ooc::build_hlbvh(arena, s.scene, config);
  } else {
    // The reference input, tree and layout (what the out-of-core build equals).
    const ooc::ReferenceInput in = ooc::prepare_reference_input(s.scene.view());
    const ooc::BvhTree tree = ooc::build_reference_tree(in.codes, in.boxes);
    const std::vector<std::uint32_t> ids(in.triangles.begin(), in.triangles.end());
    s.hlbvh = ooc::layout_hlbvh(tree, s.scene.view(), ids.data(), large_root_threshold);
  }
  ooc::WidenConfig widen;
  if (const char* leaf = std::getenv("OOC_WIDE_LEAF")) widen.leaf_triangles = std::uint32_t(std::atoi(leaf));
  s.wide = ooc::widen_hlbvh(s.hlbvh, widen);
  widen.corners_in_place = true;
  s.wide_corners = ooc::widen_hlbvh(s.hlbvh, widen);
  s.embree = std::make_unique<ooc_test::EmbreeTracer>(s.scene, threads);
  // Primary rays through the pixel centres; bounce rays from their hits.
  const ooc::CameraFrame frame = ooc::make_camera_frame(s.camera, float(width) / float(height));
  for (std::uint32_t y = 0; y < height; ++y)
    for (std::uint32_t x = 0; x < width; ++x)
      s.rays[0].push_back(frame.ray((float(x) + 0.5f) / float(width), (float(y) + 0.5f) / float(height)));
  std::vector<ooc::Hit> hits(s.rays[0].size());
  s.embree->trace(s.rays[0].data(), hits.data(), hits.size());
  const ooc::Aabb& b = s.scene.bounds();
  const float extent = std::fmax(std::fmax(b.hi.x - b.lo.x, b.hi.y - b.lo.y), b.hi.z - b.lo.z);
  s.rays[1] = ooc_bench::bounce_rays(s.rays[0], hits, 1e-4f * extent);
  return s;
}

// The host in-core walk over every ray of a frame, OpenMP over rays.
template <class InCore>
void in_core_loop(benchmark::State& state, const InCore& in_core, const std::vector<ooc::Ray>& rays,
                  std::vector<ooc::Hit>& hits, double& start) {
  const std::int64_t n = std::int64_t(rays.size());
  start = omp_get_wtime();
  for (auto _ : state) {
#pragma omp parallel for schedule(dynamic, 1024) num_threads(threads)
    for (std::int64_t i = 0; i < n; ++i) hits[std::size_t(i)] = in_core.trace(rays[std::size_t(i)]);
    benchmark::DoNotOptimize(hits.data());
  }
}

// The out-of-core tracer on the CPU SIMT device over `h` (the wide or the binary treelets)
// at the tracer's budget, one call a frame.
template <class Hierarchy>
void device_loop(benchmark::State& state, const Hierarchy& h, std::int64_t tracer,
                 const std::vector<ooc::Ray>& rays, std::vector<ooc::Hit>& hits, double& start) {
  using Tracer = ooc::HlbvhTracer<ooc::CpuSimtDevice, Hierarchy>;
  const bool in_core = tracer == 2 || tracer == 10 || tracer == 12;
  ooc::CpuSimtOptions options;
  options.threads = threads;
  ooc::CpuSimtDevice device(options);
  const std::uint64_t total = 4 * h.segments.size();
  ooc::TracerConfig config;
  // A budget below the largest segment is raised to it (the bunny's 7 treelets at 1/16).
  const std::uint64_t least = ooc::SegmentTable<ooc::CpuSimtDevice, Hierarchy>::min_budget_bytes(h);
  const std::uint64_t asked = (tracer == 3 || tracer == 5 || tracer == 7 || tracer == 13) ? total / 4 : total / 16;
  config.serve_order = tracer == 5 || tracer == 6 ? ooc::ServeOrder::most_requested : ooc::ServeOrder::ascending_id;
  if (tracer == 7 || tracer == 8) config.deferred_treelets = 0;
  config.segment_budget_bytes = in_core ? 0 : (asked < least ? least : asked);
  state.counters["budget_fraction"] = in_core ? 1.0 : double(config.segment_budget_bytes) / double(total);
  const std::uint64_t pool_bytes = in_core ? Tracer::everything_bytes(h) : config.segment_budget_bytes;
  // Room for the pool, the top nodes and table, and one batch of every ray of a frame.
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, pool_bytes + h.structure_bytes() / 8 + (std::uint64_t(96) << 20));
  Tracer ooc_tracer(arena, h, config);
  ooc::TraceStats stats;
  ooc_tracer.trace(rays.data(), hits.data(), rays.size(), &stats);  // warm: the first frame's residency
  double rounds = 0, uploads = 0, bytes_up = 0;
  std::uint64_t frames = 0;
  start = omp_get_wtime();
  for (auto _ : state) {
    ooc_tracer.trace(rays.data(), hits.data(), rays.size(), &stats);
    rounds += double(stats.rounds);
    uploads += double(stats.segment_uploads);
    bytes_up += double(stats.bytes_up);
    ++frames;
  }
  state.counters["rounds"] = rounds / double(frames);
  state.counters["segment_uploads"] = uploads / double(frames);
  state.counters["bytes_up_per_frame"] =
      benchmark::Counter(bytes_up / double(frames), benchmark::Counter::kDefaults, benchmark::Counter::kIs1024);
  state.counters["resident_bytes"] =
      benchmark::Counter(double(stats.resident_bytes), benchmark::Counter::kDefaults, benchmark::Counter::kIs1024);
  state.counters["most_resident_treelets"] = double(stats.most_resident);
  state.counters["treelet_bytes"] = benchmark::Counter(double(total), benchmark::Counter::kDefaults, benchmark::Counter::kIs1024);
}

void BM_trace(benchmark::State& state) {
  const BenchScene& s = scene_of(state.range(0));
  const std::int64_t tracer = state.range(1);
  const std::vector<ooc::Ray>& rays = s.rays[state.range(2)];
  std::vector<ooc::Hit> hits(rays.size());
  state.SetLabel(s.name + (state.range(2) == 0 ? " primary" : " bounce") +
                 (tracer == 0   ? " embree"
                  : tracer == 1 ? " ooc-host-in-core"
                  : tracer == 2 ? " ooc-device-in-core"
                  : tracer == 3 ? " ooc-budget-1/4"
                  : tracer == 4 ? " ooc-budget-1/16"
                  : tracer == 5 ? " ooc-budget-1/4-most-requested"
                  : tracer == 6 ? " ooc-budget-1/16-most-requested"
                  : tracer == 7 ? " ooc-budget-1/4-suspend-at-first"
                  : tracer == 8 ? " ooc-budget-1/16-suspend-at-first"
                  : tracer == 9 ? " ooc-host-in-core-binary"
                  : tracer == 10 ? " ooc-device-in-core-binary"
                  : tracer == 11 ? " ooc-host-in-core-corners"
                  : tracer == 12 ? " ooc-device-in-core-corners"
                  : tracer == 13 ? " ooc-budget-1/4-corners"
                                 : " ooc-budget-1/16-corners"));
  // Embree's rate on the same rays, timed again just before this run: on a shared
  // machine the load drifts, and a ratio is only worth something from one period.
  const double embree = tracer == 0 ? 0.0 : embree_rate(s, rays);
  double start = omp_get_wtime();  // reset just before each timed loop
  if (tracer == 0) {
    start = omp_get_wtime();
    for (auto _ : state) {
      s.embree->trace(rays.data(), hits.data(), rays.size());
      benchmark::DoNotOptimize(hits.data());
    }
  } else if (tracer == 1) {
    in_core_loop(state, ooc::HlbvhInCore(s.wide), rays, hits, start);
  } else if (tracer == 9) {
    in_core_loop(state, ooc::HlbvhInCore(s.hlbvh), rays, hits, start);
  } else if (tracer == 10) {
    device_loop<ooc::Hlbvh>(state, s.hlbvh, tracer, rays, hits, start);
  } else if (tracer == 11) {
    in_core_loop(state, ooc::HlbvhInCore(s.wide_corners), rays, hits, start);
  } else if (tracer >= 12) {
    device_loop<ooc::WideHlbvh>(state, s.wide_corners, tracer, rays, hits, start);
  } else {
    device_loop<ooc::WideHlbvh>(state, s.wide, tracer, rays, hits, start);
  }
  // The timed frames end here: the check below is no part of them.
  const double own = double(rays.size()) * double(state.iterations()) / (omp_get_wtime() - start);
  if (tracer != 0 && tracer != 9) {
    // Every ooc tracer's hits are the binary host walk's bits (trace/wide_bvh.hpp).
    const ooc::HlbvhInCore binary(s.hlbvh);
    bool same = true;
    for (std::size_t i = 0; i < rays.size() && same; ++i) {
      const ooc::Hit h = binary.trace(rays[i]);
      same = std::memcmp(&h, &hits[i], sizeof h) == 0;
    }
    state.counters["same_hits"] = same ? 1.0 : 0.0;
  }
  state.counters["rays"] = benchmark::Counter(double(rays.size()) * double(state.iterations()), benchmark::Counter::kIsRate);
  state.counters["x_embree"] = tracer == 0 ? 1.0 : own / embree;
  state.counters["embree_rays_per_s"] = tracer == 0 ? own : embree;
  state.counters["treelets"] = double(s.hlbvh.treelets.size());
  state.counters["triangles"] = double(s.hlbvh.primitive_count);
}

}  // namespace

BENCHMARK(BM_trace)
    ->ArgsProduct({{0, 1}, {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14}, {0, 1}})
    ->ArgsProduct({{2}, {0, 1, 2, 3, 4, 9, 11}, {0, 1}})
    ->ArgNames({"scene", "tracer", "rays"})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(0.5);

BENCHMARK_MAIN();
