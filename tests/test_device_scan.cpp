// Device-wide exclusive scan, segmented scans and stream compaction against serial
// oracles (std::exclusive_scan, a serial segmented loop, std::copy_if) on random and
// adversarial data, on every equivalent device, with the temporary buffer checked.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <iterator>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include <ooc/device/device_compact.hpp>
#include <ooc/device/device_scan.hpp>
#include <ooc/device/device_segmented_scan.hpp>

#include "backends.hpp"

namespace {

// Sizes around the tile (4096 items) and the second recursion level.
const std::vector<std::uint64_t> sizes = {0, 1, 2, 31, 127, 128, 4095, 4096, 4097, 12345, 4096 * 3 + 17, 300000};

std::vector<std::uint32_t> random_u32(std::uint64_t n, std::uint32_t seed, std::uint32_t modulo = 0) {
  std::mt19937 rng(seed);
  std::vector<std::uint32_t> v(n);
  for (auto& x : v) x = modulo ? std::uint32_t(rng()) % modulo : std::uint32_t(rng());
  return v;
}

// A temporary buffer of exactly `bytes`, starting one byte past an aligned address so that
// the alignment slack of `*_temp_bytes` is exercised; poisoned so stale reads show.
struct Temp {
  explicit Temp(std::size_t bytes) : storage(bytes + 1, 0xA5) {}
  void* data() { return storage.data() + 1; }
  std::size_t size() const { return storage.size() - 1; }
  std::vector<unsigned char> storage;
};

struct Affine {
  std::uint32_t a;
  std::uint32_t b;
  bool operator==(const Affine& o) const { return a == o.a && b == o.b; }
};
struct Compose {
  Affine operator()(const Affine& f, const Affine& g) const { return Affine{f.a * g.a, f.b * g.a + g.b}; }
};

template <class T, class Op>
std::vector<T> serial_exclusive(const std::vector<T>& in, Op op, T identity) {
  std::vector<T> out(in.size());
  T acc = identity;
  for (std::size_t i = 0; i < in.size(); ++i) {
    out[i] = acc;
    acc = op(acc, in[i]);
  }
  return out;
}

template <class T, class Op>
std::vector<T> serial_segmented(const std::vector<T>& in, const std::vector<std::uint8_t>& heads, Op op, T identity,
                                bool inclusive) {
  std::vector<T> out(in.size());
  T acc = identity;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (heads[i]) acc = identity;
    if (inclusive) {
      acc = op(acc, in[i]);
      out[i] = acc;
    } else {
      out[i] = acc;
      acc = op(acc, in[i]);
    }
  }
  return out;
}

struct IsMultipleOf3 {
  bool operator()(std::uint32_t x) const { return x % 3 == 0; }
};

}  // namespace

TEST_CASE("device_exclusive_scan matches std::exclusive_scan, returns the total") {
  for (std::uint64_t n : sizes) {
    CAPTURE(n);
    const auto in = random_u32(n, std::uint32_t(n) + 1);
    std::vector<std::uint32_t> expected(n);
    std::exclusive_scan(in.begin(), in.end(), expected.begin(), 0u);
    const std::uint32_t expected_total = std::accumulate(in.begin(), in.end(), 0u);
    for (const auto& options : ooc_test::equivalent_device_options()) {
      ooc::CpuSimtDevice device(options);
      Temp temp(ooc::device_scan_temp_bytes<std::uint32_t>(n));
      std::vector<std::uint32_t> out(n, 0xDEADBEEFu);
      const std::uint32_t total =
          ooc::device_exclusive_sum(device, in.data(), out.data(), n, temp.data(), temp.size());
      REQUIRE(out == expected);
      REQUIRE(total == expected_total);
    }
  }
}

TEST_CASE("device_exclusive_scan: in place, 64-bit, max values, non-commutative op") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  for (std::uint64_t n : {1ull, 4097ull, 70000ull}) {
    CAPTURE(n);
    // In place over 64-bit values: all maximal, so every partial sum wraps.
    std::vector<std::uint64_t> v(n, ~0ull);
    std::vector<std::uint64_t> expected(n);
    std::exclusive_scan(v.begin(), v.end(), expected.begin(), std::uint64_t(0));
    Temp temp(ooc::device_scan_temp_bytes<std::uint64_t>(n));
    const std::uint64_t total = ooc::device_exclusive_sum(device, v.data(), v.data(), n, temp.data(), temp.size());
    CHECK(v == expected);
    CHECK(total == std::uint64_t(0) - n);
    // An associative, non-commutative op: any reordering of items changes the answer.
    std::mt19937 rng{std::uint32_t(n)};
    std::vector<Affine> f(n);
    for (auto& x : f) x = Affine{std::uint32_t(rng()) | 1u, std::uint32_t(rng())};
    std::vector<Affine> out(n);
    Temp temp2(ooc::device_scan_temp_bytes<Affine>(n));
    const Affine all = ooc::device_exclusive_scan(device, f.data(), out.data(), n, Compose{}, Affine{1u, 0u},
                                                  temp2.data(), temp2.size());
    const auto expected_f = serial_exclusive(f, Compose{}, Affine{1u, 0u});
    CHECK(out == expected_f);
    CHECK(all == Compose{}(expected_f.back(), f.back()));
  }
}

TEST_CASE("device scan: deep recursion over small tiles matches the serial scan") {
  // Tiles of 8 items: 1000 items recurse through four levels of tile sums.
  ooc::CpuSimtDevice device = ooc_test::make_device();
  for (std::uint64_t n : {9ull, 64ull, 65ull, 513ull, 1000ull}) {
    CAPTURE(n);
    const auto in = random_u32(n, 3);
    std::vector<std::uint32_t> out(n), expected = serial_exclusive(in, ooc::Plus{}, 0u);
    std::vector<std::uint32_t> total(1);
    std::vector<unsigned char> temp(ooc::detail::tile_scan_levels_bytes<std::uint32_t>(n, 8) + ooc::temp_alignment);
    void* aligned = temp.data() + (ooc::temp_alignment - reinterpret_cast<std::uintptr_t>(temp.data()) % ooc::temp_alignment);
    ooc::detail::tile_scan<4, 2>(device, n, ooc::detail::LoadArray<std::uint32_t>{in.data()},
                                 ooc::detail::StoreExclusive<std::uint32_t>{out.data()}, ooc::Plus{}, 0u, aligned,
                                 total.data(), ooc::detail::ScanLabels{"t.reduce", "t.downsweep", "t.single"});
    CHECK(out == expected);
    CHECK(total[0] == std::accumulate(in.begin(), in.end(), 0u));
    if (n > 64) CHECK(device.kernel_stats().at("t.reduce").launches >= 3);
  }
}

TEST_CASE("device_exclusive_scan: float sums are bit-identical on every equivalent device") {
  const std::uint64_t n = 100003;
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> dist(-1.0f, 1.0f);
  std::vector<float> in(n);
  for (auto& x : in) x = dist(rng) * 1e4f;
  std::vector<float> first;
  float first_total = 0.0f;
  for (const auto& options : ooc_test::equivalent_device_options()) {
    ooc::CpuSimtDevice device(options);
    Temp temp(ooc::device_scan_temp_bytes<float>(n));
    std::vector<float> out(n);
    const float total = ooc::device_exclusive_sum(device, in.data(), out.data(), n, temp.data(), temp.size());
    if (first.empty()) {
      first = out;
      first_total = total;
    }
    REQUIRE(std::memcmp(out.data(), first.data(), n * sizeof(float)) == 0);
    REQUIRE(std::memcmp(&total, &first_total, sizeof(float)) == 0);
  }
}

TEST_CASE("device scans label their launches and reject a too-small temporary buffer") {
  ooc::CpuSimtDevice device = ooc_test::make_device();
  const std::uint64_t n = 50000;
  std::vector<std::uint32_t> in(n, 1u), out(n);
  const std::size_t needed = ooc::device_scan_temp_bytes<std::uint32_t>(n);
  Temp small(needed - 1);
  CHECK_THROWS_AS(ooc::device_exclusive_sum(device, in.data(), out.data(), n, small.data(), small.size()),
                  std::invalid_argument);
  try {
    ooc::device_exclusive_sum(device, in.data(), out.data(), n, small.data(), small.size());
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    CHECK(what.find(std::to_string(needed)) != std::string::npos);
    CHECK(what.find(std::to_string(needed - 1)) != std::string::npos);
  }
  CHECK_THROWS_AS(ooc::device_exclusive_sum(device, in.data(), out.data(), n, nullptr, needed), std::invalid_argument);
  CHECK(device.kernel_stats().empty());
  Temp temp(needed);
  CHECK(ooc::device_exclusive_sum(device, in.data(), out.data(), n, temp.data(), temp.size()) == n);
  CHECK(device.kernel_stats().count("scan.reduce") == 1);
  CHECK(device.kernel_stats().count("scan.downsweep") == 1);
  std::vector<std::uint8_t> heads(n, 0);
  Temp seg_small(ooc::device_segmented_scan_temp_bytes<std::uint32_t>(n) - 1);
  CHECK_THROWS_AS(ooc::device_segmented_inclusive_scan(device, in.data(), heads.data(), out.data(), n, ooc::Plus{}, 0u,
                                                       seg_small.data(), seg_small.size()),
                  std::invalid_argument);
  Temp compact_small(ooc::device_compact_temp_bytes(n) - 1);
  CHECK_THROWS_AS(ooc::device_compact_flagged(device, in.data(), heads.data(), out.data(), n, compact_small.data(),
                                              compact_small.size()),
                  std::invalid_argument);
}

TEST_CASE("segmented scans match a serial loop that restarts at every head") {
  for (std::uint64_t n : sizes) {
    for (int pattern = 0; pattern < 5; ++pattern) {
      CAPTURE(n);
      CAPTURE(pattern);
      const auto in = random_u32(n, std::uint32_t(n) * 7 + 1, 1000);
      std::vector<std::uint8_t> heads(n, 0);
      std::mt19937 rng(std::uint32_t(n) + std::uint32_t(pattern));
      for (std::uint64_t i = 0; i < n; ++i) {
        switch (pattern) {
          case 0: heads[i] = 0; break;                                 // one segment, no head at all
          case 1: heads[i] = 1; break;                                 // every item its own segment
          case 2: heads[i] = (rng() % 50) == 0 ? 7 : 0; break;         // sparse, any nonzero flag
          case 3: heads[i] = (rng() % 3) == 0; break;                  // dense
          default: heads[i] = i % 4096 == 4095 || i % 4096 == 0; break;  // on tile edges
        }
      }
      const auto expected_inclusive = serial_segmented(in, heads, ooc::Plus{}, 0u, true);
      const auto expected_exclusive = serial_segmented(in, heads, ooc::Plus{}, 0u, false);
      for (const auto& options : ooc_test::equivalent_device_options()) {
        if (pattern != 2 && options.threads == 1) continue;  // keep the suite fast
        ooc::CpuSimtDevice device(options);
        Temp temp(ooc::device_segmented_scan_temp_bytes<std::uint32_t>(n));
        std::vector<std::uint32_t> out(n, 0xDEADBEEFu);
        ooc::device_segmented_inclusive_scan(device, in.data(), heads.data(), out.data(), n, ooc::Plus{}, 0u,
                                             temp.data(), temp.size());
        REQUIRE(out == expected_inclusive);
        std::fill(out.begin(), out.end(), 0xDEADBEEFu);
        ooc::device_segmented_exclusive_scan(device, in.data(), heads.data(), out.data(), n, ooc::Plus{}, 0u,
                                             temp.data(), temp.size());
        REQUIRE(out == expected_exclusive);
      }
    }
  }
}

TEST_CASE("segmented scan fills triangle references from node starts (TIP from NSF, paper 5.2.3)") {
  // Nodes of lengths 3, 1, 4096, 5 starting at triangle indices 10, 50, 7000, 0.
  const std::vector<std::uint32_t> lengths = {3, 1, 4096, 5}, starts = {10, 50, 7000, 0};
  std::vector<std::uint32_t> nsf, expected;
  std::vector<std::uint32_t> heads;
  for (std::size_t k = 0; k < lengths.size(); ++k) {
    for (std::uint32_t j = 0; j < lengths[k]; ++j) {
      nsf.push_back(j == 0 ? starts[k] : 1u);
      heads.push_back(j == 0);
      expected.push_back(starts[k] + j);
    }
  }
  ooc::CpuSimtDevice device = ooc_test::make_device();
  std::vector<std::uint32_t> tip(nsf.size());
  Temp temp(ooc::device_segmented_scan_temp_bytes<std::uint32_t>(nsf.size()));
  ooc::device_segmented_inclusive_scan(device, nsf.data(), heads.data(), tip.data(), nsf.size(), ooc::Plus{}, 0u,
                                       temp.data(), temp.size());
  CHECK(tip == expected);
  // In place, with a max op (segmented running maximum).
  auto values = random_u32(20000, 9);
  std::vector<std::uint8_t> flags(values.size());
  for (std::size_t i = 0; i < flags.size(); ++i) flags[i] = i % 777 == 3;
  const auto expected_max = serial_segmented(values, flags, ooc::Max{}, 0u, true);
  Temp temp2(ooc::device_segmented_scan_temp_bytes<std::uint32_t>(values.size()));
  ooc::device_segmented_inclusive_scan(device, values.data(), flags.data(), values.data(), values.size(), ooc::Max{},
                                       0u, temp2.data(), temp2.size());
  CHECK(values == expected_max);
}

TEST_CASE("stream compaction is stable and matches std::copy_if") {
  for (std::uint64_t n : sizes) {
    for (int pattern = 0; pattern < 4; ++pattern) {
      CAPTURE(n);
      CAPTURE(pattern);
      std::vector<std::uint32_t> in(n);
      std::iota(in.begin(), in.end(), 0u);  // values are their input index: order is checked
      std::vector<std::uint8_t> flags(n);
      std::mt19937 rng(std::uint32_t(n) + 3);
      for (std::uint64_t i = 0; i < n; ++i)
        flags[i] = pattern == 0 ? 0 : pattern == 1 ? 1 : pattern == 2 ? (rng() % 5 == 0) * 3 : (i % 4096 < 10);
      std::vector<std::uint32_t> expected;
      for (std::uint64_t i = 0; i < n; ++i)
        if (flags[i]) expected.push_back(in[i]);
      for (const auto& options : ooc_test::equivalent_device_options()) {
        if (pattern != 2 && options.threads == 1) continue;
        ooc::CpuSimtDevice device(options);
        Temp temp(ooc::device_compact_temp_bytes(n));
        std::vector<std::uint32_t> out(n + 1, 0xDEADBEEFu);
        const std::uint64_t count =
            ooc::device_compact_flagged(device, in.data(), flags.data(), out.data(), n, temp.data(), temp.size());
        REQUIRE(count == expected.size());
        REQUIRE(std::equal(expected.begin(), expected.end(), out.begin()));
        REQUIRE(out[count] == 0xDEADBEEFu);  // nothing written past the kept items
      }
    }
  }
}

TEST_CASE("compaction by predicate matches std::copy_if") {
  ooc::CpuSimtDevice device = ooc_test::make_device(2);
  for (std::uint64_t n : {0ull, 1ull, 3ull, 4097ull, 123457ull}) {
    CAPTURE(n);
    const auto in = random_u32(n, 77);
    std::vector<std::uint32_t> expected;
    std::copy_if(in.begin(), in.end(), std::back_inserter(expected), IsMultipleOf3{});
    std::vector<std::uint32_t> out(n);
    Temp temp(ooc::device_compact_temp_bytes(n));
    const std::uint64_t count = ooc::device_compact_if(device, in.data(), out.data(), n, IsMultipleOf3{}, temp.data(),
                                                       temp.size());
    REQUIRE(count == expected.size());
    out.resize(count);
    CHECK(out == expected);
  }
}
