// The out-of-core sort (§5.1) against std::stable_sort on the same pairs, for arenas from
// the least that works up to everything, and its traffic against the algorithm's bound.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstdint>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <ooc/memory.hpp>
#include <ooc/sort.hpp>

#include "backends.hpp"

namespace {

using Device = ooc::CpuSimtDevice;

enum class Pattern { random64, morton60, all_equal, sorted, reversed, few_distinct, max_keys };

std::vector<std::uint64_t> make_keys(Pattern pattern, std::uint64_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<std::uint64_t> keys(n);
  for (std::uint64_t i = 0; i < n; ++i) {
    switch (pattern) {
      case Pattern::random64: keys[i] = rng(); break;
      case Pattern::morton60: keys[i] = rng() >> 4; break;
      case Pattern::all_equal: keys[i] = 0x0123456789ABCDEFull; break;
      case Pattern::sorted: keys[i] = i * 3; break;
      case Pattern::reversed: keys[i] = (n - i) * 3; break;
      case Pattern::few_distinct: keys[i] = rng() % 5; break;
      case Pattern::max_keys: keys[i] = ~0ull - (rng() % 3); break;
    }
  }
  return keys;
}

struct Result {
  ooc::OutOfCoreSortStats stats;
  std::vector<std::uint64_t> keys;
  std::vector<std::uint32_t> values;
};

Result run_sort(const std::vector<std::uint64_t>& input, std::uint64_t capacity, ooc::OutOfCoreSortConfig config,
                ooc::CpuSimtOptions options) {
  Device device(options);
  ooc::DeviceArena<Device> arena(device, capacity);
  Result r;
  r.keys = input;
  r.values.resize(input.size());
  // Values that are the positions are not read: poison them so that a read shows.
  if (config.values_are_positions)
    std::fill(r.values.begin(), r.values.end(), 0xDEADBEEFu);
  else
    std::iota(r.values.begin(), r.values.end(), 0u);
  std::vector<std::uint64_t> scratch_keys(input.size());
  std::vector<std::uint32_t> scratch_values(input.size());
  r.stats = ooc::out_of_core_sort(arena, r.keys.data(), r.values.data(), input.size(), scratch_keys.data(),
                                  scratch_values.data(), config);
  CHECK(arena.peak() <= arena.capacity());
  CHECK(arena.used() == 0);
  CHECK(r.stats.traffic == arena.traffic().total());
  // Counted traffic: every copy the device made, the primitives' read-backs included, is
  // in the arena's counts.
  const ooc::DeviceCopyCounts& raw = device.copy_counts();
  const ooc::TrafficCounts counted = arena.traffic().total();
  CHECK(raw.to_device_bytes == counted.to_device.bytes);
  CHECK(raw.to_device_transfers == counted.to_device.transfers);
  CHECK(raw.to_host_bytes == counted.to_host.bytes);
  CHECK(raw.to_host_transfers == counted.to_host.transfers);
  return r;
}

void check_against_stable_sort(const std::vector<std::uint64_t>& input, const Result& r) {
  std::vector<std::uint32_t> order(input.size());
  std::iota(order.begin(), order.end(), 0u);
  std::stable_sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) { return input[a] < input[b]; });
  std::vector<std::uint64_t> expected_keys(input.size());
  for (std::size_t i = 0; i < order.size(); ++i) expected_keys[i] = input[order[i]];
  REQUIRE(r.keys == expected_keys);
  REQUIRE(r.values == order);  // stability: equal keys keep their input order
}

/// Pair bytes the sort must upload: every pair once for its bucket, then once at each
/// level where its run has a partner.
std::uint64_t expected_pair_uploads(std::uint64_t n, std::uint64_t bucket) {
  std::uint64_t pairs = n;
  for (std::uint64_t width = bucket; width < n; width *= 2)
    for (std::uint64_t first = 0; first < n; first += 2 * width)
      if (first + width < n) pairs += std::min(2 * width, n - first);
  return pairs;
}

void check_traffic(const Result& r, std::uint64_t n) {
  const std::uint64_t pair_bytes = sizeof(std::uint64_t) + sizeof(std::uint32_t);
  if (r.stats.resident) {
    // The runs stayed in the arena: every pair went up once and came back once (the host
    // also reads the radix sort's skip flags).
    CHECK(r.stats.traffic.to_device.bytes == n * pair_bytes);
    CHECK(r.stats.traffic.to_host.bytes >= n * pair_bytes);
    CHECK(r.stats.traffic.to_host.bytes < n * pair_bytes + 4096);
    return;
  }
  // Every pair crosses each way exactly as often as the bucket and merge steps need: the
  // samples and the sub-arrays of the rank searches are never uploaded again.
  CHECK(r.stats.traffic.to_device.bytes == expected_pair_uploads(n, r.stats.bucket_pairs) * pair_bytes);
  CHECK(r.stats.traffic.to_device.bytes <= (1 + r.stats.merge_levels) * n * pair_bytes);
  CHECK(r.stats.traffic.to_host.bytes >= expected_pair_uploads(n, r.stats.bucket_pairs) * pair_bytes);
}

}  // namespace

TEST_CASE("out-of-core sort equals std::stable_sort for every pattern, size and arena") {
  const ooc::CpuSimtOptions options = ooc_test::make_device().options();
  for (Pattern pattern : {Pattern::random64, Pattern::morton60, Pattern::all_equal, Pattern::sorted,
                          Pattern::reversed, Pattern::few_distinct, Pattern::max_keys}) {
    for (std::uint64_t n : {0ull, 1ull, 2ull, 1001ull, 30011ull, 100003ull}) {
      // The largest size with the patterns whose merges differ most: random and few distinct.
      if (n > 50000 && pattern != Pattern::random64 && pattern != Pattern::few_distinct) continue;
      const auto input = make_keys(pattern, n, n * 7 + std::uint64_t(pattern));
      ooc::OutOfCoreSortConfig config;
      config.sample_stride = 512;
      const std::uint64_t data_bytes = n * 12;
      const std::uint64_t least = ooc::out_of_core_sort_min_arena_bytes<Device, std::uint64_t, std::uint32_t>(n, config);
      for (std::uint64_t capacity : {least, data_bytes / 4 + least, 4 * data_bytes + (1u << 20)}) {
        CAPTURE(int(pattern));
        CAPTURE(n);
        CAPTURE(capacity);
        Result r = run_sort(input, capacity, config, options);
        check_against_stable_sort(input, r);
        check_traffic(r, n);
      }
    }
  }
}

TEST_CASE("out-of-core sort: small arenas take the sampled merge, large ones the in-core merge") {
  const auto input = make_keys(Pattern::few_distinct, 200000, 3);
  ooc::OutOfCoreSortConfig config;
  config.sample_stride = 1024;
  const ooc::CpuSimtOptions options = ooc_test::make_device().options();
  Result small = run_sort(input, 600 * 1024, config, options);
  check_against_stable_sort(input, small);
  CHECK(small.stats.buckets > 4);
  CHECK(small.stats.sampled_merges > 0);
  CHECK(small.stats.sampled_rounds > small.stats.sampled_merges);
  Result big = run_sort(input, 64u << 20, config, options);
  check_against_stable_sort(input, big);
  CHECK(big.stats.buckets == 1);
  CHECK(big.stats.merge_levels == 0);
  CHECK_FALSE(big.stats.resident);  // one bucket: nothing to keep between levels
  config.bucket_pairs = 30000;  // not a multiple of the stride: rounded down to one
  // 3 MB: the first level's runs merge in-core (uploaded), the larger ones sampled; the
  // arena cannot keep the 2.4 MB of pairs twice.
  Result middle = run_sort(input, 3u << 20, config, options);
  check_against_stable_sort(input, middle);
  check_traffic(middle, input.size());
  CHECK_FALSE(middle.stats.resident);
  CHECK(middle.stats.in_core_merges > 0);
  CHECK(middle.stats.sampled_merges > 0);
  // 64 MB hold the pairs twice: the runs stay in the arena between levels.
  Result fits = run_sort(input, 64u << 20, config, options);
  check_against_stable_sort(input, fits);
  check_traffic(fits, input.size());
  CHECK(fits.stats.resident);
  CHECK(fits.stats.bucket_pairs % fits.stats.sample_stride == 0);
  CHECK(fits.stats.buckets > 4);
  CHECK(fits.stats.in_core_merges > 0);
  CHECK(fits.stats.sampled_merges == 0);
}

TEST_CASE("out-of-core sort with the runs resident equals std::stable_sort, bit-identical on every device") {
  // Small buckets, so that the levels merge runs of every width, an odd run out included.
  ooc::OutOfCoreSortConfig config;
  config.sample_stride = 256;
  config.bucket_pairs = 1000;
  for (Pattern pattern : {Pattern::random64, Pattern::few_distinct, Pattern::reversed, Pattern::max_keys}) {
    for (std::uint64_t n : {1001ull, 7000ull, 40961ull}) {
      CAPTURE(int(pattern));
      CAPTURE(n);
      const auto input = make_keys(pattern, n, n + std::uint64_t(pattern));
      const std::uint64_t capacity = 4 * n * 12 + (1u << 20);
      Result reference = run_sort(input, capacity, config, ooc_test::make_device().options());
      check_against_stable_sort(input, reference);
      check_traffic(reference, n);
      CHECK(reference.stats.resident);
      CHECK(reference.stats.buckets > 1);
      if (n != 40961) continue;  // the device sweep on the largest size only
      for (const auto& options : ooc_test::equivalent_device_options()) {
        Result r = run_sort(input, capacity, config, options);
        CHECK(r.keys == reference.keys);
        CHECK(r.values == reference.values);
      }
    }
  }
}

TEST_CASE("out-of-core sort: values that are the positions are numbered on the device, not uploaded") {
  const ooc::CpuSimtOptions options = ooc_test::make_device().options();
  enum class Path { sampled, in_core_merges, resident, one_bucket };
  struct Case {
    std::uint64_t n, capacity, bucket;
    Path path;
  };
  const std::uint64_t n = 100003;
  ooc::OutOfCoreSortConfig base;
  base.sample_stride = 512;
  const std::uint64_t least = ooc::out_of_core_sort_min_arena_bytes<Device, std::uint64_t, std::uint32_t>(n, base);
  for (const Case& c : {Case{n, least, 0, Path::sampled}, Case{n, std::uint64_t(5) << 19, 30000, Path::in_core_merges},
                        Case{n, std::uint64_t(64) << 20, 30000, Path::resident},
                        Case{n, std::uint64_t(64) << 20, 0, Path::one_bucket},
                        Case{1, std::uint64_t(1) << 20, 0, Path::one_bucket}}) {
    CAPTURE(c.n);
    CAPTURE(c.capacity);
    const auto input = make_keys(Pattern::few_distinct, c.n, 5);
    ooc::OutOfCoreSortConfig config = base;
    if (c.bucket != 0) config.bucket_pairs = c.bucket;
    const Result uploaded = run_sort(input, c.capacity, config, options);
    config.values_are_positions = true;
    const Result numbered = run_sort(input, c.capacity, config, options);
    check_against_stable_sort(input, numbered);
    // Each case takes the path it is named for.
    const ooc::OutOfCoreSortStats& st = numbered.stats;
    switch (c.path) {
      case Path::sampled: CHECK(st.sampled_merges > 0); break;
      case Path::in_core_merges: CHECK((!st.resident && st.in_core_merges > 0 && st.sampled_merges == 0)); break;
      case Path::resident: CHECK(st.resident); break;
      case Path::one_bucket: CHECK(st.buckets == 1); break;
    }
    CHECK(st.buckets == uploaded.stats.buckets);
    CHECK(st.resident == uploaded.stats.resident);
    // Exactly the buckets' values fewer bytes up, in as many fewer copies; the same down.
    CHECK(st.traffic.to_device.bytes == uploaded.stats.traffic.to_device.bytes - 4 * c.n);
    CHECK(st.traffic.to_device.transfers == uploaded.stats.traffic.to_device.transfers - uploaded.stats.buckets);
    CHECK(st.traffic.to_host == uploaded.stats.traffic.to_host);
    // Buckets sorted where they lie (the device maps host memory: every bucket, when they
    // go back to the caller's arrays, an even number of levels) or in the arena's buffers:
    // the same pairs and the same traffic.
    ooc::CpuSimtOptions buffers = options;
    buffers.host_access = false;
    for (const Result* mapped : {&uploaded, &numbered}) {
      const ooc::OutOfCoreSortStats& ms = mapped->stats;
      CHECK(ms.in_place_buckets == (!ms.resident && ms.merge_levels % 2 == 0 ? ms.buckets : 0));
      config.values_are_positions = mapped == &numbered;
      const Result r = run_sort(input, c.capacity, config, buffers);
      CHECK(r.keys == mapped->keys);
      CHECK(r.values == mapped->values);
      CHECK(r.stats.traffic == ms.traffic);
      CHECK(r.stats.in_place_buckets == 0);
    }
    if (c.path == Path::one_bucket || c.path == Path::in_core_merges) CHECK(st.in_place_buckets == st.buckets);
  }
  // Positions that do not fit the values, and values that are no integers, are refused.
  auto device = ooc_test::make_device();
  ooc::DeviceArena<Device> arena(device, std::uint64_t(16) << 20);
  ooc::OutOfCoreSortConfig config;
  config.values_are_positions = true;
  std::vector<std::uint64_t> keys(65537), scratch_keys(65537);
  std::vector<std::uint16_t> narrow(65537), scratch_narrow(65537);
  CHECK_THROWS_AS(ooc::out_of_core_sort(arena, keys.data(), narrow.data(), 65537, scratch_keys.data(),
                                        scratch_narrow.data(), config),
                  std::invalid_argument);
  std::vector<float> reals(16), scratch_reals(16);
  CHECK_THROWS_AS(ooc::out_of_core_sort(arena, keys.data(), reals.data(), 16, scratch_keys.data(),
                                        scratch_reals.data(), config),
                  std::invalid_argument);
  CHECK(arena.used() == 0);
}

TEST_CASE("out-of-core sort: bit-identical on every device, a too-small arena names the minimum") {
  const auto input = make_keys(Pattern::morton60, 50000, 11);
  ooc::OutOfCoreSortConfig config;
  config.sample_stride = 256;
  const std::uint64_t least = ooc::out_of_core_sort_min_arena_bytes<Device, std::uint64_t, std::uint32_t>(50000, config);
  Result reference = run_sort(input, least, config, ooc_test::make_device().options());
  for (const auto& options : ooc_test::equivalent_device_options()) {
    Result r = run_sort(input, least + 4096, config, options);
    CHECK(r.keys == reference.keys);
    CHECK(r.values == reference.values);
  }
  Device device = ooc_test::make_device();
  ooc::DeviceArena<Device> arena(device, least - 1);
  std::vector<std::uint64_t> keys = input, scratch(input.size());
  std::vector<std::uint32_t> values(input.size()), scratch_values(input.size());
  try {
    ooc::out_of_core_sort(arena, keys.data(), values.data(), keys.size(), scratch.data(), scratch_values.data(), config);
    FAIL("a sort in an arena below the minimum must fail");
  } catch (const ooc::SortArenaTooSmall& e) {
    CHECK(std::string(e.what()).find(std::to_string(least) + " bytes") != std::string::npos);
  }
}

TEST_CASE("out-of-core sort: rounds capped by round_pairs or as large as the arena holds, the same pairs") {
  const auto input = make_keys(Pattern::few_distinct, 100003, 5);
  ooc::OutOfCoreSortConfig config;
  config.sample_stride = 512;
  config.bucket_pairs = 8192;
  const ooc::CpuSimtOptions options = ooc_test::make_device().options();
  const std::uint64_t capacity = 600 * 1024;  // rounds of up to ~25K pairs, runs of up to 100K
  std::uint64_t last_rounds = 0;
  // From the largest rounds to the smallest (1 is raised to 4b = 2048 pairs).
  for (std::uint64_t round_pairs : {std::uint64_t(0), std::uint64_t(16384), std::uint64_t(4096), std::uint64_t(1)}) {
    CAPTURE(round_pairs);
    config.round_pairs = round_pairs;
    Result r = run_sort(input, capacity, config, options);
    check_against_stable_sort(input, r);
    check_traffic(r, input.size());
    CHECK_FALSE(r.stats.resident);
    CHECK(r.stats.sampled_merges > 0);
    CHECK(r.stats.sampled_rounds > last_rounds);  // smaller rounds, more of them
    last_rounds = r.stats.sampled_rounds;
  }
}

TEST_CASE("out-of-core sort: a bucket lowered to the least that needs as many merge levels") {
  // 2^21 + 12345 pairs in 28 MB: the arena holds buckets of ~1.14M pairs, so two buckets
  // and one level; the least bucket with one level is half the pairs, rounded up to the
  // stride (16K): 1'064'960 pairs, above the floor of 1M.
  const std::uint64_t n = (1u << 21) + 12345;
  const auto input = make_keys(Pattern::morton60, n, 21);
  Result r = run_sort(input, 28u << 20, {}, ooc_test::make_device().options());
  check_against_stable_sort(input, r);
  check_traffic(r, n);
  CHECK_FALSE(r.stats.resident);
  CHECK(r.stats.buckets == 2);
  CHECK(r.stats.merge_levels == 1);
  CHECK(r.stats.bucket_pairs == 1064960);
}
