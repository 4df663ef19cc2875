// The out-of-core sort (§5.1) of 64-bit key / 32-bit value pairs held in host memory, with
// the arena at 1/4, 1/16 and 1/64 of the pairs' bytes, beside the in-core device radix
// sort (arena = everything), single-threaded std::sort and std::stable_sort (the paper's
// CPU baseline) and libstdc++'s parallel-mode sort, in one binary. Keys are random 60-bit
// codes, as the Morton codes the builder sorts. Inputs are restored outside the timed region.
#include <benchmark/benchmark.h>

#include <parallel/algorithm>

#include <algorithm>
#include <cstdint>
#include <numeric>
#include <random>
#include <vector>

#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/sort.hpp>

namespace {

using Device = ooc::CpuSimtDevice;
constexpr std::uint64_t pair_bytes = sizeof(std::uint64_t) + sizeof(std::uint32_t);

struct Pair {
  std::uint64_t key;
  std::uint32_t value;
};

const std::vector<std::uint64_t>& input_keys(std::uint64_t n) {
  static std::vector<std::pair<std::uint64_t, std::vector<std::uint64_t>>> cache;
  for (auto& [size, keys] : cache)
    if (size == n) return keys;
  std::vector<std::uint64_t> keys(n);
  std::mt19937_64 rng(n);
  for (auto& k : keys) k = rng() >> 4;
  cache.emplace_back(n, std::move(keys));
  return cache.back().second;
}

void set_pairs_rate(benchmark::State& state, std::uint64_t n) {
  state.counters["pairs"] = benchmark::Counter(double(n), benchmark::Counter::kIsIterationInvariantRate);
}

/// The out-of-core sort with the arena at data / `divisor` (0: everything, in-core).
void BM_out_of_core_sort(benchmark::State& state) {
  const std::uint64_t n = std::uint64_t(state.range(0));
  const std::uint64_t divisor = std::uint64_t(state.range(1));
  const auto& in = input_keys(n);
  std::vector<std::uint64_t> keys(n), scratch_keys(n);
  std::vector<std::uint32_t> values(n), scratch_values(n);
  Device device;
  const std::uint64_t capacity = divisor == 0 ? 3 * n * pair_bytes + (16u << 20) : n * pair_bytes / divisor;
  ooc::DeviceArena<Device> arena(device, capacity);
  ooc::OutOfCoreSortStats stats;
  // One untimed sort first: the arena and the scratch arrays are touched once, as device
  // memory is ready after cudaMalloc, so the first iteration does not time page faults.
  std::copy(in.begin(), in.end(), keys.begin());
  std::iota(values.begin(), values.end(), 0u);
  ooc::out_of_core_sort(arena, keys.data(), values.data(), n, scratch_keys.data(), scratch_values.data());
  for (auto _ : state) {
    state.PauseTiming();
    std::copy(in.begin(), in.end(), keys.begin());
    std::iota(values.begin(), values.end(), 0u);
    state.ResumeTiming();
    stats = ooc::out_of_core_sort(arena, keys.data(), values.data(), n, scratch_keys.data(), scratch_values.data());
    benchmark::DoNotOptimize(keys.data());
  }
  if (!std::is_sorted(keys.begin(), keys.end())) state.SkipWithError("not sorted");
  set_pairs_rate(state, n);
  state.counters["buckets"] = double(stats.buckets);
  state.counters["levels"] = double(stats.merge_levels);
  state.counters["rounds"] = double(stats.sampled_rounds);
  state.counters["resident"] = stats.resident ? 1.0 : 0.0;
  // The last iteration's split between the bucket sorts and the merge levels (wall ms).
  state.counters["bucket_ms"] = stats.bucket_seconds * 1e3;
  state.counters["merge_ms"] = stats.merge_seconds * 1e3;
  state.counters["h2d_per_data"] = double(stats.traffic.to_device.bytes) / double(n * pair_bytes);
  state.counters["bytes_moved_per_pair"] = double(stats.traffic.bytes()) / double(n);
  state.SetLabel(divisor == 0 ? "arena=everything" : "arena=1/" + std::to_string(divisor));
}

/// The device radix sort alone on pairs already in device memory (no traffic).
void BM_in_core_device_sort(benchmark::State& state) {
  const std::uint64_t n = std::uint64_t(state.range(0));
  const auto& in = input_keys(n);
  std::vector<std::uint64_t> keys(n);
  std::vector<std::uint32_t> values(n);
  std::vector<unsigned char> temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, std::uint32_t>(n));
  Device device;
  std::copy(in.begin(), in.end(), keys.begin());
  ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size());  // warm-up
  for (auto _ : state) {
    state.PauseTiming();
    std::copy(in.begin(), in.end(), keys.begin());
    std::iota(values.begin(), values.end(), 0u);
    state.ResumeTiming();
    ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size());
    benchmark::DoNotOptimize(keys.data());
  }
  set_pairs_rate(state, n);
}

template <class Sort>
void run_std_sort(benchmark::State& state, Sort sort) {
  const std::uint64_t n = std::uint64_t(state.range(0));
  const auto& in = input_keys(n);
  std::vector<Pair> pairs(n);
  for (auto _ : state) {
    state.PauseTiming();
    for (std::uint64_t i = 0; i < n; ++i) pairs[i] = {in[i], std::uint32_t(i)};
    state.ResumeTiming();
    sort(pairs);
    benchmark::DoNotOptimize(pairs.data());
  }
  set_pairs_rate(state, n);
}

bool by_key(const Pair& a, const Pair& b) { return a.key < b.key; }

void BM_std_sort(benchmark::State& state) {
  run_std_sort(state, [](std::vector<Pair>& p) { std::sort(p.begin(), p.end(), by_key); });
}
void BM_std_stable_sort(benchmark::State& state) {
  run_std_sort(state, [](std::vector<Pair>& p) { std::stable_sort(p.begin(), p.end(), by_key); });
}
void BM_parallel_sort(benchmark::State& state) {
  run_std_sort(state, [](std::vector<Pair>& p) { __gnu_parallel::sort(p.begin(), p.end(), by_key); });
}

void sizes(benchmark::internal::Benchmark* b) {
  for (int log2n : {20, 22, 24, 26}) b->Arg(std::int64_t(1) << log2n);
}
void sizes_and_arenas(benchmark::internal::Benchmark* b) {
  for (int log2n : {20, 22, 24, 26})
    for (int divisor : {0, 4, 16, 64}) b->Args({std::int64_t(1) << log2n, divisor});
}

}  // namespace

BENCHMARK(BM_out_of_core_sort)->Apply(sizes_and_arenas)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_in_core_device_sort)->Apply(sizes)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_std_sort)->Apply(sizes)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_std_stable_sort)->Apply(sizes)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_parallel_sort)->Apply(sizes)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK_MAIN();
