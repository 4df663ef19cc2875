// The in-core reference builder as the paper's single-threaded CPU baseline (Table 2),
// beside Embree's rtcCommitScene at RTC_BUILD_QUALITY_LOW (its Morton builder) and MEDIUM
// (binned SAH) on 2 threads, on the same procedural triangles (bunnies on shelves, about
// 1M and 4M triangles). Rates as `tris` (triangles per second, shown as M/s); each row
// also reports the SAH cost (issue 6 point 8: inner nodes and triangles cost 1, areas
// relative to the root) of its tree:
// ours directly, Embree's through the binary tree rtcBuildBVH builds at the same quality
// (rtcCommitScene's own BVH is not exposed), converted to canonical form and refit, so
// both are costed by one formula.
//
//   reference_hierarchy  sorted codes and boxes -> tree (emission and refit only)
//   reference_full       triangles -> boxes, codes, sort, tree (all serial)
//   embree_commit        rtcCommitScene on a filled scene (buffer copies not timed)
#include <benchmark/benchmark.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>

#include <ooc/bvh.hpp>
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

BENCHMARK(BM_reference_hierarchy)->ArgName("Mtris")->Arg(1)->Arg(4)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_reference_full)->ArgName("Mtris")->Arg(1)->Arg(4)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_embree_commit_low)->ArgName("Mtris")->Arg(1)->Arg(4)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_embree_commit_medium)->ArgName("Mtris")->Arg(1)->Arg(4)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
