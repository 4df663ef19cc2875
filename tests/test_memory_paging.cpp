// Paged arrays and the round driver (ooc/memory/paged_array.hpp, round_driver.hpp):
// results against plain serial loops and against an arena that holds everything, the
// eviction policies, hand-computed traffic, the progress guarantee and its errors.
#include <doctest/doctest.h>

#include "backends.hpp"

#include <ooc/memory.hpp>

#include <algorithm>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

namespace {

using Device = ooc::CpuSimtDevice;
using Arena = ooc::DeviceArena<Device>;

/// out[i] = 3 * src[idx[i]] + 1, every array paged. Restartable: reads first, then one
/// write of a value computed from the inputs, then the flag.
struct PagedGather {
  static constexpr std::uint32_t block_threads = 64;
  ooc::PagedView<std::uint32_t> idx;
  ooc::PagedView<std::uint32_t> src;
  ooc::PagedView<std::uint32_t> out;
  std::uint32_t* status;
  std::uint64_t n;
  bool prefetch_far = false;  ///< Hint the element half the array away first (`PagedView::prefetch`).
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n || status[i] == 0) return;
      const std::uint32_t me = std::uint32_t(i);
      std::uint32_t j = 0, v = 0;
      if (!idx.read(block, i, me, j)) return;
      if (prefetch_far) src.prefetch(block, (j + src.size / 2) % src.size);
      if (!src.read(block, j, me, v)) return;
      if (!out.write(block, i, me, 3 * v + 1)) return;
      status[i] = 0;
    });
  }
};

/// dst[perm[i]] = src[i] + 7 with src and perm read directly, dst paged.
struct PagedScatter {
  static constexpr std::uint32_t block_threads = 32;
  ooc::PagedView<std::uint32_t> perm;
  ooc::PagedView<std::uint32_t> dst;
  std::uint32_t* status;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n || status[i] == 0) return;
      std::uint32_t p = 0;
      if (!perm.read(block, i, std::uint32_t(i), p)) return;
      if (!dst.write(block, p, std::uint32_t(i), std::uint32_t(i) * 2654435761u + 7)) return;
      status[i] = 0;
    });
  }
};

struct GatherSetup {
  std::uint64_t src_size = 1u << 18;     // 1 MiB of uint32
  std::uint64_t threads = 256;
  std::uint32_t src_page = 1024;         // 4 KiB pages
  std::uint32_t small_page = 64;         // idx and out pages
  std::uint64_t src_slots = 1, idx_slots = 1, out_slots = 1;
  std::uint64_t capacity = (1u << 20) / 100;  // the arena: 1/100 of src
  bool sequential = false;
};

struct GatherResult {
  std::vector<std::uint32_t> out;
  ooc::PagingStats stats;
  std::uint64_t peak = 0;
};

std::vector<std::uint32_t> make_src(std::uint64_t n) {
  std::vector<std::uint32_t> src(n);
  for (std::uint64_t i = 0; i < n; ++i) src[i] = std::uint32_t(i * 2246822519u + 374761393u);
  return src;
}

std::vector<std::uint32_t> make_idx(const GatherSetup& s) {
  std::vector<std::uint32_t> idx(s.threads);
  std::mt19937 rng(11);
  for (std::uint64_t i = 0; i < s.threads; ++i)
    idx[i] = s.sequential ? std::uint32_t(i * (s.src_size / s.threads)) : std::uint32_t(rng() % s.src_size);
  if (s.threads > 2) idx[1] = std::uint32_t(s.src_size - 1), idx[2] = 0;  // both ends
  return idx;
}

/// One run of `PagedGather` over `threads` threads through `driver`.
ooc::PagingStats drive_gather(Device& device, ooc::RoundDriver<Device>& driver, std::uint64_t threads,
                              ooc::PagedArray<std::uint32_t, Device>& a_idx, ooc::PagedArray<std::uint32_t, Device>& a_src,
                              ooc::PagedArray<std::uint32_t, Device>& a_out, bool prefetch_far = false) {
  return driver.run(
      "gather", threads,
      [&](const ooc::PagingRound& round) {
        device.launch(round.label, ooc::blocks_for(threads, PagedGather::block_threads),
                      PagedGather{a_idx.view(), a_src.view(), a_out.view(), round.status.data, threads, prefetch_far});
      },
      a_src, a_idx, a_out);
}

GatherResult run_gather(const GatherSetup& s, ooc::PagingConfig config, Device& device, bool prefetch_far = false) {
  auto src = make_src(s.src_size);
  auto idx = make_idx(s);
  GatherResult r;
  r.out.assign(s.threads, 0xDEADBEEFu);
  Arena arena(device, s.capacity);
  ooc::PagedArray<std::uint32_t, Device> a_src(arena, src.data(), src.size(), s.src_slots, s.src_page, "src");
  ooc::PagedArray<std::uint32_t, Device> a_idx(arena, idx.data(), idx.size(), s.idx_slots, s.small_page, "idx");
  ooc::PagedArray<std::uint32_t, Device> a_out(arena, r.out.data(), r.out.size(), s.out_slots, s.small_page, "out");
  ooc::RoundDriver<Device> driver(arena, config);
  r.stats = drive_gather(device, driver, s.threads, a_idx, a_src, a_out, prefetch_far);
  r.peak = arena.peak();
  CHECK(arena.peak() <= arena.capacity());
  return r;
}

std::vector<std::uint32_t> gather_oracle(const GatherSetup& s) {
  auto src = make_src(s.src_size);
  auto idx = make_idx(s);
  std::vector<std::uint32_t> out(s.threads);
  for (std::uint64_t i = 0; i < s.threads; ++i) out[i] = 3 * src[idx[i]] + 1;
  return out;
}

GatherSetup everything_resident(GatherSetup s) {
  s.src_slots = (s.src_size + s.src_page - 1) / s.src_page;
  s.idx_slots = s.out_slots = (s.threads + s.small_page - 1) / s.small_page;
  s.capacity = 16u << 20;
  return s;
}

}  // namespace

TEST_CASE("paged gather over an array 100x the arena equals the in-core result") {
  auto device = ooc_test::make_device();
  GatherSetup small;
  REQUIRE(small.capacity * 100 <= small.src_size * sizeof(std::uint32_t));
  const auto oracle = gather_oracle(small);
  for (auto policy : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
    for (bool sequential : {false, true}) {
      CAPTURE(int(policy));
      CAPTURE(sequential);
      GatherSetup s = small;
      s.sequential = sequential;
      ooc::PagingConfig config;
      config.eviction = policy;
      auto paged = run_gather(s, config, device);
      auto full = run_gather(everything_resident(s), config, device);
      CHECK(paged.out == gather_oracle(s));  // every element written back
      CHECK(full.out == paged.out);
      CHECK(paged.stats.rounds > full.stats.rounds);
      CHECK(paged.stats.pages_written_back >= 4);  // out has 4 pages, each written at least once
      CHECK(full.stats.pages_written_back == 4);
      CHECK(paged.peak <= s.capacity);
    }
  }
  CHECK(run_gather(small, {}, device).out == oracle);
}

TEST_CASE("a prefetch hint requests no page and changes nothing") {
  auto device = ooc_test::make_device();
  for (bool resident : {false, true}) {
    CAPTURE(resident);
    const GatherSetup s = resident ? everything_resident(GatherSetup{}) : GatherSetup{};
    const GatherResult plain = run_gather(s, {}, device);
    const GatherResult hinted = run_gather(s, {}, device, true);
    CHECK(hinted.out == gather_oracle(s));
    CHECK(hinted.stats.rounds == plain.stats.rounds);
    CHECK(hinted.stats.pages_uploaded == plain.stats.pages_uploaded);
    CHECK(hinted.stats.pages_written_back == plain.stats.pages_written_back);
  }
}

TEST_CASE("eviction policies: identical results, different traffic") {
  auto device = ooc_test::make_device();
  GatherSetup s;
  s.src_slots = 8;
  s.idx_slots = 2;
  s.out_slots = 2;
  s.capacity = 1u << 20;
  ooc::PagingConfig paper, lru;
  lru.eviction = ooc::EvictionPolicy::lru;
  auto a = run_gather(s, paper, device);
  auto b = run_gather(s, lru, device);
  CHECK(a.out == gather_oracle(s));
  CHECK(b.out == a.out);
  CHECK(a.stats.traffic != b.stats.traffic);
  CHECK(a.stats.pages_uploaded != b.stats.pages_uploaded);
}

TEST_CASE("results and paging are identical on every device mode and request order") {
  GatherSetup s;
  s.src_slots = 3;
  s.idx_slots = 2;
  s.out_slots = 1;
  s.capacity = 1u << 20;
  const auto oracle = gather_oracle(s);
  for (auto policy : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
    ooc::PagingConfig config;
    config.eviction = policy;
    ooc::PagingStats reference{};
    bool first = true;
    for (const auto& options : ooc_test::equivalent_device_options()) {
      Device device(options);
      auto r = run_gather(s, config, device);
      CHECK(r.out == oracle);
      if (first) reference = r.stats, first = false;
      // Which pages are served depends only on the requests, never on thread order.
      CHECK(r.stats.rounds == reference.rounds);
      CHECK(r.stats.traffic == reference.traffic);
    }
    auto device = ooc_test::make_device();
    for (std::uint64_t seed : {1ull, 2ull, 3ull}) {
      ooc::PagingConfig shuffled = config;
      shuffled.shuffle_requests = true;
      shuffled.shuffle_seed = seed;
      CHECK(run_gather(s, shuffled, device).out == oracle);
    }
  }
}

TEST_CASE("paged scatter writes back every modified element and keeps the others") {
  auto device = ooc_test::make_device();
  const std::uint64_t n = 300, dst_size = 1u << 16;
  std::vector<std::uint32_t> perm(n);
  std::mt19937 rng(5);
  std::vector<std::uint32_t> all(dst_size);
  for (std::uint32_t i = 0; i < dst_size; ++i) all[i] = i;
  std::shuffle(all.begin(), all.end(), rng);
  for (std::uint64_t i = 0; i < n; ++i) perm[i] = all[i];
  perm[0] = std::uint32_t(dst_size - 1);  // the last element of the last page
  std::vector<std::uint32_t> expected(dst_size);
  for (std::uint32_t i = 0; i < dst_size; ++i) expected[i] = i ^ 0x55u;
  for (std::uint64_t i = 0; i < n; ++i) expected[perm[i]] = std::uint32_t(i) * 2654435761u + 7;
  for (auto policy : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
    for (std::uint64_t slots : {1ull, 5ull, 1000ull}) {
      CAPTURE(slots);
      std::vector<std::uint32_t> dst(dst_size);
      for (std::uint32_t i = 0; i < dst_size; ++i) dst[i] = i ^ 0x55u;
      Arena arena(device, 1u << 20);
      ooc::PagedArray<std::uint32_t, Device> a_perm(arena, perm.data(), n, 2, 128, "perm");
      ooc::PagedArray<std::uint32_t, Device> a_dst(arena, dst.data(), dst_size, slots, 256, "dst");
      ooc::PagingConfig config;
      config.eviction = policy;
      ooc::RoundDriver<Device> driver(arena, config);
      auto stats = driver.run(
          "scatter", n,
          [&](const ooc::PagingRound& round) {
            device.launch(round.label, ooc::blocks_for(n, PagedScatter::block_threads),
                          PagedScatter{a_perm.view(), a_dst.view(), round.status.data, n});
          },
          a_perm, a_dst);
      CHECK(dst == expected);
      CHECK(perm[0] == dst_size - 1);  // read-only pages are never written back
      CHECK(stats.pages_written_back >= 1);
    }
  }
}

namespace {
/// Thread i writes a[i] = 7 i + 1; nothing else.
struct PagedFill {
  static constexpr std::uint32_t block_threads = 128;
  ooc::PagedView<std::uint32_t> a;
  std::uint32_t* status;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n || status[i] == 0) return;
      if (!a.write(block, i, std::uint32_t(i), std::uint32_t(7 * i + 1))) return;
      status[i] = 0;
    });
  }
};
}  // namespace

TEST_CASE("traffic counters equal the bytes computed by hand") {
  auto device = ooc_test::make_device();
  const std::uint64_t n = 1000, page = 64, pages = 16;  // the last page holds 40 elements
  const std::uint64_t data_bytes = n * 4, table_bytes = pages * 4, counter_bytes = 8;
  for (auto policy : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
    std::vector<std::uint32_t> a(n, 0);
    Arena arena(device, 1u << 16);
    ooc::PagedArray<std::uint32_t, Device> pa(arena, a.data(), n, pages, std::uint32_t(page), "a");
    ooc::PagingConfig config;
    config.eviction = policy;
    ooc::RoundDriver<Device> driver(arena, config);
    const auto before = arena.traffic().total();
    auto stats = driver.run(
        "fill", n,
        [&](const ooc::PagingRound& round) {
          device.launch(round.label, ooc::blocks_for(n, PagedFill::block_threads),
                        PagedFill{pa.view(), round.status.data, n});
        },
        pa);
    for (std::uint64_t i = 0; i < n; ++i) REQUIRE(a[i] == 7 * i + 1);
    // Round 0: every page requested and uploaded. Round 1: every thread writes and
    // completes; every page is written back.
    CHECK(stats.rounds == 2);
    CHECK(stats.focus_rounds == 0);
    CHECK(stats.pages_uploaded == pages);
    CHECK(stats.pages_written_back == pages);
    // Up: the table at the start, 16 pages, the table before round 1.
    CHECK(stats.traffic.to_device.bytes == table_bytes + data_bytes + table_bytes);
    CHECK(stats.traffic.to_device.transfers == 1 + pages + 1);
    // Down: after each round the counter and the table; after round 1 the 16 pages.
    CHECK(stats.traffic.to_host.bytes == 2 * (counter_bytes + table_bytes) + data_bytes);
    CHECK(stats.traffic.to_host.transfers == 2 * 2 + pages);
    CHECK((arena.traffic().total() - before) == stats.traffic);
    CHECK(arena.traffic().label("fill.a.write_back").to_host.bytes == data_bytes);
    CHECK(arena.traffic().label("fill.a.page_in").to_device.transfers == pages);
  }
}

namespace {
/// Each thread reads every element listed for it (no early exit, so all its missing pages
/// are requested at once when `all_at_once`), then writes their sum to out[thread].
struct PagedSum {
  static constexpr std::uint32_t block_threads = 32;
  ooc::PagedView<std::uint32_t> src;
  ooc::PagedView<std::uint32_t> out;
  const std::uint32_t* wants;  // wants[thread * k + j]: element j of the thread (host memory stands in)
  std::uint32_t k;
  bool all_at_once;
  std::uint32_t* status;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n || status[i] == 0) return;
      std::uint32_t sum = 0;
      bool have_all = true;
      for (std::uint32_t j = 0; j < k; ++j) {
        std::uint32_t v = 0;
        if (src.read(block, wants[i * k + j], std::uint32_t(i), v)) {
          sum += v;
        } else {
          have_all = false;
          if (!all_at_once) return;
        }
      }
      if (!have_all) return;
      if (!out.write(block, i, std::uint32_t(i), sum)) return;
      status[i] = 0;
    });
  }
};

struct SumRun {
  std::vector<std::uint32_t> out;
  ooc::PagingStats stats;
};

SumRun run_sum(const std::vector<std::uint32_t>& wants, std::uint32_t k, std::uint64_t threads, std::uint64_t slots,
               bool all_at_once, ooc::PagingConfig config = {}, std::uint64_t src_pages = 4) {
  // A broken progress guarantee shows as the round cap, fast, instead of a long loop.
  config.max_rounds = 2000;
  auto device = ooc_test::make_device();
  const std::uint32_t page = 4;
  std::vector<std::uint32_t> src(src_pages * page);
  for (std::size_t i = 0; i < src.size(); ++i) src[i] = std::uint32_t(100 + i);
  SumRun r;
  r.out.assign(threads, 0);
  Arena arena(device, 1u << 16);
  ooc::PagedArray<std::uint32_t, Device> a_src(arena, src.data(), src.size(), slots, page, "src");
  ooc::PagedArray<std::uint32_t, Device> a_out(arena, r.out.data(), threads, 1, 4, "out");
  ooc::RoundDriver<Device> driver(arena, config);
  r.stats = driver.run(
      "sum", threads,
      [&](const ooc::PagingRound& round) {
        device.launch(round.label, ooc::blocks_for(threads, PagedSum::block_threads),
                      PagedSum{a_src.view(), a_out.view(), wants.data(), k, all_at_once, round.status.data, threads});
      },
      a_src, a_out);
  return r;
}
}  // namespace

TEST_CASE("progress: the livelock case completes through focus rounds") {
  // Pages of 4 elements; thread 0 needs pages {0, 2}, thread 1 pages {1, 3}; 2 slots.
  const std::vector<std::uint32_t> wants = {1, 9, 5, 13};
  for (auto policy : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
    for (bool all_at_once : {true, false}) {
      ooc::PagingConfig config;
      config.eviction = policy;
      auto r = run_sum(wants, 2, 2, 2, all_at_once, config);
      CHECK(r.out == std::vector<std::uint32_t>{101 + 109, 105 + 113});
    }
  }
  ooc::PagingConfig paper;
  auto r = run_sum(wants, 2, 2, 2, true, paper);
  CHECK(r.stats.focus_rounds >= 1);
  // Without focus rounds the paper's policy evicts the other thread's pages forever.
  ooc::PagingConfig no_focus;
  no_focus.focus_rounds = false;
  CHECK_THROWS_WITH_AS(run_sum(wants, 2, 2, 2, true, no_focus), doctest::Contains("max_rounds"), ooc::PagingError);
  // Many threads over many pages with few slots, each needing 3 pages.
  std::vector<std::uint32_t> many;
  const std::uint64_t threads = 40;
  std::mt19937 rng(3);
  std::vector<std::uint32_t> expected(threads);
  for (std::uint64_t t = 0; t < threads; ++t) {
    std::uint32_t sum = 0;
    for (int j = 0; j < 3; ++j) {
      const std::uint32_t e = rng() % 64;
      many.push_back(e);
      sum += 100 + e;
    }
    expected[t] = sum;
  }
  for (auto policy : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
    for (bool shuffle : {false, true}) {
      ooc::PagingConfig config;
      config.eviction = policy;
      config.shuffle_requests = shuffle;
      CHECK(run_sum(many, 3, threads, 3, true, config, 16).out == expected);
      CHECK(run_sum(many, 3, threads, 3, false, config, 16).out == expected);
    }
  }
}

TEST_CASE("requests are served in ascending page order into the slots of the previous round (paper)") {
  auto device = ooc_test::make_device();
  std::vector<std::uint32_t> src(16, 1), out(2, 0);
  const std::vector<std::uint32_t> wants = {1, 9, 5, 13};  // pages {0, 2} and {1, 3}
  Arena arena(device, 1u << 16);
  ooc::PagedArray<std::uint32_t, Device> a_src(arena, src.data(), src.size(), 2, 4, "src");
  ooc::PagedArray<std::uint32_t, Device> a_out(arena, out.data(), 2, 1, 4, "out");
  ooc::PagingConfig config;
  config.focus_rounds = false;
  config.max_rounds = 5;
  ooc::RoundDriver<Device> driver(arena, config);
  std::vector<std::vector<std::int64_t>> seen;
  CHECK_THROWS_AS(driver.run(
                      "order", 2,
                      [&](const ooc::PagingRound& round) {
                        seen.push_back(a_src.table().slot_pages());
                        device.launch(round.label, 1,
                                      PagedSum{a_src.view(), a_out.view(), wants.data(), 2, true, round.status.data, 2});
                      },
                      a_src, a_out),
                  ooc::PagingError);
  using V = std::vector<std::int64_t>;
  CHECK(seen == std::vector<V>{V{-1, -1}, V{0, 1}, V{2, 3}, V{0, 1}, V{2, 3}});
}

TEST_CASE("progress: a thread needing more pages than slots is an error with the numbers") {
  // Thread 0 needs pages {0, 1, 2}; the array has 2 slots.
  const std::vector<std::uint32_t> wants = {0, 4, 8};
  for (auto policy : {ooc::EvictionPolicy::paper, ooc::EvictionPolicy::lru}) {
    for (bool all_at_once : {true, false}) {
      ooc::PagingConfig config;
      config.eviction = policy;
      try {
        run_sum(wants, 3, 1, 2, all_at_once, config);
        FAIL("no error");
      } catch (const ooc::PagingError& e) {
        const std::string m = e.what();
        CAPTURE(m);
        CHECK(m.find("thread 0 needs at least 3 pages of array 'src'") != std::string::npos);
        CHECK(m.find("only 2 slots") != std::string::npos);
      }
    }
  }
}

namespace {
/// A broken kernel: thread 0 never clears its flag and touches no page.
struct NeverDone {
  static constexpr std::uint32_t block_threads = 32;
  ooc::PagedView<std::uint32_t> a;
  std::uint32_t* status;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n || status[i] == 0 || i == 0) return;
      std::uint32_t v;
      if (a.read(block, i, std::uint32_t(i), v)) status[i] = 0;
    });
  }
};
}  // namespace

TEST_CASE("progress: broken kernels and the round cap stop with errors, never hang") {
  auto device = ooc_test::make_device();
  std::vector<std::uint32_t> data(100, 1);
  Arena arena(device, 1u << 16);
  ooc::PagedArray<std::uint32_t, Device> pa(arena, data.data(), data.size(), 2, 8, "a");
  auto launch = [&](const ooc::PagingRound& round) {
    device.launch(round.label, 4, NeverDone{pa.view(), round.status.data, data.size()});
  };
  {
    ooc::RoundDriver<Device> driver(arena);
    CHECK_THROWS_WITH_AS(driver.run("broken", data.size(), launch, pa), doctest::Contains("never clears"),
                         ooc::PagingError);
  }
  ooc::PagingConfig capped;
  capped.max_rounds = 3;
  ooc::RoundDriver<Device> driver(arena, capped);
  CHECK_THROWS_WITH_AS(driver.run("capped", data.size(), launch, pa), doctest::Contains("max_rounds"),
                       ooc::PagingError);
  CHECK(arena.used() == ooc::PagedArray<std::uint32_t, Device>::arena_bytes(data.size(), 8, 2));  // run freed its buffers
  // No threads: nothing runs.
  CHECK(driver.run("none", 0, launch, pa).rounds == 0);
}

TEST_CASE("multiple arrays divide the arena by weights") {
  auto shares = ooc::split_budget(1u << 20, {1.0, 2.0, 1.0});
  CHECK(shares.size() == 3);
  CHECK(shares[0] == (1u << 18));
  CHECK(shares[1] == (1u << 19));
  CHECK(shares[0] + shares[1] + shares[2] <= (1u << 20));
  CHECK_THROWS(ooc::split_budget(100, {0.0, 0.0}));
  CHECK_THROWS(ooc::split_budget(100, {-1.0, 2.0}));
  using PA = ooc::PagedArray<std::uint32_t, Device>;
  const std::uint64_t size = 1u << 18;
  const std::uint64_t slots = PA::slots_for_budget(shares[1], size, 1024);
  CHECK(slots > 0);
  CHECK(PA::arena_bytes(size, 1024, slots) <= shares[1]);
  CHECK(PA::arena_bytes(size, 1024, slots + 1) > shares[1]);
  CHECK(PA::slots_for_budget(100, size, 1024) == 0);
  CHECK(PA::slots_for_budget(1u << 30, size, 1024) == 256);  // never more slots than pages
  // The gather with its three arrays sized from one budget gives the oracle's result.
  auto device = ooc_test::make_device();
  GatherSetup s;
  s.capacity = 64 * 1024;
  const std::uint64_t budget = s.capacity - ooc::RoundDriver<Device>::arena_bytes(s.threads);
  auto split = ooc::split_budget(budget, {4.0, 1.0, 1.0});
  s.src_slots = PA::slots_for_budget(split[0], s.src_size, s.src_page);
  s.idx_slots = PA::slots_for_budget(split[1], s.threads, s.small_page);
  s.out_slots = PA::slots_for_budget(split[2], s.threads, s.small_page);
  CHECK(run_gather(s, {}, device).out == gather_oracle(s));
  // Bad parameters are errors.
  std::vector<std::uint32_t> host(10);
  Arena arena(device, 1u << 16);
  CHECK_THROWS_AS(PA(arena, host.data(), host.size(), 1, 3, "x"), std::invalid_argument);
  CHECK_THROWS_AS(PA(arena, host.data(), host.size(), 0, 4, "x"), std::invalid_argument);
  CHECK_THROWS_AS(PA(arena, host.data(), host.size(), 1u << 20, 1u << 30, "big"), ooc::ArenaOverflow);
  CHECK(arena.used() == 0);
}

TEST_CASE("keep_resident: a second run over the same pages uploads none, a run over new pages only those") {
  auto device = ooc_test::make_device();
  GatherSetup s;
  s.threads = 64;
  const auto src = make_src(s.src_size);
  std::vector<std::uint32_t> idx(s.threads), out(s.threads);
  auto fill_idx = [&](std::uint32_t first_page) {
    for (std::uint64_t i = 0; i < s.threads; ++i) idx[i] = std::uint32_t((first_page + i % 4) * s.src_page + i);
  };
  Arena arena(device, 1u << 20);
  auto host_src = src;
  ooc::PagedArray<std::uint32_t, Device> a_src(arena, host_src.data(), host_src.size(), 8, s.src_page, "src");
  a_src.keep_resident(true);
  ooc::PagingConfig config;
  config.eviction = ooc::EvictionPolicy::lru;
  ooc::RoundDriver<Device> driver(arena, config);
  auto run = [&]() {
    ooc::PagedArray<std::uint32_t, Device> a_idx(arena, idx.data(), idx.size(), 1, s.small_page, "idx");
    ooc::PagedArray<std::uint32_t, Device> a_out(arena, out.data(), out.size(), 1, s.small_page, "out");
    const ooc::PagingStats st = drive_gather(device, driver, s.threads, a_idx, a_src, a_out);
    for (std::uint64_t i = 0; i < s.threads; ++i) CHECK(out[i] == 3 * src[idx[i]] + 1);
    return st;
  };
  fill_idx(10);
  const std::uint64_t first = run().pages_uploaded;
  const std::uint64_t again = run().pages_uploaded;  // same src pages: only idx and out come up
  fill_idx(12);                                      // pages 12..15: 12 and 13 still resident
  const std::uint64_t shifted = run().pages_uploaded;
  CHECK(first == 4 + 2 * (s.threads / s.small_page));
  CHECK(again == 2 * (s.threads / s.small_page));
  CHECK(shifted == 2 + 2 * (s.threads / s.small_page));
  // Without it, every run starts empty.
  a_src.keep_resident(false);
  CHECK(run().pages_uploaded == 4 + 2 * (s.threads / s.small_page));
}

TEST_CASE("keep_resident: a pool that holds every page starts its first run with all of them, in one copy") {
  auto device = ooc_test::make_device();
  GatherSetup s;
  s.threads = 64;
  const auto src = make_src(s.src_size);
  std::vector<std::uint32_t> idx(s.threads), out(s.threads);
  for (std::uint64_t i = 0; i < s.threads; ++i) idx[i] = std::uint32_t((i * 7919) % s.src_size);
  const std::uint64_t src_pages = s.src_size / s.src_page;
  std::vector<bool> touched(src_pages, false);
  for (std::uint32_t i : idx) touched[i / s.src_page] = true;
  const std::uint64_t touched_pages = std::uint64_t(std::count(touched.begin(), touched.end(), true));
  REQUIRE(touched_pages < src_pages);
  auto host_src = src;
  for (bool whole : {true, false}) {
    CAPTURE(whole);
    Arena arena(device, 4u << 20);
    const std::uint64_t slots = whole ? src_pages : src_pages - 1;
    ooc::PagedArray<std::uint32_t, Device> a_src(arena, host_src.data(), host_src.size(), slots, s.src_page, "src");
    a_src.keep_resident(true);
    ooc::PagingConfig config;
    config.eviction = ooc::EvictionPolicy::lru;
    ooc::RoundDriver<Device> driver(arena, config);
    ooc::PagedArray<std::uint32_t, Device> a_idx(arena, idx.data(), idx.size(), 1, s.threads, "idx");
    ooc::PagedArray<std::uint32_t, Device> a_out(arena, out.data(), out.size(), 1, s.threads, "out");
    a_idx.keep_resident(true);  // one page in one slot: whole, so it starts in-core too
    auto run = [&]() {
      std::fill(out.begin(), out.end(), 0u);
      const ooc::PagingStats st = drive_gather(device, driver, s.threads, a_idx, a_src, a_out);
      bool same = true;
      for (std::uint64_t i = 0; i < s.threads; ++i) same = same && out[i] == 3 * src[idx[i]] + 1;
      CHECK(same);
      return st;
    };
    const ooc::PagingStats first = run();
    const ooc::TrafficCounts src_in = arena.traffic().label("gather.src.page_in");
    if (whole) {
      // Every src page and the idx page came before the first launch, src in one copy;
      // only out was asked for.
      CHECK(first.rounds == 2);
      CHECK(first.pages_uploaded == src_pages + 1 + 1);
      CHECK(src_in.to_device.transfers == 1);
      CHECK(src_in.to_device.bytes == 4 * s.src_size);
      CHECK(a_src.resident_pages() == src_pages);
    } else {
      // A pool short of one page starts empty: the first launch asks for the touched src
      // pages, the second for out's page, the third completes.
      CHECK(first.rounds == 3);
      CHECK(first.pages_uploaded == touched_pages + 1 + 1);
      CHECK(src_in.to_device.transfers == touched_pages);
      CHECK(a_src.resident_pages() == touched_pages);
    }
    const ooc::PagingStats again = run();  // kept: only out comes up again
    CHECK(again.pages_uploaded == 1);
  }
}
