// The out-of-core HLBVH build (§5) through arenas of everything, 1/4 and 1/16 of the
// scene's bytes, beside the in-core reference builder as the paper's single-threaded CPU
// baseline (Table 2) and Embree's rtcCommitScene at RTC_BUILD_QUALITY_LOW (its Morton builder) and MEDIUM
// (binned SAH) on 2 threads, on the same procedural triangles (bunnies on shelves, about
// 1M, 4M and 16M triangles). Rates as `tris` (triangles per second, shown as M/s); each row
// also reports the SAH cost (issue 6 point 8: inner nodes and triangles cost 1, areas
// relative to the root) of its tree:
// ours directly, Embree's through the binary tree rtcBuildBVH builds at the same quality
// (rtcCommitScene's own BVH is not exposed), converted to canonical form and refit, so
// both are costed by one formula.
//
//   ooc_build            triangles -> the HLBVH layout through the arena (every stage);
//                        h2d/d2h bytes a triangle, the structure's bytes a triangle
//   ooc_build_sah        the same with stage 3b's SAH quality step (issue 8), at large-
//                        root thresholds of 2^k triangles, and/or the SAH top over the
//                        treelets; its SAH over Embree MEDIUM's
//   reference_hierarchy  sorted codes and boxes -> tree (emission and refit only)
//   reference_full       triangles -> boxes, codes, sort, tree (all serial)
//   embree_commit        rtcCommitScene on a filled scene (buffer copies not timed)
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>

#include <ooc/bvh.hpp>
#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>

#include "embree_trees.hpp"

namespace {

// Copies of the bunny (69,451 triangles each) for about `millions` million triangles.
std::string scene_spec(std::int64_t millions) {
  return "builtin:shelves:copies=" + std::to_string(millions == 1 ? 15 : 58 * millions / 4);
}

const ooc::Scene& scene_of(std::int64_t millions) {
  static std::map<std::int64_t, ooc::Scene> scenes;
  auto it = scenes.find(millions);
  if (it == scenes.end()) it = scenes.emplace(millions, ooc::load_scene(scene_spec(millions)).scene).first;
  return it->second;
}

const ooc::ReferenceInput& input_of(std::int64_t millions) {
  static std::map<std::int64_t, std::unique_ptr<ooc::ReferenceInput>> inputs;
  auto& slot = inputs[millions];
  if (!slot) slot = std::make_unique<ooc::ReferenceInput>(ooc::prepare_reference_input(scene_of(millions).view()));
  return *slot;
}

ooc_test::EmbreeDevice& embree_device() {
  static ooc_test::EmbreeDevice device("threads=2");
  return device;
}

// SAH cost of Embree's binary rtcBuildBVH tree at `quality` over the scene's boxes.
double embree_sah(std::int64_t millions, RTCBuildQuality quality) {
  static std::map<std::pair<std::int64_t, int>, double> costs;
  auto key = std::make_pair(millions, int(quality));
  auto it = costs.find(key);
  if (it != costs.end()) return it->second;
  const ooc::ReferenceInput& in = input_of(millions);
  ooc_test::EmbreeTree et = ooc_test::build_embree_tree(embree_device().get(), in.boxes.data(), in.boxes.size(), quality);
  ooc::refit_tree_boxes(et.tree, [&](std::uint64_t i) { return in.boxes[et.order[i]]; });
  return costs[key] = ooc::sah_cost(et.tree);
}

void set_counters(benchmark::State& state, std::uint64_t triangles, double sah) {
  state.counters["tris"] = benchmark::Counter(double(triangles), benchmark::Counter::kIsIterationInvariantRate);
  state.counters["triangles"] = double(triangles);
  state.counters["sah"] = sah;
}

// Builds `scene` once an iteration; the last build and its statistics. One build comes
// first, untimed, its seconds reported as `first_build_ms`: it maps the arena's pages,
// which a GPU's memory has from its allocation on, while the CPU back end's come from the
// OS at their first write, zero-filled. Each benchmark run makes its own arena, and a run
// times only two or three builds, so without it the first write of the arena (560 MiB for
// 4M triangles in-core) was one of a run's builds: about 0.1 s of the run's mean on the
// 2-core VM.
// The host arrays each build allocates (its codes, the segments) stay in the timed builds,
// as Embree's allocations stay in its commits.
template <class Device>
ooc::Hlbvh timed_builds(benchmark::State& state, ooc::DeviceArena<Device>& arena, const ooc::Scene& scene,
                        const ooc::HlbvhBuildConfig& config, ooc::HlbvhBuildStats& stats) {
  const auto start = std::chrono::steady_clock::now();
  ooc::Hlbvh h = ooc::build_hlbvh(arena, scene, config);
  state.counters["first_build_ms"] =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  for (auto _ : state) {
    h = ooc::Hlbvh{};
    h = ooc::build_hlbvh(arena, scene, config, &stats);
    benchmark::DoNotOptimize(h.segments.data());
  }
  return h;
}

// The out-of-core build at arena = scene bytes / range(1); 0 = "everything": 8x the scene's
// bytes, which holds the scene, the sort and stages 1-2 in one piece (stage 3, ~370 arena
// bytes a triangle a round, still goes in a few rounds). A small arena gets pages (and so
// large roots) small enough that stage 3's least round fits half of it.
void BM_ooc_build(benchmark::State& state) {
  using Device = ooc::CpuSimtDevice;
  const ooc::Scene& scene = scene_of(state.range(0));
  const std::uint64_t n = scene.triangle_count();
  const std::int64_t fraction = state.range(1);
  const std::uint64_t arena_bytes = fraction == 0 ? 8 * scene.bytes() : scene.bytes() / std::uint64_t(fraction);
  ooc::HlbvhBuildConfig config;
  ooc::GeometrySources src;
  src.triangles = n;
  src.vertices = scene.vertex_count();
  while (config.page_elements > 256 &&
         ooc::stage3_min_arena_bytes<Device>(src, config.page_elements, config.page_elements) > arena_bytes / 2)
    config.page_elements /= 2;
  Device device;
  ooc::DeviceArena<Device> arena(device, arena_bytes);
  ooc::HlbvhBuildStats stats;
  const ooc::Hlbvh h = timed_builds(state, arena, scene, config, stats);
  const ooc::TrafficCounts traffic = stats.traffic();
  set_counters(state, n, ooc::sah_cost(ooc::hlbvh_canonical_tree(h)));
  state.counters["page"] = config.page_elements;
  state.counters["h2d_per_tri"] = double(traffic.to_device.bytes) / double(n);
  state.counters["h2d_x_scene"] = double(traffic.to_device.bytes) / double(scene.bytes());
  state.counters["d2h_per_tri"] = double(traffic.to_host.bytes) / double(n);
  state.counters["bytes_per_tri"] = double(h.structure_bytes()) / double(n);
  state.counters["arena_MiB"] = double(arena_bytes) / double(1 << 20);
  state.counters["peak_arena_MiB"] = double(stats.peak_arena_bytes) / double(1 << 20);
  for (const ooc::BuildStageFigures& s : stats.stages) state.counters[s.name + "_ms"] = s.seconds * 1e3;
}

// The in-core build with binned-SAH treelets of range(1) bins an axis (0: radix treelets)
// and a large-root threshold of 2^range(2) triangles (2^30: the whole scene one treelet),
// leaf size 1; range(3) = 1 rebuilds the top by SAH over the treelets (top_sah.hpp); nodes of
// fewer than range(4) triangles split by the radix rule (0: SAH down to the leaves).
void BM_ooc_build_sah(benchmark::State& state) {
  using Device = ooc::CpuSimtDevice;
  const std::int64_t millions = state.range(0);
  const ooc::Scene& scene = scene_of(millions);
  const std::uint64_t n = scene.triangle_count();
  ooc::HlbvhBuildConfig config;
  config.treelet_sah_bins = std::uint32_t(state.range(1));
  config.large_root_threshold = std::uint64_t(1) << state.range(2);
  config.top_sah = state.range(3) != 0;
  config.treelet_radix_below = std::uint32_t(state.range(4));
  Device device;
  // Stage 3 takes about 240 arena bytes a triangle of its largest root with the step.
  ooc::DeviceArena<Device> arena(device, std::max<std::uint64_t>(8 * scene.bytes(), 320 * n));
  ooc::HlbvhBuildStats stats;
  const ooc::Hlbvh h = timed_builds(state, arena, scene, config, stats);
  const double sah = ooc::sah_cost(ooc::hlbvh_canonical_tree(h));
  set_counters(state, n, sah);
  state.counters["sah_vs_medium"] = sah / embree_sah(millions, RTC_BUILD_QUALITY_MEDIUM);
  state.counters["large_roots"] = double(stats.large_roots);
  for (const ooc::BuildStageFigures& s : stats.stages) state.counters[s.name + "_ms"] = s.seconds * 1e3;
}

void BM_reference_hierarchy(benchmark::State& state) {
  const ooc::ReferenceInput& in = input_of(state.range(0));
  const std::uint64_t n = in.codes.size();
  const ooc::Aabb* boxes = in.boxes.data();
  ooc::BvhTree tree;
  for (auto _ : state) {
    ooc::build_reference_tree_into(tree, in.codes.data(), n, [boxes](std::uint64_t i) { return boxes[i]; });
    benchmark::DoNotOptimize(tree.nodes.data());
  }
  set_counters(state, n, ooc::sah_cost(tree));
  state.counters["nodes"] = double(tree.nodes.size());
}

void BM_reference_full(benchmark::State& state) {
  const ooc::Scene& scene = scene_of(state.range(0));
  double sah = 0;
  for (auto _ : state) {
    const ooc::ReferenceInput in = ooc::prepare_reference_input(scene.view());
    const ooc::BvhTree tree = ooc::build_reference_tree(in.codes, in.boxes);
    benchmark::DoNotOptimize(tree.nodes.data());
    state.PauseTiming();
    sah = ooc::sah_cost(tree);
    state.ResumeTiming();
  }
  set_counters(state, scene.triangle_count(), sah);
}

void BM_embree_commit(benchmark::State& state, RTCBuildQuality quality) {
  const std::int64_t millions = state.range(0);
  const ooc::Scene& scene = scene_of(millions);
  const double sah = embree_sah(millions, quality);
  for (auto _ : state) {
    state.PauseTiming();
    {
      ooc_test::EmbreeScene embree(embree_device().get(), scene.view(), quality);
      state.ResumeTiming();
      embree.commit();
      state.PauseTiming();
    }
    state.ResumeTiming();
  }
  set_counters(state, scene.triangle_count(), sah);
}

void BM_embree_commit_low(benchmark::State& state) { BM_embree_commit(state, RTC_BUILD_QUALITY_LOW); }
void BM_embree_commit_medium(benchmark::State& state) { BM_embree_commit(state, RTC_BUILD_QUALITY_MEDIUM); }

}  // namespace

BENCHMARK(BM_ooc_build)
    ->ArgNames({"Mtris", "arena_fraction"})
    ->ArgsProduct({{1, 4, 16}, {0, 4, 16}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_ooc_build_sah)
    ->ArgNames({"Mtris", "bins", "threshold_log2", "top_sah", "radix_below"})
    ->ArgsProduct({{1, 4}, {16, 32}, {14, 20, 30}, {0}, {0}})
    ->ArgsProduct({{1, 4}, {0, 8, 16}, {14}, {1}, {0}})
    ->ArgsProduct({{1, 4}, {8, 16}, {14, 16}, {1}, {16, 64, 256, 1024}})
    ->ArgsProduct({{4}, {8}, {14}, {1}, {2048, 4096, 1 << 20}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_reference_hierarchy)->ArgName("Mtris")->Arg(1)->Arg(4)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_reference_full)->ArgName("Mtris")->Arg(1)->Arg(4)->Arg(16)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_embree_commit_low)->ArgName("Mtris")->Arg(1)->Arg(4)->Arg(16)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_embree_commit_medium)->ArgName("Mtris")->Arg(1)->Arg(4)->Arg(16)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
