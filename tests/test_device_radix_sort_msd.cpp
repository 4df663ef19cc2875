// The device radix sort's two paths against std::stable_sort: the MSD path (one pass by
// the 8 bits that end at the highest varying bit, then every bucket sorted in the cache by one block)
// and the LSD fallback it takes for small inputs and for buckets over the cache bound.
// Each case checks which path ran (the launch labels), so that a change of threshold
// cannot quietly leave a path untested; the bound is set through CpuSimtOptions::
// cache_bytes (a bucket and its double buffer may take a quarter of the cache): every
// device here has a fixed cache, so that the machine's own does not pick the path.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstdint>
#include <numeric>
#include <random>
#include <utility>
#include <vector>

#include <ooc/device/device_radix_sort.hpp>

#include "backends.hpp"

namespace {

// A temporary buffer of exactly `bytes`, one byte past an aligned address.
struct Temp {
  explicit Temp(std::size_t bytes) : storage(bytes + 1, 0xA5) {}
  void* data() { return storage.data() + 1; }
  std::size_t size() const { return storage.size() - 1; }
  std::vector<unsigned char> storage;
};

// The cache that makes `bucket_pairs` the largest bucket the MSD path takes.
std::size_t cache_for_bucket(std::uint64_t bucket_pairs, std::size_t pair_bytes) {
  return std::size_t(bucket_pairs) * 4 * 2 * pair_bytes;
}

// The cache the first cases are written for (a bound of 349K 12-byte pairs, 262K 16-byte
// ones): a common server L3, fixed so that the path checks hold on any machine.
constexpr std::size_t reference_cache_bytes = std::size_t(32) << 20;

bool took_msd(const ooc::CpuSimtDevice& device) { return device.kernel_stats().count("radix_sort.buckets") != 0; }

// Sorts (keys, values = input index) on `device` by bits [begin_bit, end_bit) and checks
// both against std::stable_sort; returns whether the MSD path ran.
template <class Key, class Value>
bool check_pairs(ooc::CpuSimtDevice& device, const std::vector<Key>& keys_in, int begin_bit, int end_bit) {
  const std::uint64_t n = keys_in.size();
  CAPTURE(n);
  CAPTURE(begin_bit);
  CAPTURE(end_bit);
  const int key_bits = int(sizeof(Key) * 8);
  const Key mask = end_bit - begin_bit >= key_bits ? ~Key(0) : Key((Key(1) << (end_bit - begin_bit)) - 1);
  std::vector<std::pair<Key, Value>> pairs(n);
  for (std::uint64_t i = 0; i < n; ++i) pairs[i] = {keys_in[i], Value(i) * Value(0x100000001ull & Value(~Value(0)))};
  std::vector<Key> keys(n);
  std::vector<Value> values(n);
  for (std::uint64_t i = 0; i < n; ++i) {
    keys[i] = pairs[i].first;
    values[i] = pairs[i].second;
  }
  std::stable_sort(pairs.begin(), pairs.end(), [&](const auto& a, const auto& b) {
    return ((a.first >> begin_bit) & mask) < ((b.first >> begin_bit) & mask);
  });
  device.reset_kernel_stats();
  Temp temp(ooc::device_radix_sort_temp_bytes<Key, Value>(n));
  ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size(), begin_bit, end_bit);
  bool same = true;
  for (std::uint64_t i = 0; i < n && same; ++i) same = keys[i] == pairs[i].first && values[i] == pairs[i].second;
  CHECK(same);
  return took_msd(device);
}

std::vector<std::uint64_t> random_keys(std::uint64_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<std::uint64_t> keys(n);
  for (auto& k : keys) k = rng();
  return keys;
}

}  // namespace

TEST_CASE("radix sort MSD path: random keys of every width, around the size threshold") {
  ooc::CpuSimtDevice device = ooc_test::make_device_with_cache(reference_cache_bytes);
  // 256 buckets: the MSD path from 512 items a bucket on average (2^17 items).
  CHECK_FALSE(check_pairs<std::uint64_t, std::uint32_t>(device, random_keys((1u << 17) - 1, 1), 0, 64));
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, random_keys(1u << 17, 2), 0, 64));
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, random_keys(300007, 3), 0, 64));
  CHECK(device.kernel_stats().at("radix_sort.largest").launches == 1);  // one look, and it fits
  CHECK(check_pairs<std::uint64_t, std::uint64_t>(device, random_keys(200003, 4), 0, 64));
  std::vector<std::uint32_t> keys32(250001);
  std::mt19937 rng(5);
  for (auto& k : keys32) k = rng();
  CHECK(check_pairs<std::uint32_t, std::uint32_t>(device, keys32, 0, 32));
  CHECK(check_pairs<std::uint32_t, std::uint64_t>(device, keys32, 0, 32));
  // Keys alone.
  std::vector<std::uint64_t> keys = random_keys(150001, 6);
  std::vector<std::uint64_t> expected = keys;
  std::sort(expected.begin(), expected.end());
  device.reset_kernel_stats();
  Temp temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, void>(keys.size()));
  ooc::device_radix_sort_keys(device, keys.data(), keys.size(), temp.data(), temp.size());
  CHECK(keys == expected);
  CHECK(took_msd(device));
}

TEST_CASE("radix sort MSD path: bit ranges, a narrow top digit, 60-bit codes") {
  ooc::CpuSimtDevice device = ooc_test::make_device_with_cache(reference_cache_bytes);
  const std::vector<std::uint64_t> keys = random_keys(200003, 7);
  // Bits [3, 45): digits at 3, 11, ..., 35 and a 2-bit top digit at 43; the partition by
  // bits 37-44 (256 buckets).
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 3, 45));
  // One full digit and a 5-bit one: the partition alone leaves one pass a bucket.
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 50, 63));
  // 60-bit codes in 64-bit words: the partition by bits 52-59 (256 buckets).
  std::vector<std::uint64_t> codes = keys;
  for (auto& c : codes) c &= (std::uint64_t(1) << 60) - 1;
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, codes, 0, 64));
  // A bit range of one digit: one LSD pass, nothing for buckets to do.
  CHECK_FALSE(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 8, 16));
}

TEST_CASE("radix sort MSD path: buckets with constant digits, empty buckets, duplicates") {
  ooc::CpuSimtDevice device = ooc_test::make_device_with_cache(reference_cache_bytes);
  std::mt19937_64 rng(8);
  const std::uint64_t n = 180001;
  std::vector<std::uint64_t> keys(n);
  // Digit 3 is a function of the top digit: it varies over the keys (no pass skipped
  // globally) but is constant within every bucket (the bucket skips that pass); only even
  // top digits occur (half the buckets empty); bits 8..23 take 4 values (many duplicates).
  for (auto& k : keys) {
    const std::uint64_t top = (rng() % 128) * 2;
    k = (top << 56) | (((top * 37) & 0xFF) << 24) | ((rng() % 4) << 12) | (rng() & 0xFF);
  }
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 0, 64));
  // Bucket 0 holds one item, bucket 255 the rest, which differ in their low digit only.
  for (std::uint64_t i = 0; i < n; ++i) keys[i] = i == n / 2 ? 0 : (std::uint64_t(255) << 56) | (rng() & 0xFF);
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 0, 64));
  // Below a random top digit, one of two values that its parity picks: the low digits
  // vary over the keys but not within a bucket, so every bucket pass is the identity and
  // the buckets are copied back from the double buffer.
  for (auto& k : keys) {
    const std::uint64_t top = rng() >> 56;
    k = (top << 56) | (top % 2 ? 0x123456789ABCull : 0xFEDCBA987654ull);
  }
  CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 0, 64));
}

TEST_CASE("radix sort: the largest bucket decides between the MSD and LSD paths") {
  const std::uint64_t n = 1u << 18;
  const std::size_t pair_bytes = sizeof(std::uint64_t) + sizeof(std::uint32_t);
  std::mt19937_64 rng(9);
  // Skewed keys (as a real scene's Morton codes): the first `big` keys share top digit 7.
  const std::uint64_t big = 20000;
  std::vector<std::uint64_t> keys(n);
  for (std::uint64_t i = 0; i < n; ++i) keys[i] = i < big ? (std::uint64_t(7) << 56) | (rng() >> 8) : rng();
  std::shuffle(keys.begin(), keys.end(), rng);
  const std::uint64_t largest = std::uint64_t(std::count_if(keys.begin(), keys.end(), [](std::uint64_t k) {
    return (k >> 56) == 7;
  }));
  for (std::uint64_t bound : {largest - 1, largest}) {
    CAPTURE(bound);
    ooc::CpuSimtDevice device = ooc_test::make_device_with_cache(cache_for_bucket(bound, pair_bytes));
    CHECK(ooc::detail::radix_bucket_max_items(device.cache_bytes(), pair_bytes) == bound);
    // Streaming stores either way: the sort's data exceeds this small cache.
    CHECK(2 * n * pair_bytes > device.cache_bytes());
    CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 0, 64) == (bound == largest));
    CHECK(device.kernel_stats().at("radix_sort.largest").launches == 1);
  }
  // The bound from a real cache takes balanced keys; a tiny one leaves them to the LSD
  // passes.
  for (std::size_t cache : {std::size_t(1), reference_cache_bytes}) {
    CAPTURE(cache);
    ooc::CpuSimtDevice device = ooc_test::make_device_with_cache(cache);
    CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, random_keys(n, 10), 0, 64) == (cache > 1));
  }
}

TEST_CASE("radix sort: a partial top digit partitions by the 8 bits that end at the top bit") {
  // The aligned top digit of 60-bit codes has 4 varying bits (16 buckets of ~16K here,
  // too large for a bound of 4K items); the 8 bits that end at bit 59 make 256 buckets of
  // ~1K, which fit, and they are the one look: the buckets then sort 52 bits, the last
  // digit overlapping the one before. Bits [0, 12) likewise leave the partition's buckets
  // 4 bits, one narrow pass, with the bits above 12 varying (they must not count). With a
  // bound of 64 nothing fits: the LSD passes, after the same one look.
  const std::uint64_t n = 1u << 18;
  const std::size_t pair_bytes = sizeof(std::uint64_t) + sizeof(std::uint32_t);
  std::vector<std::uint64_t> codes = random_keys(n, 11);
  for (auto& c : codes) c &= (std::uint64_t(1) << 60) - 1;
  const std::vector<std::uint64_t> keys = random_keys(n, 12);
  for (std::uint64_t bound : {std::uint64_t(4096), std::uint64_t(64)}) {
    CAPTURE(bound);
    ooc::CpuSimtDevice device = ooc_test::make_device_with_cache(cache_for_bucket(bound, pair_bytes));
    CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, codes, 0, 64) == (bound == 4096));
    CHECK(device.kernel_stats().at("radix_sort.largest").launches == 1);
    CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, keys, 0, 12) == (bound == 4096));
    CHECK(device.kernel_stats().at("radix_sort.largest").launches == 1);
  }
  // Too few keys for 256 buckets of `radix_msd_min_bucket_items`: the top digit's own
  // varying bits partition (16 buckets of ~4K), which fit a bound of 8K items and not one
  // of 1K (where bits 52-59, ~256 a bucket, would have).
  std::vector<std::uint64_t> few(codes.begin(), codes.begin() + (1u << 16));
  for (std::uint64_t bound : {std::uint64_t(8192), std::uint64_t(1024)}) {
    CAPTURE(bound);
    ooc::CpuSimtDevice device = ooc_test::make_device_with_cache(cache_for_bucket(bound, pair_bytes));
    CHECK(check_pairs<std::uint64_t, std::uint32_t>(device, few, 0, 64) == (bound == 8192));
    CHECK(device.kernel_stats().at("radix_sort.largest").launches == 1);
  }
}

TEST_CASE("radix sort: the MSD partition digit is the 8 bits that end at the top varying bit") {
  using ooc::detail::radix_msd_partition_shift;
  const std::uint64_t enough = 256 * ooc::detail::radix_msd_min_bucket_items;
  // 60-bit codes: bits 52-59, not the 16 buckets of bits 56-59, where a run of a scene's
  // codes (one region) can fall into one bucket and one block sort it all.
  CHECK(radix_msd_partition_shift(enough, 56, 59, true) == 52);
  CHECK(radix_msd_partition_shift(180224, 56, 59, true) == 52);
  // A whole top digit is those 8 bits; a top bit low in its digit reaches into the one below.
  CHECK(radix_msd_partition_shift(enough, 56, 63, true) == 56);
  CHECK(radix_msd_partition_shift(enough, 8, 9, true) == 2);
  // Too few keys for 256 buckets: the top digit's 4 varying bits while they make 16 buckets
  // of the least size, then the LSD path; and the LSD path for one varying digit.
  CHECK(radix_msd_partition_shift(enough - 1, 56, 59, true) == 56);
  CHECK(radix_msd_partition_shift(16 * ooc::detail::radix_msd_min_bucket_items, 56, 59, true) == 56);
  CHECK(radix_msd_partition_shift(16 * ooc::detail::radix_msd_min_bucket_items - 1, 56, 59, true) == -1);
  CHECK(radix_msd_partition_shift(enough, 0, 7, false) == -1);
}

TEST_CASE("radix sort MSD path is bit-identical on every equivalent device") {
  const std::uint64_t n = 150001;
  std::mt19937_64 rng(11);
  std::vector<std::uint64_t> skewed(n);
  for (auto& k : skewed) k = rng() % 3 == 0 ? rng() : (std::uint64_t(0x42) << 56) | (rng() % 1000);
  for (const auto& keys_in : {random_keys(n, 12), skewed}) {
    std::vector<std::uint64_t> first_keys;
    std::vector<std::uint32_t> first_values;
    for (ooc::CpuSimtOptions options : ooc_test::equivalent_device_options()) {
      options.cache_bytes = reference_cache_bytes;
      ooc::CpuSimtDevice device(options);
      std::vector<std::uint64_t> keys = keys_in;
      std::vector<std::uint32_t> values(n);
      std::iota(values.begin(), values.end(), 0u);
      Temp temp(ooc::device_radix_sort_temp_bytes<std::uint64_t, std::uint32_t>(n));
      ooc::device_radix_sort_pairs(device, keys.data(), values.data(), n, temp.data(), temp.size());
      CHECK(took_msd(device));
      CHECK(std::is_sorted(keys.begin(), keys.end()));
      if (first_keys.empty()) {
        first_keys = keys;
        first_values = values;
      } else {
        CHECK(keys == first_keys);
        CHECK(values == first_values);
      }
    }
  }
}
