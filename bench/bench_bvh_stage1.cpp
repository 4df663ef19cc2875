// Stage 1 of the out-of-core emission (§5.2.1): the block descriptor and the root treelet
// at root_bits 20 on the sorted Morton codes of procedural scenes (bunnies on shelves,
// about 1M and 4M triangles), on the CPU SIMT device with 2 threads, beside a serial host
// baseline that emits the same treelet with the reference builder's binary search
// (radix_tree_split) and stops at the same cut. Rates as `codes` (codes per second).
//
//   stage1/<M>/1   arena holds everything (one bucket)
//   stage1/<M>/16  root_treelet_min_arena_bytes (enough for any codes), buckets of N/16 codes
//   serial/<M>     the host baseline
#include <benchmark/benchmark.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>

namespace {

using Device = ooc::CpuSimtDevice;

const std::vector<std::uint64_t>& codes_of(std::int64_t millions) {
  static std::map<std::int64_t, std::unique_ptr<std::vector<std::uint64_t>>> all;
  auto& slot = all[millions];
  if (!slot) {
    const std::string spec = "builtin:shelves:copies=" + std::to_string(millions == 1 ? 15 : 58 * millions / 4);
    const ooc::Scene scene = ooc::load_scene(spec).scene;
    slot = std::make_unique<std::vector<std::uint64_t>>(ooc::prepare_reference_input(scene.view()).codes);
  }
  return *slot;
}

void BM_stage1(benchmark::State& state) {
  const auto& codes = codes_of(state.range(0));
  const std::uint64_t n = codes.size(), buckets = std::uint64_t(state.range(1));
  ooc::BlockDescriptorConfig config;
  if (buckets > 1) config.bucket_codes = (n + buckets - 1) / buckets;
  const std::uint64_t capacity =
      buckets > 1 ? ooc::root_treelet_min_arena_bytes<Device>(n, config) : std::uint64_t(1) << 30;
  ooc::CpuSimtOptions options;
  options.threads = 2;
  Device device(options);
  ooc::DeviceArena<Device> arena(device, capacity);
  ooc::RootTreeletStats stats;
  for (auto _ : state) {
    ooc::RootTreelet treelet = ooc::emit_root_treelet(arena, codes.data(), n, config, &stats);
    benchmark::DoNotOptimize(treelet.nodes.data());
  }
  state.counters["codes"] = benchmark::Counter(double(n), benchmark::Counter::kIsIterationInvariantRate);
  state.counters["nodes"] = double(stats.nodes);
  state.counters["buckets"] = double(stats.buckets);
  state.counters["arena_MiB"] = double(capacity) / (1 << 20);
  state.counters["h2d_B_per_code"] = double(stats.traffic.to_device.bytes) / double(n);
}

// The same treelet on the host: a stack of ranges, split by radix_tree_split until the
// range's end codes agree on the first 20 bits.
void BM_serial(benchmark::State& state) {
  const auto& codes = codes_of(state.range(0));
  const std::uint64_t n = codes.size();
  struct Range {
    std::uint64_t first, count;
  };
  std::vector<Range> stack, nodes;
  for (auto _ : state) {
    nodes.clear();
    stack.assign(1, {0, n});
    while (!stack.empty()) {
      const Range r = stack.back();
      stack.pop_back();
      nodes.push_back(r);
      const std::uint64_t a = codes[r.first], b = codes[r.first + r.count - 1];
      if (r.count < 2 || ((a ^ b) >> 40) == 0) continue;
      const std::uint64_t s = ooc::radix_tree_split(codes.data(), r.first, r.count);
      stack.push_back({s, r.first + r.count - s});
      stack.push_back({r.first, s - r.first});
    }
    benchmark::DoNotOptimize(nodes.data());
  }
  state.counters["codes"] = benchmark::Counter(double(n), benchmark::Counter::kIsIterationInvariantRate);
  state.counters["nodes"] = double(nodes.size());
}

}  // namespace

BENCHMARK(BM_stage1)->ArgsProduct({{1, 4}, {1, 16}})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_serial)->Arg(1)->Arg(4)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
