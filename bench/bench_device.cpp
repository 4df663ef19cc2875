// The device layer's figures: the device radix sort of 64-bit key / 32-bit value pairs on
// the CPU SIMT back end beside single-threaded std::sort and std::stable_sort (the paper's
// CPU baseline) and libstdc++'s parallel-mode sort; and the emulation overhead, a
// streaming kernel (y = a*x + y) on the SIMT back end beside the same loop as a plain
// `omp parallel for`. Every sort restores its unsorted input outside the timed region.
#include <benchmark/benchmark.h>

#include <omp.h>
#include <parallel/algorithm>

#include <algorithm>
#include <cstdint>
#include <random>
#include <vector>

#include <ooc/device.hpp>

namespace {

struct Pair {
  std::uint64_t key;
  std::uint32_t value;
};

// Random 64-bit keys (all eight digits live), values = input index.
struct Input {
  std::vector<std::uint64_t> keys;
  std::vector<std::uint32_t> values;
  std::vector<Pair> pairs;
};

const Input& input(std::uint64_t n) {
  static std::vector<std::pair<std::uint64_t, Input>> cache;
  for (auto& [size, in] : cache)
    if (size == n) return in;
  Input in;
  std::mt19937_64 rng(n);
  in.keys.resize(n);
  in.values.resize(n);
  in.pairs.resize(n);
  for (std::uint64_t i = 0; i < n; ++i) {
    in.keys[i] = rng();
    in.values[i] = std::uint32_t(i);
    in.pairs[i] = Pair{in.keys[i], in.values[i]};
  }
  cache.emplace_back(n, std::move(in));
  return cache.back().second;
}

void set_rate(benchmark::State& state, std::uint64_t n) {
  state.counters["keys"] = benchmark::Counter(double(n), benchmark::Counter::kIsIterationInvariantRate);
}

void BM_device_radix_sort_pairs(benchmark::State& state) {
  const std::uint64_t n = std::uint64_t(state.range(0));
  const Input& in = input(n);
  ooc::CpuSimtDevice device;
  std::vector<std::uint64_t> keys(n);
  std::vector<std::uint32_t> values(n);
  std::vector<unsigned char> temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, std::uint32_t>(n));
  for (auto _ : state) {
    state.PauseTiming();
    std::copy(in.keys.begin(), in.keys.end(), keys.begin());
    std::copy(in.values.begin(), in.values.end(), values.begin());
    state.ResumeTiming();
    ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size());
    benchmark::DoNotOptimize(keys.data());
  }
  set_rate(state, n);
  state.SetLabel(device.name());
}

template <class Sort>
void run_pair_sort(benchmark::State& state, Sort sort) {
  const std::uint64_t n = std::uint64_t(state.range(0));
  const Input& in = input(n);
  std::vector<Pair> pairs(n);
  for (auto _ : state) {
    state.PauseTiming();
    std::copy(in.pairs.begin(), in.pairs.end(), pairs.begin());
    state.ResumeTiming();
    sort(pairs);
    benchmark::DoNotOptimize(pairs.data());
  }
  set_rate(state, n);
}

bool by_key(const Pair& a, const Pair& b) { return a.key < b.key; }

void BM_std_sort_pairs(benchmark::State& state) {
  run_pair_sort(state, [](std::vector<Pair>& p) { std::sort(p.begin(), p.end(), by_key); });
}
void BM_std_stable_sort_pairs(benchmark::State& state) {
  run_pair_sort(state, [](std::vector<Pair>& p) { std::stable_sort(p.begin(), p.end(), by_key); });
}
void BM_gnu_parallel_sort_pairs(benchmark::State& state) {
  run_pair_sort(state, [](std::vector<Pair>& p) { __gnu_parallel::sort(p.begin(), p.end(), by_key); });
  state.SetLabel(std::to_string(omp_get_max_threads()) + " threads");
}

// y = a*x + y, one item per thread: the least work a kernel can do per byte moved, so
// what the back end adds (blocks, phases, the launch) shows in full. Full blocks take a
// path without the bounds check (block-uniform, as CUB's full-tile specialisation): on
// the CPU back end that phase is a branch-free loop the compiler vectorises.
struct Saxpy {
  static constexpr std::uint32_t block_threads = 256;
  /// Items a thread, contiguous (a float4 load and store a thread on a GPU): a block
  /// covers 1024 items, so the launch's cost a block is spread over four times the work
  /// of one item a thread.
  static constexpr std::uint32_t items = 4;
  static constexpr std::uint32_t block_items = block_threads * items;
  float a;
  const float* x;
  float* y;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    // The fields in locals, as the OpenMP loop has them: the compiler cannot prove that
    // the stores to y leave the kernel object alone, and checked every block's loop
    // against it at run time (docs/DEVICE.md, "fields to locals").
    const float scale = a;
    const float* const in = x;
    float* const out = y;
    const std::uint64_t first = block.index() * block_items;
    if (first + block_items <= n) {
      block.phase([&](std::uint32_t t) {
        const std::uint64_t i = first + std::uint64_t(t) * items;
        for (std::uint32_t k = 0; k < items; ++k) out[i + k] = scale * in[i + k] + out[i + k];
      });
    } else {
      const std::uint64_t count = n;
      block.phase([&](std::uint32_t t) {
        const std::uint64_t i = first + std::uint64_t(t) * items;
        for (std::uint32_t k = 0; k < items; ++k)
          if (i + k < count) out[i + k] = scale * in[i + k] + out[i + k];
      });
    }
  }
};

void set_stream_rate(benchmark::State& state, std::uint64_t n) {
  state.counters["bytes"] = benchmark::Counter(double(n * 3 * sizeof(float)), benchmark::Counter::kIsIterationInvariantRate,
                                               benchmark::Counter::kIs1024);
}

void BM_saxpy_simt(benchmark::State& state) {
  const std::uint64_t n = std::uint64_t(state.range(0));
  std::vector<float> x(n, 1.0f), y(n, 2.0f);
  ooc::CpuSimtDevice device;
  for (auto _ : state) {
    device.launch("bench.saxpy", ooc::blocks_for(n, Saxpy::block_items), Saxpy{0.5f, x.data(), y.data(), n});
    benchmark::DoNotOptimize(y.data());
  }
  set_stream_rate(state, n);
}

void BM_saxpy_omp(benchmark::State& state) {
  const std::int64_t n = state.range(0);
  std::vector<float> x(n, 1.0f), y(n, 2.0f);
  const float a = 0.5f;
  float* yp = y.data();
  const float* xp = x.data();
  for (auto _ : state) {
#pragma omp parallel for schedule(static)
    for (std::int64_t i = 0; i < n; ++i) yp[i] = a * xp[i] + yp[i];
    benchmark::DoNotOptimize(y.data());
  }
  set_stream_rate(state, std::uint64_t(n));
}

}  // namespace

BENCHMARK(BM_device_radix_sort_pairs)->RangeMultiplier(4)->Range(1 << 16, 1 << 24)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_std_sort_pairs)->RangeMultiplier(4)->Range(1 << 16, 1 << 24)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_std_stable_sort_pairs)->RangeMultiplier(4)->Range(1 << 16, 1 << 24)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_gnu_parallel_sort_pairs)->RangeMultiplier(4)->Range(1 << 16, 1 << 24)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_saxpy_simt)->RangeMultiplier(16)->Range(1 << 16, 1 << 24)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(BM_saxpy_omp)->RangeMultiplier(16)->Range(1 << 16, 1 << 24)->Unit(benchmark::kMicrosecond)->UseRealTime();

BENCHMARK_MAIN();
