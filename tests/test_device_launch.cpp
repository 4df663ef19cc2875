// The CPU SIMT launch's block distribution (equal shares, chunks from the front, the back
// half stolen by a worker that ran out): every block of a grid runs exactly once, whatever
// the grid, the worker count (more workers than cores included) and however unequal the
// blocks' work; and the per-label statistics, whose last entry the launch keeps.
#include <doctest/doctest.h>

#include <cstdint>
#include <vector>

#include <ooc/device/cpu_simt.hpp>

#include "backends.hpp"

namespace {

// Block b adds 1 to runs[b]; blocks listed as heavy spin first, so that the other
// workers run out and steal while they are busy.
struct CountRuns {
  static constexpr std::uint32_t block_threads = 32;
  std::uint32_t* runs;
  std::uint64_t heavy_every;  ///< Every heavy_every-th block is heavy (0: none).
  std::uint64_t* sink;

  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    const std::uint64_t b = block.index();
    const std::uint64_t work = heavy_every != 0 && b % heavy_every == 0 ? 200000 : 10;
    block.phase([&](std::uint32_t t) {
      if (t != 0) return;
      std::uint64_t x = b;
      for (std::uint64_t i = 0; i < work; ++i) x = x * 6364136223846793005ull + 1442695040888963407ull;
      block.atomic_add(sink, x & 1);
      block.atomic_add(runs + b, 1u);
    });
  }
};

}  // namespace

TEST_CASE("cpu-simt launch: every block runs once, for any grid, worker count and work balance") {
  std::uint64_t sink = 0;
  for (int threads : {1, 2, 3, 8}) {
    for (std::uint64_t blocks : {1ull, 2ull, 3ull, 7ull, 64ull, 129ull, 1000ull, 70001ull}) {
      for (std::uint64_t heavy_every : {0ull, 1ull << 40, 97ull}) {
        CAPTURE(threads);
        CAPTURE(blocks);
        CAPTURE(heavy_every);
        if (heavy_every == 97 && blocks > 1000) continue;  // keep the test fast
        ooc::CpuSimtOptions options;
        options.threads = threads;
        options.shuffle = ooc_test::shuffled_run();
        ooc::CpuSimtDevice device(options);
        std::vector<std::uint32_t> runs(blocks, 0);
        // Twice on one device: the second launch reuses the first one's worker ranges.
        for (int round = 1; round <= 2; ++round) {
          device.launch("test.count_runs", blocks, CountRuns{runs.data(), heavy_every, &sink});
          std::uint64_t wrong = 0;
          for (std::uint32_t r : runs) wrong += r != std::uint32_t(round);
          CHECK(wrong == 0);
        }
        CHECK(device.kernel_stats().at("test.count_runs").launches == 2);
        CHECK(device.kernel_stats().at("test.count_runs").blocks == 2 * blocks);
      }
    }
  }
}

TEST_CASE("cpu-simt launch: statistics per label, across alternating labels, resets and copies") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  std::vector<std::uint32_t> runs(10, 0);
  std::uint64_t sink = 0;
  // Labels with equal text at different addresses count as one.
  char label_copy[] = "test.a";
  for (int i = 0; i < 3; ++i) {
    device.launch("test.a", 2, CountRuns{runs.data(), 0, &sink});
    device.launch("test.b", 3, CountRuns{runs.data(), 0, &sink});
    device.launch(label_copy, 1, CountRuns{runs.data(), 0, &sink});
  }
  CHECK(device.kernel_stats().size() == 2);
  CHECK(device.kernel_stats().at("test.a").launches == 6);
  CHECK(device.kernel_stats().at("test.a").blocks == 9);
  CHECK(device.kernel_stats().at("test.b").launches == 3);
  // A copy counts on in its own map, the original in its own.
  ooc::CpuSimtDevice copy = device;
  copy.launch("test.b", 1, CountRuns{runs.data(), 0, &sink});
  device.launch("test.a", 1, CountRuns{runs.data(), 0, &sink});
  CHECK(copy.kernel_stats().at("test.b").launches == 4);
  CHECK(copy.kernel_stats().at("test.a").launches == 6);
  CHECK(device.kernel_stats().at("test.b").launches == 3);
  CHECK(device.kernel_stats().at("test.a").launches == 7);
  device.reset_kernel_stats();
  CHECK(device.kernel_stats().empty());
  device.launch("test.a", 1, CountRuns{runs.data(), 0, &sink});
  CHECK(device.kernel_stats().at("test.a").launches == 1);
}
