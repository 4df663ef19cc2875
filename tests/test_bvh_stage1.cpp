// Stage 1 of the out-of-core HLBVH emission (§5.2.1): the block descriptor against a
// serial scan of adjacent code pairs, and the root treelet against the top of the in-core
// reference tree, for many code patterns, root bits, bucket sizes and arenas; bit-identical
// on every equivalent device.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <map>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/memory.hpp>

#include "backends.hpp"

namespace {

using Device = ooc::CpuSimtDevice;

enum class Pattern { random60, clustered, duplicates, all_equal, sorted_dense, top_bits_only, max_codes };

std::vector<std::uint64_t> make_codes(Pattern pattern, std::uint64_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<std::uint64_t> codes(n);
  const std::uint64_t mask60 = (std::uint64_t(1) << 60) - 1;
  std::vector<std::uint64_t> centres(7);
  for (auto& c : centres) c = (rng() >> 4) & ~std::uint64_t(0xFFFFFFFFFull);
  for (std::uint64_t i = 0; i < n; ++i) {
    switch (pattern) {
      case Pattern::random60: codes[i] = rng() >> 4; break;
      case Pattern::clustered: codes[i] = centres[rng() % centres.size()] | (rng() & 0xFFFFFFull); break;
      case Pattern::duplicates: codes[i] = (rng() % 37) << 41; break;
      case Pattern::all_equal: codes[i] = 0x0ABCDEF012345678ull; break;
      case Pattern::sorted_dense: codes[i] = i; break;  // differences in the low bits only
      case Pattern::top_bits_only: codes[i] = (rng() % 1024) << 50; break;
      case Pattern::max_codes: codes[i] = mask60 - (rng() % 5); break;
    }
  }
  std::sort(codes.begin(), codes.end());
  return codes;
}

ooc::BvhTree reference_tree(const std::vector<std::uint64_t>& codes) {
  return ooc::build_reference_tree(codes.data(), codes.size(), [](std::uint64_t) { return ooc::Aabb::empty(); });
}

bool agree_on_top(std::uint64_t a, std::uint64_t b, std::uint32_t root_bits) {
  return ((a ^ b) >> (60 - root_bits)) == 0;
}

// Empty when `treelet` is exactly the top of the reference tree over `codes` cut where a
// node's codes agree on the first root_bits bits (or it holds one primitive); else what is wrong.
std::string treelet_error(const std::vector<std::uint64_t>& codes, const ooc::RootTreelet& treelet,
                          std::uint32_t root_bits) {
  const std::uint64_t n = codes.size();
  if (n == 0) return treelet.nodes.empty() && treelet.leaves.empty() ? "" : "nodes for no codes";
  const ooc::BvhTree ref = reference_tree(codes);
  std::map<std::pair<std::uint64_t, std::uint64_t>, std::uint32_t> by_range;
  for (std::uint32_t i = 0; i < ref.nodes.size(); ++i) by_range[{ref.nodes[i].first, ref.nodes[i].count}] = i;
  auto cut = [&](const ooc::BvhNode& node) {
    return node.count == 1 || agree_on_top(codes[node.first], codes[node.first + node.count - 1], root_bits);
  };
  // The expected leaves: reference nodes that are cut while their parent is not.
  std::vector<std::uint32_t> expected;
  for (std::uint32_t i = 0; i < ref.nodes.size(); ++i) {
    const ooc::BvhNode& node = ref.nodes[i];
    if (cut(node) && (node.parent == ooc::bvh_no_node || !cut(ref.nodes[node.parent]))) expected.push_back(i);
  }
  const auto& t = treelet.nodes;
  if (t.empty()) return "no root";
  if (t[0].first != 0 || t[0].count != n) return "root range";
  std::vector<std::uint32_t> reached(t.size(), 0), leaves_found;
  reached[0] = 1;
  for (std::uint32_t i = 0; i < t.size(); ++i) {
    const ooc::TreeletNode& node = t[i];
    const std::string at = "node " + std::to_string(i) + ": ";
    if (!reached[i]) return at + "not reached from the root in BFS order";
    auto found = by_range.find({node.first, node.count});
    if (found == by_range.end()) return at + "range is no reference node's";
    const ooc::BvhNode& r = ref.nodes[found->second];
    if (node.first_code != codes[node.first] || node.last_code != codes[node.first + node.count - 1])
      return at + "end codes";
    if (node.is_leaf()) {
      if (node.right != ooc::bvh_no_node) return at + "one child";
      if (!cut(r)) return at + "a leaf the descriptor should split";
      leaves_found.push_back(found->second);
      continue;
    }
    if (cut(r)) return at + "split below the root bits";
    if (node.left <= i || node.right <= i || node.left >= t.size() || node.right >= t.size())
      return at + "child links out of BFS order";
    if (reached[node.left] || reached[node.right]) return at + "a child reached twice";
    reached[node.left] = reached[node.right] = 1;
    const ooc::TreeletNode& l = t[node.left];
    const ooc::TreeletNode& rr = t[node.right];
    const ooc::BvhNode& rl = ref.nodes[r.left];
    const ooc::BvhNode& rright = ref.nodes[r.right];
    if (l.first != rl.first || l.count != rl.count || rr.first != rright.first || rr.count != rright.count)
      return at + "children differ from the reference's (wrong split)";
  }
  std::vector<std::uint32_t> listed;
  for (std::uint32_t i = 0; i < t.size(); ++i)
    if (t[i].is_leaf()) listed.push_back(i);
  if (listed != treelet.leaves) return "leaves list is not the leaves in BFS order";
  std::sort(leaves_found.begin(), leaves_found.end());
  if (leaves_found != expected)
    return "leaves: " + std::to_string(leaves_found.size()) + " found, " + std::to_string(expected.size()) +
           " expected";
  return "";
}

struct Run {
  ooc::RootTreelet treelet;
  ooc::RootTreeletStats stats;
};

Run run_stage1(const std::vector<std::uint64_t>& codes, std::uint32_t root_bits, std::uint64_t capacity,
               std::uint64_t bucket_codes = 32ull << 20, ooc::CpuSimtOptions options = {}) {
  options.shuffle = options.shuffle || ooc_test::shuffled_run();
  Device device(options);
  ooc::DeviceArena<Device> arena(device, capacity);
  ooc::BlockDescriptorConfig config;
  config.root_bits = root_bits;
  config.bucket_codes = bucket_codes;
  Run run;
  run.treelet = ooc::emit_root_treelet(arena, codes.data(), codes.size(), config, &run.stats);
  CHECK(arena.peak() <= arena.capacity());
  CHECK(arena.used() == 0);
  CHECK(run.stats.traffic == arena.traffic().total());
  return run;
}

bool same_nodes(const ooc::RootTreelet& a, const ooc::RootTreelet& b) {
  return a.nodes.size() == b.nodes.size() && a.leaves == b.leaves &&
         (a.nodes.empty() || std::memcmp(a.nodes.data(), b.nodes.data(), a.nodes.size() * sizeof(a.nodes[0])) == 0);
}

}  // namespace

TEST_CASE("stage 1: the block descriptor holds exactly the splits of a serial scan, level by level") {
  for (Pattern pattern : {Pattern::random60, Pattern::clustered, Pattern::duplicates, Pattern::top_bits_only}) {
    for (std::uint32_t root_bits : {1u, 4u, 10u, 20u}) {
      for (std::uint64_t bucket : {std::uint64_t(1), std::uint64_t(97), std::uint64_t(1) << 20}) {
        const std::uint64_t n = bucket == 1 ? 300 : 5000;
        const auto codes = make_codes(pattern, n, 11 + root_bits);
        Device device = ooc_test::make_device();
        ooc::DeviceArena<Device> arena(device, 64 << 20);
        ooc::BlockDescriptorConfig config;
        config.root_bits = root_bits;
        config.bucket_codes = bucket;
        ooc::ArenaScope<Device> scope(arena);
        const ooc::BlockDescriptor d = ooc::fill_block_descriptor(arena, scope, codes.data(), n, config);
        const auto levels = ooc::download_block_descriptor(arena, d);
        // The oracle: every adjacent pair whose first differing bit lies above level n.
        std::vector<std::vector<ooc::SplitCell>> expected(root_bits);
        std::uint64_t cells = 0;
        for (std::uint64_t i = 1; i < n; ++i) {
          const std::uint64_t x = codes[i - 1] ^ codes[i];
          if (x == 0) continue;
          int level = 0;
          while (((x >> (59 - level)) & 1) == 0) ++level;
          if (std::uint32_t(level) < root_bits) {
            expected[level].push_back({i, codes[i - 1], codes[i]});
            ++cells;
          }
        }
        CAPTURE(int(pattern));
        CAPTURE(root_bits);
        CAPTURE(bucket);
        CHECK(d.cell_count == cells);
        CHECK(d.buckets == (n - 1 + d.bucket_codes - 1) / d.bucket_codes);
        if (bucket == 1) CHECK(d.buckets == n - 1);
        for (std::uint32_t l = 0; l < root_bits; ++l) {
          REQUIRE(levels[l].size() == expected[l].size());
          CHECK(levels[l].size() <= (std::uint64_t(1) << l));
          for (std::size_t k = 0; k < levels[l].size(); ++k) {
            CHECK(levels[l][k].split == expected[l][k].split);
            CHECK(levels[l][k].left_code == expected[l][k].left_code);
            CHECK(levels[l][k].right_code == expected[l][k].right_code);
          }
        }
      }
    }
  }
}

TEST_CASE("stage 1: the root treelet is the top of the reference tree") {
  for (Pattern pattern : {Pattern::random60, Pattern::clustered, Pattern::duplicates, Pattern::all_equal,
                          Pattern::sorted_dense, Pattern::top_bits_only, Pattern::max_codes}) {
    for (std::uint32_t root_bits : {0u, 1u, 4u, 10u, 20u, 60u}) {
      for (std::uint64_t n : {std::uint64_t(1), std::uint64_t(2), std::uint64_t(3), std::uint64_t(1000),
                              std::uint64_t(4099)}) {
        const auto codes = make_codes(pattern, n, n * 31 + root_bits);
        const Run run = run_stage1(codes, root_bits, 64 << 20, n > 1000 ? 1000 : 32ull << 20);
        CAPTURE(int(pattern));
        CAPTURE(root_bits);
        CAPTURE(n);
        CHECK(treelet_error(codes, run.treelet, root_bits) == "");
        CHECK(run.stats.nodes == 2 * run.stats.cells + 1);
        CHECK(run.stats.leaves == run.stats.cells + 1);
        if (n > 1000 && root_bits > 0) CHECK(run.stats.buckets == 5);
      }
    }
  }
}

TEST_CASE("stage 1: with 60 root bits the treelet is the whole tree of distinct codes") {
  const auto codes = make_codes(Pattern::random60, 3000, 5);
  const Run run = run_stage1(codes, 60, 64 << 20);
  const ooc::BvhTree ref = reference_tree(codes);
  CHECK(run.treelet.nodes.size() == ref.nodes.size());
  CHECK(treelet_error(codes, run.treelet, 60) == "");
}

TEST_CASE("stage 1: all-equal codes and root_bits 0 give a root that is the only leaf") {
  for (std::uint32_t root_bits : {0u, 20u}) {
    const auto codes = make_codes(root_bits == 0 ? Pattern::random60 : Pattern::all_equal, 777, 3);
    const Run run = run_stage1(codes, root_bits, 1 << 20);
    REQUIRE(run.treelet.nodes.size() == 1);
    CHECK(run.treelet.nodes[0].first == 0);
    CHECK(run.treelet.nodes[0].count == 777);
    CHECK(run.treelet.nodes[0].is_leaf());
    CHECK(run.treelet.leaves == std::vector<std::uint32_t>{0});
  }
  const Run none = run_stage1({}, 20, 1 << 20);
  CHECK(none.treelet.nodes.empty());
  CHECK(none.treelet.leaves.empty());
}

TEST_CASE("stage 1: bit-identical on every equivalent device, for any bucket size and arena") {
  for (Pattern pattern : {Pattern::random60, Pattern::clustered, Pattern::duplicates}) {
    const auto codes = make_codes(pattern, 20000, 77);
    const std::uint32_t root_bits = 20;
    ooc::BlockDescriptorConfig config;
    config.root_bits = root_bits;
    const Run first = run_stage1(codes, root_bits, 64 << 20);
    const std::uint64_t least = ooc::root_treelet_arena_bytes<Device>(codes.size(), first.stats.cells, config);
    CHECK(least <= ooc::root_treelet_min_arena_bytes<Device>(codes.size(), config));
    CHECK(treelet_error(codes, first.treelet, root_bits) == "");
    CHECK(first.stats.buckets == 1);
    for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
      const Run other = run_stage1(codes, root_bits, least, 3001, options);
      CHECK(other.stats.buckets >= 7);  // buckets of at most 3001 codes, fewer where the arena says so
      CHECK(same_nodes(first.treelet, other.treelet));
    }
    // The least arena with the largest buckets it allows.
    const Run tight = run_stage1(codes, root_bits, least);
    CHECK(same_nodes(first.treelet, tight.treelet));
  }
}

TEST_CASE("stage 1: at few root bits the least arena itself forces several buckets") {
  for (std::uint32_t root_bits : {1u, 4u}) {
    for (Pattern pattern : {Pattern::random60, Pattern::top_bits_only, Pattern::duplicates}) {
      const auto codes = make_codes(pattern, 20000, 5 + root_bits);
      ooc::BlockDescriptorConfig config;
      config.root_bits = root_bits;
      const std::uint64_t least = ooc::root_treelet_min_arena_bytes<Device>(codes.size(), config);
      const Run big = run_stage1(codes, root_bits, 64 << 20);
      const Run tight = run_stage1(codes, root_bits, least);
      CAPTURE(root_bits);
      CAPTURE(int(pattern));
      CHECK(big.stats.buckets == 1);
      CHECK(tight.stats.buckets > 10);
      CHECK(treelet_error(codes, tight.treelet, root_bits) == "");
      CHECK(same_nodes(big.treelet, tight.treelet));
      CHECK(tight.stats.traffic.to_device.bytes > big.stats.traffic.to_device.bytes);
    }
  }
}

TEST_CASE("stage 1: an arena too small for the descriptor is refused with the bytes needed") {
  const auto codes = make_codes(Pattern::random60, 5000, 9);
  ooc::BlockDescriptorConfig config;
  const Run probe = run_stage1(codes, config.root_bits, 64 << 20);
  // The exact need of these codes (below the bound for any codes), and one byte less.
  const std::uint64_t least = ooc::root_treelet_arena_bytes<Device>(codes.size(), probe.stats.cells, config);
  CHECK(least > ooc::block_descriptor_bytes<Device>(codes.size(), config));
  CHECK(least < ooc::root_treelet_min_arena_bytes<Device>(codes.size(), config));
  Device device = ooc_test::make_device();
  for (std::uint64_t capacity : {least - 1, ooc::block_descriptor_min_arena_bytes<Device>(codes.size(), config) - 1}) {
    ooc::DeviceArena<Device> arena(device, capacity);
    try {
      (void)ooc::emit_root_treelet(arena, codes.data(), codes.size(), config);
      FAIL("no error");
    } catch (const ooc::Stage1ArenaTooSmall& e) {
      // After the descriptor: the exact need; before any work: the descriptor's least.
      const std::uint64_t expected =
          capacity == least - 1 ? least : ooc::block_descriptor_min_arena_bytes<Device>(codes.size(), config);
      CHECK(e.needed() == expected);
      CHECK(e.available() == capacity);
      CHECK(std::string(e.what()).find(std::to_string(expected)) != std::string::npos);
    }
    CHECK(arena.used() == 0);
  }
  // The descriptor alone: its least free bytes, and one byte less refused.
  {
    const std::uint64_t least_fill = ooc::block_descriptor_min_arena_bytes<Device>(codes.size(), config);
    ooc::DeviceArena<Device> small(device, least_fill - 1);
    ooc::ArenaScope<Device> scope(small);
    CHECK_THROWS_AS(ooc::fill_block_descriptor(small, scope, codes.data(), codes.size(), config),
                    ooc::Stage1ArenaTooSmall);
    ooc::DeviceArena<Device> enough(device, least_fill);
    ooc::ArenaScope<Device> enough_scope(enough);
    const ooc::BlockDescriptor d = ooc::fill_block_descriptor(enough, enough_scope, codes.data(), codes.size(), config);
    CHECK(d.bucket_codes < 64);  // a bucket of one code, rounded up to the arena's alignment
    CHECK(d.buckets == ooc::blocks_for(codes.size() - 1, d.bucket_codes));
    CHECK(enough.peak() <= enough.capacity());
  }
  // The least works.
  const Run ok = run_stage1(codes, config.root_bits, least);
  CHECK(treelet_error(codes, ok.treelet, config.root_bits) == "");
  // Bad input is refused.
  ooc::DeviceArena<Device> big(device, 64 << 20);
  auto unsorted = codes;
  std::swap(unsorted[10], unsorted[4000]);
  std::size_t first_unsorted = 1;
  while (unsorted[first_unsorted] >= unsorted[first_unsorted - 1]) ++first_unsorted;
  CHECK_THROWS_WITH_AS(ooc::emit_root_treelet(big, unsorted.data(), unsorted.size(), config),
                       ("ooc: block descriptor: codes are not sorted at index " + std::to_string(first_unsorted)).c_str(),
                       std::invalid_argument);
  auto wide = codes;
  wide.back() = ~std::uint64_t(0);
  CHECK_THROWS_AS(ooc::emit_root_treelet(big, wide.data(), wide.size(), config), std::invalid_argument);
  config.root_bits = 61;
  CHECK_THROWS_AS(ooc::emit_root_treelet(big, codes.data(), codes.size(), config), std::invalid_argument);
  CHECK(big.used() == 0);
}

TEST_CASE("stage 1: the comparison with the reference catches a wrong split, a wrong cut and a bad list") {
  const auto codes = make_codes(Pattern::random60, 2000, 21);
  const Run run = run_stage1(codes, 10, 64 << 20);
  REQUIRE(treelet_error(codes, run.treelet, 10) == "");
  // A split moved by one primitive.
  for (std::uint32_t i = 0; i < run.treelet.nodes.size(); ++i) {
    const ooc::TreeletNode& node = run.treelet.nodes[i];
    if (node.is_leaf() || run.treelet.nodes[node.left].count < 2) continue;
    ooc::RootTreelet bad = run.treelet;
    bad.nodes[node.left].count -= 1;
    bad.nodes[node.right].first -= 1;
    bad.nodes[node.right].count += 1;
    CHECK(treelet_error(codes, bad, 10) != "");
    break;
  }
  // A leaf cut one level too early (an inner node's children dropped).
  {
    ooc::RootTreelet bad = run.treelet;
    bad.nodes[0].left = bad.nodes[0].right = ooc::bvh_no_node;
    CHECK(treelet_error(codes, bad, 10) != "");
  }
  // Judged at other root bits the same treelet is wrong.
  CHECK(treelet_error(codes, run.treelet, 9) != "");
  CHECK(treelet_error(codes, run.treelet, 11) != "");
  // A leaf missing from the list.
  {
    ooc::RootTreelet bad = run.treelet;
    bad.leaves.pop_back();
    CHECK(treelet_error(codes, bad, 10) != "");
  }
}
