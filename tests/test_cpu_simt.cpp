// The CPU SIMT back end: phases are real barriers, shared storage is per block, indices
// and atomics behave as on a GPU, and results do not depend on worker threads or order.
#include <doctest/doctest.h>

#include <algorithm>
#include <numeric>
#include <vector>

#include "backends.hpp"

namespace {

// Each thread writes its value to shared storage, then reads its neighbour's: correct only
// if the barrier between the phases is real (every write done before any read).
struct RotateThroughShared {
  static constexpr std::uint32_t block_threads = 128;
  struct Shared {
    std::uint32_t staged[128];
  };
  const std::uint32_t* in;
  std::uint32_t* out;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t t) {
      std::uint64_t i = block.global_thread(t);
      shared.staged[t] = i < n ? in[i] : 0u;
    });
    block.phase([&](std::uint32_t t) {
      std::uint64_t i = block.global_thread(t);
      if (i < n) out[i] = shared.staged[(t + 1) % block_threads];
    });
  }
};

// Block-uniform control flow between phases: a tree reduction that halves the active
// threads each step, reading the loop bound from shared storage.
struct TreeSum {
  static constexpr std::uint32_t block_threads = 64;
  struct Shared {
    std::uint64_t partial[64];
    std::uint32_t active;
  };
  const std::uint64_t* in;
  std::uint64_t* block_sums;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t t) {
      std::uint64_t i = block.global_thread(t);
      shared.partial[t] = i < n ? in[i] : 0u;
      if (t == 0) shared.active = block_threads / 2;
    });
    while (shared.active > 0) {
      std::uint32_t active = shared.active;
      block.phase([&](std::uint32_t t) {
        if (t < active) shared.partial[t] += shared.partial[t + active];
      });
      block.phase([&](std::uint32_t t) {
        if (t == 0) shared.active = active / 2;
      });
    }
    block.phase([&](std::uint32_t t) {
      if (t == 0) block_sums[block.index()] = shared.partial[0];
    });
  }
};

struct IndexProbe {
  static constexpr std::uint32_t block_threads = 32;
  std::uint64_t* global_ids;
  std::uint32_t* blocks_seen;
  std::uint32_t* counter;
  std::uint32_t* max_block;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      std::uint64_t g = block.global_thread(t);
      global_ids[g] = g;
      if (t == 0) blocks_seen[block.index()] = block.grid_blocks();
      block.atomic_add(counter, 1u);
      block.atomic_max(max_block, block.index());
    });
  }
};

// A racy kernel: every thread writes its id to one shared word; the last writer wins.
struct LastWriter {
  static constexpr std::uint32_t block_threads = 64;
  struct Shared {
    std::uint32_t word;
  };
  std::uint32_t* out;
  template <class Block>
  void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t t) { shared.word = t; });
    block.phase([&](std::uint32_t t) {
      if (t == 0) out[block.index()] = shared.word;
    });
  }
};

}  // namespace

TEST_CASE("cpu-simt: a value written in one phase is seen by every thread in the next") {
  for (std::uint64_t n : {0ull, 1ull, 127ull, 128ull, 129ull, 1000ull}) {
    std::vector<std::uint32_t> in(n), out(n, 0xFFFFFFFFu);
    std::iota(in.begin(), in.end(), 7u);
    for (const auto& options : ooc_test::equivalent_device_options()) {
      ooc::CpuSimtDevice device(options);
      device.launch("test.rotate", ooc::blocks_for(n, 128), RotateThroughShared{in.data(), out.data(), n});
      for (std::uint64_t i = 0; i < n; ++i) {
        std::uint64_t block_start = i / 128 * 128;
        std::uint64_t source = block_start + (i - block_start + 1) % 128;
        REQUIRE(out[i] == (source < n ? in[source] : 0u));
      }
    }
  }
}

TEST_CASE("cpu-simt: block-uniform loops between phases reduce each block") {
  const std::uint64_t n = 64 * 37 + 5;
  std::vector<std::uint64_t> in(n);
  for (std::uint64_t i = 0; i < n; ++i) in[i] = (i * 2654435761u) % 1000003u;
  const std::uint64_t blocks = ooc::blocks_for(n, 64);
  for (const auto& options : ooc_test::equivalent_device_options()) {
    ooc::CpuSimtDevice device(options);
    std::vector<std::uint64_t> sums(blocks, 0);
    device.launch("test.tree_sum", blocks, TreeSum{in.data(), sums.data(), n});
    for (std::uint64_t b = 0; b < blocks; ++b) {
      std::uint64_t expected = 0;
      for (std::uint64_t i = b * 64; i < std::min(n, (b + 1) * 64); ++i) expected += in[i];
      REQUIRE(sums[b] == expected);
    }
  }
}

TEST_CASE("cpu-simt: indices cover the grid once, atomics count every thread") {
  const std::uint64_t blocks = 1000;
  std::vector<std::uint64_t> ids(blocks * 32, ~0ull);
  std::vector<std::uint32_t> seen(blocks, 0);
  std::uint32_t counter = 0, max_block = 0;
  ooc::CpuSimtDevice device = ooc_test::make_device(2);
  device.launch("test.indices", blocks, IndexProbe{ids.data(), seen.data(), &counter, &max_block});
  for (std::uint64_t i = 0; i < ids.size(); ++i) REQUIRE(ids[i] == i);
  CHECK(std::all_of(seen.begin(), seen.end(), [](std::uint32_t g) { return g == 1000; }));
  CHECK(counter == blocks * 32);
  CHECK(max_block == blocks - 1);
  CHECK(device.kernel_stats().at("test.indices").launches == 1);
  CHECK(device.kernel_stats().at("test.indices").blocks == blocks);
}

TEST_CASE("cpu-simt: the shuffled mode really changes the order of threads in a phase") {
  // The racy kernel gives the in-order answer without shuffling and other answers with
  // it: proof that the debug mode can expose such races.
  std::vector<std::uint32_t> out(64, 0);
  ooc::CpuSimtDevice in_order(ooc::CpuSimtOptions{1, false, 1});
  in_order.launch("test.last_writer", out.size(), LastWriter{out.data()});
  CHECK(std::all_of(out.begin(), out.end(), [](std::uint32_t w) { return w == 63; }));
  ooc::CpuSimtDevice shuffled(ooc::CpuSimtOptions{1, true, 1});
  shuffled.launch("test.last_writer", out.size(), LastWriter{out.data()});
  CHECK(std::count(out.begin(), out.end(), 63u) < 8);
}
