// In-core merge by rank (Figure 2) against std::merge, which is stable and takes the first
// range's element on ties: the oracle for "left first, each run in its own order".
#include <doctest/doctest.h>

#include <algorithm>
#include <cstdint>
#include <random>
#include <vector>

#include <ooc/sort/merge_by_rank.hpp>

#include "backends.hpp"

namespace {

struct Pair {
  std::uint64_t key;
  std::uint32_t value;
};

std::vector<std::uint64_t> make_run(std::size_t n, std::uint64_t key_range, std::mt19937_64& rng) {
  std::vector<std::uint64_t> keys(n);
  for (auto& k : keys) k = key_range == 0 ? rng() : rng() % key_range;
  std::sort(keys.begin(), keys.end());
  return keys;
}

void check_merge(const std::vector<std::uint64_t>& left, const std::vector<std::uint64_t>& right) {
  // Values number the elements: left 0.., right 1'000'000'000.., so order among equal keys shows.
  std::vector<std::uint32_t> left_values(left.size()), right_values(right.size());
  for (std::size_t i = 0; i < left.size(); ++i) left_values[i] = std::uint32_t(i);
  for (std::size_t i = 0; i < right.size(); ++i) right_values[i] = std::uint32_t(1000000000u + i);
  std::vector<Pair> l(left.size()), r(right.size()), expected(left.size() + right.size());
  for (std::size_t i = 0; i < left.size(); ++i) l[i] = {left[i], left_values[i]};
  for (std::size_t i = 0; i < right.size(); ++i) r[i] = {right[i], right_values[i]};
  std::merge(l.begin(), l.end(), r.begin(), r.end(), expected.begin(),
             [](const Pair& a, const Pair& b) { return a.key < b.key; });
  std::vector<std::uint64_t> expected_keys;
  std::vector<std::uint32_t> expected_values;
  for (const Pair& p : expected) expected_keys.push_back(p.key), expected_values.push_back(p.value);
  for (const auto& options : ooc_test::equivalent_device_options()) {
    ooc::CpuSimtDevice device(options);
    std::vector<std::uint64_t> keys(expected.size(), 0xDEADull);
    std::vector<std::uint32_t> values(expected.size(), 0xDEADu);
    ooc::merge_by_rank(device, left.data(), left_values.data(), left.size(), right.data(), right_values.data(),
                       right.size(), keys.data(), values.data());
    REQUIRE(keys == expected_keys);
    REQUIRE(values == expected_values);
  }
}

}  // namespace

TEST_CASE("merge by rank equals std::merge, ties left first") {
  std::mt19937_64 rng(42);
  struct Case {
    std::size_t left, right;
    std::uint64_t key_range;  // 0: full 64-bit range
  };
  for (Case c : {Case{0, 0, 0}, Case{1, 0, 0}, Case{0, 1, 0}, Case{1, 1, 1}, Case{2047, 2049, 0},
                 Case{3000, 17, 5}, Case{17, 3000, 5}, Case{5000, 5000, 1}, Case{10007, 9973, 100},
                 Case{40000, 1, 0}, Case{1, 40000, 0}, Case{65536, 65536, 1u << 20}}) {
    CAPTURE(c.left);
    CAPTURE(c.right);
    CAPTURE(c.key_range);
    check_merge(make_run(c.left, c.key_range, rng), make_run(c.right, c.key_range, rng));
  }
}

TEST_CASE("merge by rank: disjoint, interleaved and extreme keys") {
  std::vector<std::uint64_t> low(3000), high(2000), evens(4000), odds(4000);
  for (std::size_t i = 0; i < low.size(); ++i) low[i] = i;
  for (std::size_t i = 0; i < high.size(); ++i) high[i] = ~0ull - 2000 + i + 1;  // ends at the max key
  for (std::size_t i = 0; i < evens.size(); ++i) evens[i] = 2 * i, odds[i] = 2 * i + 1;
  check_merge(low, high);
  check_merge(high, low);
  check_merge(evens, odds);
  check_merge(odds, evens);
  // One right key far past a dense left run: every split of the left run falls before it.
  std::vector<std::uint64_t> one_big = {~0ull};
  check_merge(low, one_big);
  check_merge(one_big, low);
}

TEST_CASE("merge by rank: sizes around a thread's slots and the halves its two walks take") {
  // A thread writes 1024 slots in two walks of 512: runs that end, or splits that fall,
  // right before, at and after those marks, with ties (3 distinct keys) and without.
  std::mt19937_64 rng(7);
  for (std::size_t left : {0u, 255u, 511u, 512u, 513u, 1023u, 1024u, 1025u, 1537u, 2048u}) {
    for (std::size_t right : {1u, 511u, 512u, 1024u, 1025u, 3000u}) {
      for (std::uint64_t key_range : {std::uint64_t(3), std::uint64_t(0)}) {
        CAPTURE(left);
        CAPTURE(right);
        CAPTURE(key_range);
        check_merge(make_run(left, key_range, rng), make_run(right, key_range, rng));
      }
    }
  }
}
