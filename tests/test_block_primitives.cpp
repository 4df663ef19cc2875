// Block-level reduce, exclusive scan, votes and radix sort, against serial loops over each
// block's values (std::stable_sort for the sort), for several block sizes, with a
// non-commutative op (so thread order is checked), on every equivalent device (1 and 2
// workers, in order and shuffled).
#include <doctest/doctest.h>

#include <algorithm>
#include <bitset>
#include <cstring>
#include <cstdint>
#include <numeric>
#include <random>
#include <vector>

#include <ooc/device/block_radix_sort.hpp>
#include <ooc/device/block_reduce.hpp>
#include <ooc/device/block_scan.hpp>
#include <ooc/device/block_vote.hpp>
#include <ooc/device/byte_match.hpp>

#include "backends.hpp"

namespace {

// An affine map x -> a*x + b (mod 2^32); composing "first f, then g" is associative but
// not commutative, so a primitive that reorders threads gets a different answer.
struct Affine {
  std::uint32_t a;
  std::uint32_t b;
  bool operator==(const Affine& o) const { return a == o.a && b == o.b; }
};
struct Compose {
  Affine operator()(const Affine& f, const Affine& g) const { return Affine{f.a * g.a, f.b * g.a + g.b}; }
};
const Affine affine_identity{1u, 0u};

std::vector<Affine> random_affines(std::size_t n, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::vector<Affine> v(n);
  for (auto& f : v) f = Affine{std::uint32_t(rng()) | 1u, std::uint32_t(rng())};
  return v;
}

// Every block reduces and scans its threads' values; per-thread prefixes and per-block
// totals go out. Runs the scan `repeats` times on the same storage (reuse across calls).
template <std::uint32_t N, class T, class Op>
struct ScanAndReduce {
  static constexpr std::uint32_t block_threads = N;
  struct Shared {
    ooc::BlockScanStorage<T, N> scan;
    ooc::BlockReduceStorage<T, N> reduce;
  };
  const T* in;
  T* prefixes;
  T* scan_totals;
  T* reduce_totals;
  Op op;
  T identity;
  int repeats;
  template <class Block>
  void operator()(Block& block, Shared& shared) const {
    T total = identity;
    for (int r = 0; r < repeats; ++r) {
      block.phase([&](std::uint32_t t) {
        shared.scan.items[t] = in[block.global_thread(t)];
        shared.reduce.items[t] = in[block.global_thread(t)];
      });
      total = ooc::block_exclusive_scan(block, shared.scan, op, identity);
      block.phase([&](std::uint32_t t) { prefixes[block.global_thread(t)] = shared.scan.items[t]; });
    }
    const T reduced = ooc::block_reduce(block, shared.reduce, op);
    block.phase([&](std::uint32_t t) {
      if (t == 0) {
        scan_totals[block.index()] = total;
        reduce_totals[block.index()] = reduced;
      }
    });
  }
};

template <std::uint32_t N, class T, class Op>
void check_scan_and_reduce(const std::vector<T>& in, Op op, T identity) {
  const std::uint64_t blocks = in.size() / N;
  std::vector<T> expected_prefix(in.size()), expected_total(blocks);
  for (std::uint64_t b = 0; b < blocks; ++b) {
    T acc = identity;
    for (std::uint32_t t = 0; t < N; ++t) {
      expected_prefix[b * N + t] = acc;
      acc = op(acc, in[b * N + t]);
    }
    expected_total[b] = acc;
  }
  for (const auto& options : ooc_test::equivalent_device_options()) {
    ooc::CpuSimtDevice device(options);
    std::vector<T> prefixes(in.size()), scan_totals(blocks), reduce_totals(blocks);
    device.launch("test.block_scan", blocks,
                  ScanAndReduce<N, T, Op>{in.data(), prefixes.data(), scan_totals.data(), reduce_totals.data(), op,
                                          identity, 2});
    REQUIRE(prefixes == expected_prefix);
    REQUIRE(scan_totals == expected_total);
    REQUIRE(reduce_totals == expected_total);
  }
}

template <std::uint32_t N>
void check_all_ops() {
  const std::uint64_t blocks = 7;
  check_scan_and_reduce<N>(random_affines(blocks * N, N), Compose{}, affine_identity);
  std::mt19937 rng(N + 1);
  std::vector<std::uint32_t> u(blocks * N);
  for (auto& x : u) x = rng();
  check_scan_and_reduce<N>(u, ooc::Plus{}, 0u);
  check_scan_and_reduce<N>(u, ooc::Max{}, 0u);
  check_scan_and_reduce<N>(u, ooc::Min{}, 0xFFFFFFFFu);
  std::vector<std::uint32_t> max_values(blocks * N, 0xFFFFFFFFu);
  check_scan_and_reduce<N>(max_values, ooc::Plus{}, 0u);  // wraps, as unsigned arithmetic does
}

// Votes: per block, any/all/count of "value is odd", "value is nonzero".
template <std::uint32_t N>
struct Votes {
  static constexpr std::uint32_t block_threads = N;
  struct Shared {
    ooc::BlockVoteStorage<N> vote;
  };
  const std::uint32_t* in;
  std::uint32_t* out;  // 4 words per block: count odd, any odd, all odd, any nonzero
  template <class Block>
  void operator()(Block& block, Shared& shared) const {
    auto odd = [&](std::uint32_t t) { return (in[block.global_thread(t)] & 1u) != 0; };
    const std::uint32_t count = ooc::block_count(block, shared.vote, odd);
    const bool any = ooc::block_any(block, shared.vote, odd);
    const bool all = ooc::block_all(block, shared.vote, odd);
    const bool nonzero = ooc::block_any(block, shared.vote, [&](std::uint32_t t) { return in[block.global_thread(t)] != 0; });
    block.phase([&](std::uint32_t t) {
      if (t == 0) {
        std::uint32_t* o = out + 4 * std::uint64_t(block.index());
        o[0] = count;
        o[1] = any;
        o[2] = all;
        o[3] = nonzero;
      }
    });
  }
};

template <std::uint32_t N>
void check_votes() {
  // Blocks: all zero, all odd, one odd (first, last, middle thread), random.
  std::vector<std::uint32_t> in;
  auto add_block = [&](auto value_of) {
    for (std::uint32_t t = 0; t < N; ++t) in.push_back(value_of(t));
  };
  add_block([](std::uint32_t) { return 0u; });
  add_block([](std::uint32_t t) { return 2 * t + 1; });
  add_block([](std::uint32_t t) { return t == 0 ? 1u : 0u; });
  add_block([](std::uint32_t t) { return t == N - 1 ? 3u : 2u; });
  add_block([](std::uint32_t t) { return t == N / 2 ? 5u : 0u; });
  std::mt19937 rng(N);
  add_block([&](std::uint32_t) { return std::uint32_t(rng()); });
  const std::uint64_t blocks = in.size() / N;
  std::vector<std::uint32_t> expected;
  for (std::uint64_t b = 0; b < blocks; ++b) {
    std::uint32_t odd = 0, nonzero = 0;
    for (std::uint32_t t = 0; t < N; ++t) {
      odd += in[b * N + t] & 1u;
      nonzero += in[b * N + t] != 0;
    }
    expected.insert(expected.end(), {odd, odd > 0 ? 1u : 0u, odd == N ? 1u : 0u, nonzero > 0 ? 1u : 0u});
  }
  for (const auto& options : ooc_test::equivalent_device_options()) {
    ooc::CpuSimtDevice device(options);
    std::vector<std::uint32_t> out(4 * blocks, 0xDEADu);
    device.launch("test.block_vote", blocks, Votes<N>{in.data(), out.data()});
    REQUIRE(out == expected);
  }
}

}  // namespace

TEST_CASE("block_exclusive_scan and block_reduce match a serial fold, thread order kept") {
  check_all_ops<1>();
  check_all_ops<2>();
  check_all_ops<4>();
  check_all_ops<32>();
  check_all_ops<64>();
  check_all_ops<128>();
  check_all_ops<256>();
  check_all_ops<1024>();
}

TEST_CASE("block float reductions are bit-identical on every equivalent device") {
  constexpr std::uint32_t N = 128;
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> dist(-1e6f, 1e6f);
  std::vector<float> in(N * 9);
  for (auto& x : in) x = dist(rng);
  std::vector<float> first_prefix, first_total;
  for (const auto& options : ooc_test::equivalent_device_options()) {
    ooc::CpuSimtDevice device(options);
    std::vector<float> prefixes(in.size()), totals(9), reduced(9);
    device.launch("test.block_scan_float", 9,
                  ScanAndReduce<N, float, ooc::Plus>{in.data(), prefixes.data(), totals.data(), reduced.data(), {}, 0.0f, 1});
    if (first_prefix.empty()) {
      first_prefix = prefixes;
      first_total = reduced;
    }
    REQUIRE(std::memcmp(prefixes.data(), first_prefix.data(), prefixes.size() * sizeof(float)) == 0);
    REQUIRE(std::memcmp(reduced.data(), first_total.data(), reduced.size() * sizeof(float)) == 0);
  }
}

TEST_CASE("byte_match_mask: the bit of every matching byte, the SSE2 form as the byte loop") {
  std::mt19937_64 rng(5);
  const std::uint8_t fixed[16] = {1, 0, 1, 1, 0xFF, 7, 1, 0, 0, 0, 0, 0, 0, 0, 0, 1};
  CHECK(ooc::byte_match_mask(fixed, 1) == 0x804Du);
  CHECK(ooc::byte_match_mask(fixed, 0xFF) == 0x10u);
  CHECK(ooc::byte_match_mask(fixed, 9) == 0u);
  for (int k = 0; k < 4000; ++k) {
    std::uint8_t bytes[16];
    for (std::uint8_t& b : bytes) b = std::uint8_t(rng() % 4 == 0 ? 0xFF : rng() % 4);
    const std::uint8_t value = std::uint8_t(k % 5 == 0 ? 0xFF : rng() % 4);
    std::uint32_t expected = 0;
    for (std::uint32_t i = 0; i < 16; ++i) expected |= std::uint32_t(bytes[i] == value) << i;
    REQUIRE(ooc::byte_match_mask(bytes, value) == expected);
    REQUIRE(ooc::byte_match_mask_scalar(bytes, value) == expected);
  }
  // The masks' counts (`count_set_bits32`, bit-parallel where x86 has no POPCNT).
  for (std::uint32_t x : {0u, 1u, 0x80000000u, 0xFFFFFFFFu, 0x804Du, 0x55555555u})
    CHECK(ooc::count_set_bits32(x) == std::uint32_t(std::bitset<32>(x).count()));
  for (int k = 0; k < 4000; ++k) {
    const std::uint32_t x = std::uint32_t(rng());
    REQUIRE(ooc::count_set_bits32(x) == std::uint32_t(std::bitset<32>(x).count()));
  }
}

TEST_CASE("block votes: any, all and count") {
  check_votes<1>();
  check_votes<2>();
  check_votes<64>();
  check_votes<256>();
}

namespace {

// Block b sorts segment b of (keys, values) by bits [begin_bit, end_bit) with
// block_radix_sort; segments start in the double buffer when `in_alt`.
struct SortSegments {
  static constexpr std::uint32_t block_threads = 16;
  using Shared = ooc::BlockRadixSortStorage<block_threads>;
  std::uint64_t* keys;
  std::uint32_t* values;
  std::uint64_t* keys_alt;
  std::uint32_t* values_alt;
  const std::uint32_t* offsets;  // segments + 1
  std::uint64_t varying;         // bits some keys of any segment differ in
  std::uint32_t begin_bit;
  std::uint32_t end_bit;
  bool in_alt;
  template <class Block>
  void operator()(Block& block, Shared& shared) const {
    const std::uint32_t first = offsets[block.index()], m = offsets[block.index() + 1] - first;
    ooc::block_radix_sort(block, shared, keys + first, values + first, keys_alt + first, values_alt + first, m, in_alt,
                          begin_bit, end_bit, varying);
  }
};

}  // namespace

TEST_CASE("block_radix_sort orders each block's run stably by a bit range, whole, partial or narrow digits") {
  std::mt19937_64 rng(21);
  // Segments from empty to every thread's share (1K items a share at least: 16K and 32K
  // keep all 16 threads busy).
  const std::vector<std::uint32_t> sizes = {0, 1, 2, 17, 1000, 1024, 5000, 16384, 32768};
  const std::size_t constant_digit_segment = 6;  // its bits 16-23 are one value
  std::vector<std::uint32_t> offsets(1, 0);
  for (std::uint32_t s : sizes) offsets.push_back(offsets.back() + s);
  const std::uint32_t n = offsets.back();
  std::vector<std::uint64_t> pool(64);
  for (auto& v : pool) v = rng();
  struct Range {
    std::uint32_t begin, end;
  };
  for (Range range : {Range{0, 64}, Range{0, 60}, Range{3, 45}, Range{5, 9}, Range{40, 44}, Range{8, 16}}) {
    for (bool in_alt : {false, true}) {
      CAPTURE(range.begin);
      CAPTURE(range.end);
      CAPTURE(in_alt);
      const std::uint64_t mask = range.end - range.begin == 64 ? ~0ull : (1ull << (range.end - range.begin)) - 1;
      auto bits = [&](std::uint64_t k) { return (k >> range.begin) & mask; };
      // The bits in the range from 64 values (duplicates test stability), every bit outside
      // it random (it must not count); one segment's bits 16-23 constant, so that a pass the
      // keys as a whole need is the identity there (the kernel ORs every segment's keys).
      std::vector<std::uint64_t> input(n);
      for (auto& k : input) k = (rng() & ~(mask << range.begin)) | ((pool[rng() % 64] & mask) << range.begin);
      for (std::uint32_t i = offsets[constant_digit_segment]; i < offsets[constant_digit_segment + 1]; ++i)
        input[i] = (input[i] & ~0xFF0000ull) | 0xAB0000ull;
      std::vector<std::pair<std::uint64_t, std::uint32_t>> expected(n);
      for (std::uint32_t i = 0; i < n; ++i) expected[i] = {input[i], i};
      for (std::size_t b = 0; b < sizes.size(); ++b)
        std::stable_sort(expected.begin() + offsets[b], expected.begin() + offsets[b + 1],
                         [&](const auto& x, const auto& y) { return bits(x.first) < bits(y.first); });
      std::uint64_t varying = 0;
      for (std::uint64_t k : input) varying |= k ^ input[0];
      for (const auto& options : ooc_test::equivalent_device_options()) {
        ooc::CpuSimtDevice device(options);
        std::vector<std::uint64_t> keys(n, 0), keys_alt(n, 0);
        std::vector<std::uint32_t> values(n, 0), values_alt(n, 0);
        for (std::uint32_t i = 0; i < n; ++i) {
          (in_alt ? keys_alt : keys)[i] = input[i];
          (in_alt ? values_alt : values)[i] = i;
        }
        device.launch("test.block_radix_sort", sizes.size(),
                      SortSegments{keys.data(), values.data(), keys_alt.data(), values_alt.data(), offsets.data(),
                                   varying, range.begin, range.end, in_alt});
        bool same = true;
        for (std::uint32_t i = 0; i < n && same; ++i) same = keys[i] == expected[i].first && values[i] == expected[i].second;
        CHECK(same);
      }
    }
  }
}
