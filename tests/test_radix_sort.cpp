// The device radix sort against std::stable_sort on the same pairs: 32- and 64-bit keys,
// 32- and 64-bit values, bit ranges, adversarial key sets; stability through the values
// (each value is its pair's input index); bit-identical on every equivalent device.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstdint>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <ooc/device/device_radix_sort.hpp>

#include "backends.hpp"

namespace {

// Key sets that break radix sorts in different ways.
enum class Keys { random, all_equal, sorted, reversed, max_values, few_distinct, morton60, low_bits_only };

template <class Key>
std::vector<Key> make_keys(Keys kind, std::uint64_t n, std::uint32_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<Key> keys(n);
  const Key max = ~Key(0);
  for (std::uint64_t i = 0; i < n; ++i) {
    switch (kind) {
      case Keys::random: keys[i] = Key(rng()); break;
      case Keys::all_equal: keys[i] = Key(0x5A5A5A5A5A5A5A5Aull); break;
      case Keys::sorted: keys[i] = Key(i * 2654435761ull); break;
      case Keys::reversed: keys[i] = Key(max - Key(i)); break;
      case Keys::max_values: keys[i] = rng() % 2 ? max : Key(max - 1); break;
      case Keys::few_distinct: keys[i] = Key(rng() % 3) << (sizeof(Key) * 8 - 2); break;
      case Keys::morton60: keys[i] = Key(rng() & ((1ull << 60) - 1) & Key(~Key(0))); break;
      case Keys::low_bits_only: keys[i] = Key(rng() % 200); break;
    }
  }
  if (kind == Keys::sorted) std::sort(keys.begin(), keys.end());
  return keys;
}

// The oracle: std::stable_sort of (key, value) pairs by the key bits [begin_bit, end_bit).
template <class Key, class Value>
void oracle_sort(std::vector<Key>& keys, std::vector<Value>& values, int begin_bit, int end_bit) {
  const int key_bits = int(sizeof(Key) * 8);
  const Key mask = end_bit - begin_bit >= key_bits ? ~Key(0) : Key((Key(1) << (end_bit - begin_bit)) - 1);
  std::vector<std::pair<Key, Value>> pairs(keys.size());
  for (std::size_t i = 0; i < keys.size(); ++i) pairs[i] = {keys[i], values[i]};
  std::stable_sort(pairs.begin(), pairs.end(), [&](const auto& a, const auto& b) {
    return ((a.first >> begin_bit) & mask) < ((b.first >> begin_bit) & mask);
  });
  for (std::size_t i = 0; i < keys.size(); ++i) {
    keys[i] = pairs[i].first;
    values[i] = pairs[i].second;
  }
}

// A temporary buffer of exactly `bytes`, one byte past an aligned address.
struct Temp {
  explicit Temp(std::size_t bytes) : storage(bytes + 1, 0xA5) {}
  void* data() { return storage.data() + 1; }
  std::size_t size() const { return storage.size() - 1; }
  std::vector<unsigned char> storage;
};

template <class Key, class Value>
void check_sort(ooc::CpuSimtDevice& device, Keys kind, std::uint64_t n, int begin_bit, int end_bit) {
  CAPTURE(n);
  CAPTURE(int(kind));
  CAPTURE(begin_bit);
  CAPTURE(end_bit);
  std::vector<Key> keys = make_keys<Key>(kind, n, std::uint32_t(n) + std::uint32_t(kind));
  std::vector<Value> values(n);
  for (std::uint64_t i = 0; i < n; ++i) values[i] = Value(i) * Value(0x100000001ull & Value(~Value(0)));
  std::vector<Key> expected_keys = keys;
  std::vector<Value> expected_values = values;
  oracle_sort(expected_keys, expected_values, begin_bit, end_bit);
  Temp temp(ooc::device_radix_sort_temp_bytes<Key, Value>(n));
  ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size(), begin_bit, end_bit);
  REQUIRE(keys == expected_keys);
  REQUIRE(values == expected_values);
}

const std::vector<Keys> all_kinds = {Keys::random,      Keys::all_equal,    Keys::sorted,   Keys::reversed,
                                     Keys::max_values,  Keys::few_distinct, Keys::morton60, Keys::low_bits_only};

}  // namespace

TEST_CASE("radix sort of 64-bit keys with 32-bit values matches std::stable_sort") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  // Around one and two tiles (16K items for these pairs) and one tile of 16-byte pairs (8K).
  for (std::uint64_t n : {0ull, 1ull, 2ull, 63ull, 8191ull, 8193ull, 16383ull, 16384ull, 16385ull, 32769ull, 50001ull})
    for (Keys kind : all_kinds) check_sort<std::uint64_t, std::uint32_t>(device, kind, n, 0, 64);
}

TEST_CASE("radix sort of 32-bit keys and of 64-bit values matches std::stable_sort") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  for (std::uint64_t n : {1ull, 100ull, 8191ull, 8192ull, 8193ull, 30000ull}) {
    for (Keys kind : all_kinds) {
      check_sort<std::uint32_t, std::uint32_t>(device, kind, n, 0, 32);
      check_sort<std::uint32_t, std::uint64_t>(device, kind, n, 0, 32);
      check_sort<std::uint64_t, std::uint64_t>(device, kind, n, 0, 64);
    }
  }
}

TEST_CASE("radix sort over a bit range orders by those bits only, stably") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  const std::uint64_t n = 20000;
  for (auto [begin_bit, end_bit] : std::vector<std::pair<int, int>>{{0, 60}, {3, 17}, {8, 16}, {60, 64}, {63, 64}, {5, 5}, {0, 1}, {31, 45}}) {
    check_sort<std::uint64_t, std::uint32_t>(device, Keys::random, n, begin_bit, end_bit);
    check_sort<std::uint64_t, std::uint32_t>(device, Keys::few_distinct, n, begin_bit, end_bit);
    if (end_bit <= 32) check_sort<std::uint32_t, std::uint32_t>(device, Keys::random, n, begin_bit, end_bit);
  }
}

TEST_CASE("radix sort skips the scatter of a digit that all keys share") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  const std::uint64_t n = 10000;
  // Keys below 200 differ in their lowest digit only: one pass, the seven digits above
  // not even counted (the varying bits say they are all equal).
  check_sort<std::uint64_t, std::uint32_t>(device, Keys::low_bits_only, n, 0, 64);
  CHECK(device.kernel_stats().at("radix_sort.varying").launches == 1);
  CHECK(device.kernel_stats().at("radix_sort.upsweep").launches == 1);
  CHECK(device.kernel_stats().at("radix_sort.downsweep").launches == 1);
  // All keys equal: nothing moves at all.
  device.reset_kernel_stats();
  check_sort<std::uint64_t, std::uint32_t>(device, Keys::all_equal, n, 0, 64);
  CHECK(device.kernel_stats().count("radix_sort.upsweep") == 0);
  CHECK(device.kernel_stats().count("radix_sort.downsweep") == 0);
  // 60-bit codes in 32 bits of key range: a partial last digit, whose 16 buckets of 625
  // items on average take the MSD path (one partition pass, then the buckets).
  device.reset_kernel_stats();
  check_sort<std::uint64_t, std::uint32_t>(device, Keys::morton60, n, 0, 60);
  CHECK(device.kernel_stats().at("radix_sort.downsweep").launches == 1);
  CHECK(device.kernel_stats().at("radix_sort.buckets").launches == 1);
}

TEST_CASE("radix sort: keys only") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  for (std::uint64_t n : {0ull, 1ull, 4097ull, 40000ull}) {
    auto keys = make_keys<std::uint64_t>(Keys::random, n, 1);
    auto expected = keys;
    std::sort(expected.begin(), expected.end());
    Temp temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, void>(n));
    if (n > 0) CHECK(temp.size() < ooc::device_radix_sort_temp_bytes<std::uint64_t, std::uint32_t>(n));
    ooc::device_radix_sort_keys(device, keys.data(), n, temp.data(), temp.size());
    CHECK(keys == expected);
    // Null values through the pairs entry point sort the keys alone.
    keys = make_keys<std::uint64_t>(Keys::random, n, 2);
    expected = keys;
    std::sort(expected.begin(), expected.end());
    Temp pair_temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, std::uint32_t>(n));
    ooc::device_radix_sort_pairs(device, keys.data(), static_cast<std::uint32_t*>(nullptr), n, pair_temp.data(),
                                 pair_temp.size());
    CHECK(keys == expected);
  }
}

TEST_CASE("radix sort is bit-identical on every equivalent device") {
  const std::uint64_t n = 70001;
  for (Keys kind : {Keys::random, Keys::few_distinct}) {
    const auto keys_in = make_keys<std::uint64_t>(kind, n, 99);
    std::vector<std::uint32_t> values_in(n);
    std::iota(values_in.begin(), values_in.end(), 0u);
    std::vector<std::uint64_t> expected_keys = keys_in;
    std::vector<std::uint32_t> expected_values = values_in;
    oracle_sort(expected_keys, expected_values, 0, 64);
    for (const auto& options : ooc_test::equivalent_device_options()) {
      ooc::CpuSimtDevice device(options);
      auto keys = keys_in;
      auto values = values_in;
      Temp temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, std::uint32_t>(n));
      ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size());
      REQUIRE(keys == expected_keys);
      REQUIRE(values == expected_values);
    }
  }
}

TEST_CASE("radix sort of a large input (2^20 pairs)") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  check_sort<std::uint64_t, std::uint32_t>(device, Keys::morton60, 1u << 20, 0, 64);
}

TEST_CASE("radix sort: streaming and cached output stores give the same order") {
  // A 1-byte cache makes every pass stream its output (as a sort larger than the CPU's
  // cache does), an unbounded one none; 4- and 8-byte keys and values, keys alone.
  for (std::size_t cache : {std::size_t(1), ~std::size_t(0)}) {
    CAPTURE(cache);
    ooc::CpuSimtOptions options;
    options.cache_bytes = cache;
    ooc::CpuSimtDevice device(options);
    CHECK(device.cache_bytes() == cache);
    check_sort<std::uint64_t, std::uint32_t>(device, Keys::random, 50001, 0, 64);
    check_sort<std::uint32_t, std::uint64_t>(device, Keys::random, 40003, 0, 32);
    check_sort<std::uint64_t, std::uint64_t>(device, Keys::few_distinct, 30007, 0, 64);
    std::vector<std::uint64_t> keys = make_keys<std::uint64_t>(Keys::random, 20011, 5);
    std::vector<std::uint64_t> expected = keys;
    std::sort(expected.begin(), expected.end());
    Temp temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, void>(keys.size()));
    ooc::device_radix_sort_keys(device, keys.data(), keys.size(), temp.data(), temp.size());
    CHECK(keys == expected);
  }
}

TEST_CASE("radix sort rejects a too-small buffer and bad bit ranges") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  const std::uint64_t n = 5000;
  std::vector<std::uint64_t> keys(n, 1);
  std::vector<std::uint32_t> values(n, 2);
  const std::size_t needed = ooc::device_radix_sort_temp_bytes<std::uint64_t, std::uint32_t>(n);
  Temp small(needed - 1);
  try {
    ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, small.data(), small.size());
    FAIL("a too-small buffer was accepted");
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    CHECK(what.find(std::to_string(needed)) != std::string::npos);
    CHECK(what.find(std::to_string(needed - 1)) != std::string::npos);
  }
  Temp temp(needed);
  CHECK_THROWS_AS(ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size(), 0, 65),
                  std::invalid_argument);
  CHECK_THROWS_AS(ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size(), 9, 8),
                  std::invalid_argument);
  CHECK_THROWS_AS(ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size(), -1, 8),
                  std::invalid_argument);
  CHECK(device.kernel_stats().empty());
}
