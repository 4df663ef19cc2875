// Paged gather (out[i] = src[idx[i]]) over random and sequential indices with the device
// arena at 1/4, 1/16 and 1/64 of the source array, beside the same gather with everything
// resident (the baseline: one plain kernel over device arrays), with both eviction
// policies. Counters: rounds, bytes
// moved per element (both directions, tables included), modeled PCIe 3.0 transfer time
// per element, elements/s.
#include <benchmark/benchmark.h>

#include <ooc/device.hpp>
#include <ooc/memory.hpp>

#include <cstdint>
#include <random>
#include <vector>

namespace {

using Device = ooc::CpuSimtDevice;
constexpr std::uint64_t src_size = 1u << 22;  // 16 MiB of uint32
constexpr std::uint64_t gathers = 1u << 14;   // threads; status flags, idx and out share the arena
constexpr std::uint32_t small_page = 1024;    // idx and out pages (src uses the paper's 16K)

struct Data {
  std::vector<std::uint32_t> src, idx;
};

const Data& data(bool sequential) {
  static Data cache[2];
  Data& d = cache[sequential ? 1 : 0];
  if (d.src.empty()) {
    d.src.resize(src_size);
    for (std::uint64_t i = 0; i < src_size; ++i) d.src[i] = std::uint32_t(i * 2654435761u);
    d.idx.resize(gathers);
    std::mt19937_64 rng(42);
    for (std::uint64_t i = 0; i < gathers; ++i)
      d.idx[i] = sequential ? std::uint32_t(i * (src_size / gathers)) : std::uint32_t(rng() % src_size);
  }
  return d;
}

struct PagedGather {
  static constexpr std::uint32_t block_threads = 128;
  ooc::PagedView<std::uint32_t> idx, src, out;
  std::uint32_t* status;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n || status[i] == 0) return;
      const std::uint32_t me = std::uint32_t(i);
      std::uint32_t j, v;
      if (!idx.read(block, i, me, j) || !src.read(block, j, me, v) || !out.write(block, i, me, v)) return;
      status[i] = 0;
    });
  }
};

struct ResidentGather {
  static constexpr std::uint32_t block_threads = 128;
  const std::uint32_t *idx, *src;
  std::uint32_t* out;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < n) out[i] = src[idx[i]];
    });
  }
};

// Args: sequential (0/1), arena fraction of the source array (1 = everything fits),
// eviction (0 = the paper's, 1 = LRU).
void BM_paged_gather(benchmark::State& state) {
  const bool sequential = state.range(0) != 0;
  const std::uint64_t fraction = std::uint64_t(state.range(1));
  const Data& d = data(sequential);
  std::vector<std::uint32_t> idx = d.idx, src = d.src, out(gathers);
  Device device;
  using PA = ooc::PagedArray<std::uint32_t, Device>;
  // The arena: 1/fraction of the source array's bytes, plus room for the status flags
  // and the small idx and out arrays (whole) so that the fraction is the source's.
  const std::uint64_t side = PA::arena_bytes(gathers, small_page, gathers / small_page);
  const std::uint64_t src_budget = fraction == 1 ? PA::arena_bytes(src_size, ooc::default_page_elements,
                                                                   src_size / ooc::default_page_elements)
                                                 : src_size * sizeof(std::uint32_t) / fraction;
  ooc::DeviceArena<Device> arena(device, src_budget + 2 * side + ooc::RoundDriver<Device>::arena_bytes(gathers));
  PA a_src(arena, src.data(), src_size, PA::slots_for_budget(src_budget, src_size, ooc::default_page_elements),
           ooc::default_page_elements, "src");
  PA a_idx(arena, idx.data(), gathers, gathers / small_page, small_page, "idx");
  PA a_out(arena, out.data(), gathers, gathers / small_page, small_page, "out");
  ooc::PagingConfig config;
  config.eviction = state.range(2) != 0 ? ooc::EvictionPolicy::lru : ooc::EvictionPolicy::paper;
  ooc::RoundDriver<Device> driver(arena, config);
  ooc::PagingStats stats;
  std::uint64_t rounds = 0, bytes = 0;
  double modeled = 0;
  for (auto _ : state) {
    stats = driver.run(
        "bench_gather", gathers,
        [&](const ooc::PagingRound& round) {
          device.launch(round.label, ooc::blocks_for(gathers, PagedGather::block_threads),
                        PagedGather{a_idx.view(), a_src.view(), a_out.view(), round.status.data, gathers});
        },
        a_src, a_idx, a_out);
    rounds += stats.rounds;
    bytes += stats.traffic.bytes();
    modeled += ooc::TransferModel{}.seconds(stats.traffic);
    benchmark::DoNotOptimize(out.data());
  }
  const double iterations = double(state.iterations());
  state.counters["rounds"] = double(rounds) / iterations;
  state.counters["bytes_per_elem"] = double(bytes) / iterations / double(gathers);
  state.counters["pcie_us_per_kelem"] = modeled / iterations / double(gathers) * 1e9;
  state.counters["src_slots"] = double(a_src.slots());
  state.counters["elems/s"] = benchmark::Counter(double(gathers) * iterations, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_paged_gather)
    ->ArgNames({"sequential", "arena_fraction", "lru"})
    ->ArgsProduct({{0, 1}, {1, 4, 16, 64}, {0, 1}})
    ->Unit(benchmark::kMillisecond);

// The baseline: everything resident, one launch, no paging.
void BM_resident_gather(benchmark::State& state) {
  const bool sequential = state.range(0) != 0;
  const Data& d = data(sequential);
  Device device;
  ooc::DeviceArena<Device> arena(device, (src_size + 2 * gathers) * sizeof(std::uint32_t) + 1024);
  auto src = arena.allocate<std::uint32_t>(src_size, "src");
  auto idx = arena.allocate<std::uint32_t>(gathers, "idx");
  auto out = arena.allocate<std::uint32_t>(gathers, "out");
  arena.upload(src, d.src.data(), "src");
  arena.upload(idx, d.idx.data(), "idx");
  for (auto _ : state) {
    device.launch("bench_resident_gather", ooc::blocks_for(gathers, ResidentGather::block_threads),
                  ResidentGather{idx.data, src.data, out.data, gathers});
    benchmark::DoNotOptimize(out.data);
  }
  state.counters["elems/s"] =
      benchmark::Counter(double(gathers) * double(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_resident_gather)->ArgNames({"sequential"})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
