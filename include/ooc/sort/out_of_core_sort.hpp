/// \file
/// Out-of-core key-value sort (§5.1) of pairs held in host memory, through the bounded
/// device arena: buckets of S_b pairs sorted in-core by the device radix sort, then
/// ceil(log2 N_b) merge levels. Two runs that fit the arena together merge in-core by
/// rank (Figure 2); larger runs merge with the Hagerup–Rüb sampled merge [HR89, Sen10]
/// (Figure 3): every b-th key of both runs is sampled with its rank, the samples are
/// merged, the LF flags and their scans PLSA/PRSA bound each sample's rank in the other
/// run to one sub-array of b keys, and the disjoint ranges between samples are merged in
/// rounds that fit the arena, each written at the offset its ranks give.
///
/// Two choices keep the host-to-device traffic at exactly one upload of every pair per
/// level (plus the buckets' upload), which the paper's description leaves open:
///  - the samples are never uploaded: the arena keeps every b-th key of the whole array,
///    taken from each sorted bucket and each merged range while it is in-core;
///  - a sample's rank is searched only when the sample bounds a round, and only once its
///    sub-array is in-core for that round's merge: PLSA/PRSA give, without any upload, the
///    last position the rank can take (the end of its sub-array), so a round uploads its
///    ranges up to that bound, finds the exact rank in-core, merges up to it and keeps the
///    rest (under b keys a run) in the arena for the next round.
/// An arena that holds the pairs twice beside one bucket sort keeps the runs resident
/// between levels instead (same buckets and merges, one upload and one download a pair).
/// Stable: equal keys keep their input order (buckets are sorted stably, merges put the
/// left run first on ties), so the hierarchy built on the codes is deterministic.
#pragma once

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/device_radix_sort.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/host_allocator.hpp"
#include "ooc/memory/size.hpp"
#include "ooc/memory/traffic.hpp"
#include "ooc/sort/merge_by_rank.hpp"
#include "ooc/sort/sort_kernels.hpp"

namespace ooc {

/// Options of the out-of-core sort.
struct OutOfCoreSortConfig {
  std::uint64_t bucket_pairs = 32ull << 20;  ///< S_b, pairs per bucket sorted in-core (§5.1: 32M); clamped to what the arena holds, then lowered (not below 1M) to the least that needs as many merge levels.
  std::uint32_t sample_stride = 16384;       ///< b, every b-th key sampled (a power of two; §7's page of 16K primitives); lowered when the arena is small.
  /// Most pairs one round of a sampled merge takes (raised to 4b where it is less; 0: as
  /// many as the arena holds). A round uploads its ranges, merges them and downloads the
  /// result: 256K pairs (6 MiB in and out) stay in a CPU's last-level cache through all
  /// three, where rounds of the whole arena go to memory each time (the CPU SIMT back end
  /// at 2^26 pairs, arena 1/16: the merge levels a third faster). On a GPU a smaller round
  /// costs a few more launches and copies of the same bytes.
  std::uint64_t round_pairs = 1ull << 18;
  /// The values are the pairs' input positions (value i is i; an integer type wide enough
  /// for n - 1): the sort writes them on the device where it would upload them, and never
  /// reads the caller's `values` (they may be unwritten). The builder sorts triangle
  /// positions so: it saves the host a pass over n values and the device their upload
  /// (4 bytes a triangle of the build's traffic).
  bool values_are_positions = false;
};

/// What one out-of-core sort did.
struct OutOfCoreSortStats {
  std::uint64_t pairs = 0;           ///< Pairs sorted.
  std::uint64_t bucket_pairs = 0;    ///< S_b used.
  std::uint64_t buckets = 0;         ///< N_b.
  std::uint32_t sample_stride = 0;   ///< b used.
  std::uint32_t merge_levels = 0;    ///< ceil(log2 N_b).
  std::uint64_t in_core_merges = 0;  ///< Merges of two runs that fit the arena together.
  std::uint64_t sampled_merges = 0;  ///< Hagerup–Rüb merges.
  std::uint64_t sampled_rounds = 0;  ///< Rounds of the sampled merges.
  std::uint64_t in_place_buckets = 0;  ///< Buckets sorted where they lay in host memory (`DeviceArena::host_in_place`).
  bool resident = false;             ///< The runs stayed in the arena between levels (it held the pairs twice beside a bucket sort).
  double bucket_seconds = 0.0;       ///< Wall time of the bucket sorts.
  double merge_seconds = 0.0;        ///< Wall time of the merge levels.
  TrafficCounts traffic;             ///< Bytes and transfers the sort moved.
};

/// Thrown when the arena cannot hold what one step of the sort needs; the message gives
/// the smallest capacity that would do for this input.
class SortArenaTooSmall : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

namespace detail {

/// The arena sizes of one sort, fixed before it starts.
struct SortPlan {
  std::uint64_t bucket_pairs = 0;
  std::uint64_t stride = 0;
};

/// The least pairs `plan` lowers a bucket to while the merge levels stay as few.
inline constexpr std::uint64_t balanced_bucket_floor = 1ull << 20;

template <class Device, class Key, class Value>
class OutOfCoreSorter {
  using Arena = DeviceArena<Device>;

 public:
  /// Arena bytes the every-b-th-key samples of n pairs take for the whole sort.
  static std::uint64_t sample_bytes(std::uint64_t n, std::uint64_t stride) {
    return Arena::template footprint<Key>(blocks_for(n, stride) + 1);
  }
  /// Arena bytes of a bucket sort of s pairs (pairs and radix temp).
  static std::uint64_t bucket_bytes(std::uint64_t s) {
    return Arena::template footprint<Key>(s) + Arena::template footprint<Value>(s) +
           Arena::alignment + align_temp_bytes(device_radix_sort_temp_bytes<Key, Value>(s));
  }
  /// Arena bytes of the planning of a sampled merge of n pairs in all (samples merged, LF,
  /// PLSA and the scan's temp).
  static std::uint64_t plan_bytes(std::uint64_t n, std::uint64_t stride) {
    const std::uint64_t k = blocks_for(n, stride) + 2;
    return 2 * (Arena::template footprint<Key>(k) + Arena::template footprint<std::uint32_t>(k)) +
           3 * Arena::template footprint<std::uint32_t>(k) + Arena::alignment +
           align_temp_bytes(device_scan_temp_bytes<std::uint32_t>(k));
  }
  /// Arena bytes of merge rounds of `m` pairs: one input buffer of m pairs that holds the
  /// round's ranges of both runs side by side (together they are at most m pairs), the
  /// output of m pairs and one rank word. The tails a round carries over (under b keys a
  /// run) wait in the output buffer once it is downloaded, so they take no room of their own.
  static std::uint64_t round_bytes(std::uint64_t m) {
    return 2 * (Arena::template footprint<Key>(m) + Arena::template footprint<Value>(m)) +
           Arena::template footprint<std::uint64_t>(1);
  }
  /// Arena bytes of a sort that keeps all n pairs in the arena: the runs, the merge output
  /// and one bucket sort's radix temp.
  static std::uint64_t resident_bytes(std::uint64_t n, std::uint64_t bucket_pairs) {
    return 2 * (Arena::template footprint<Key>(n) + Arena::template footprint<Value>(n)) + Arena::alignment +
           align_temp_bytes(device_radix_sort_temp_bytes<Key, Value>(bucket_pairs));
  }
  /// Arena bytes a sort of n pairs with stride b needs at the least.
  static std::uint64_t min_bytes(std::uint64_t n, std::uint64_t stride) {
    std::uint64_t step = std::max(bucket_bytes(std::min<std::uint64_t>(n, stride)),
                                  n > stride ? std::max(plan_bytes(n, stride), round_bytes(4 * stride)) : 0);
    return sample_bytes(n, stride) + step;
  }

  /// The bucket size and stride for n pairs in an arena of `capacity` bytes.
  static SortPlan plan(std::uint64_t n, std::uint64_t capacity, const OutOfCoreSortConfig& config) {
    if (config.sample_stride == 0 || (config.sample_stride & (config.sample_stride - 1)) != 0)
      throw std::invalid_argument("ooc: out-of-core sort: sample_stride " + std::to_string(config.sample_stride) +
                                  " is not a power of two");
    if (config.bucket_pairs == 0) throw std::invalid_argument("ooc: out-of-core sort: bucket_pairs is 0");
    std::uint64_t smallest_need = UINT64_MAX;
    for (std::uint64_t stride = config.sample_stride; stride >= 1; stride /= 2) {
      // A merged sample says in 31 bits which sample of its run it is.
      if (blocks_for(n, stride) >= (std::uint64_t(1) << 31)) break;
      const std::uint64_t need = min_bytes(n, stride);
      smallest_need = std::min(smallest_need, need);
      if (need > capacity) continue;
      // The largest bucket that fits beside the samples, a multiple of the stride.
      const std::uint64_t room = capacity - sample_bytes(n, stride);
      std::uint64_t lo = std::min<std::uint64_t>(stride, n),
                    hi = std::min({n, config.bucket_pairs, radix_sort_max_items});
      hi = std::max(hi, lo);
      while (lo < hi) {
        const std::uint64_t mid = lo + (hi - lo + 1) / 2;
        if (bucket_bytes(mid) <= room)
          lo = mid;
        else
          hi = mid - 1;
      }
      if (lo < n) {
        lo = std::max<std::uint64_t>(lo / stride * stride, stride);
        // The least bucket, a multiple of the stride, with as few merge levels, down to
        // 1M pairs: every level moves all pairs whatever the bucket size, while a smaller
        // bucket sorts in a smaller working set (2^26 pairs in an arena of 1/16: 64
        // buckets of 1M pairs instead of 33 of 2M, six levels either way; the radix sorts
        // ~8 % faster on the CPU). Below 1M pairs a bucket's forty-odd radix launches
        // start to cost what its cache saves.
        std::uint64_t levels = 0;
        while ((std::uint64_t(1) << levels) < blocks_for(n, lo)) ++levels;
        const std::uint64_t balanced = blocks_for(blocks_for(n, std::uint64_t(1) << levels), stride) * stride;
        lo = std::min(lo, std::max(balanced, balanced_bucket_floor));
      }
      return {lo, stride};
    }
    throw SortArenaTooSmall("ooc: out-of-core sort of " + std::to_string(n) + " pairs needs an arena of at least " +
                            std::to_string(smallest_need) + " bytes (" + format_bytes(smallest_need) + "), given " +
                            std::to_string(capacity) + " bytes (" + format_bytes(capacity) + ")");
  }

  OutOfCoreSorter(Arena& arena, const OutOfCoreSortConfig& config) : arena_(arena), config_(config) {}

  OutOfCoreSortStats sort(Key* keys, Value* values, std::uint64_t n, Key* scratch_keys, Value* scratch_values) {
    OutOfCoreSortStats stats;
    stats.pairs = n;
    if (n == 0) return stats;
    if (config_.values_are_positions) {
      if constexpr (!std::is_integral_v<Value>)
        throw std::invalid_argument("ooc: out-of-core sort: values_are_positions needs integer values");
      else if (std::uint64_t(n - 1) > std::uint64_t(std::numeric_limits<Value>::max()))
        throw std::invalid_argument("ooc: out-of-core sort: " + std::to_string(n) +
                                    " positions do not fit the value type");
    }
    const TrafficCounts before = arena_.traffic().total();
    // The plan must hold with what is free now, whatever else the caller keeps in the arena.
    const SortPlan p = plan(n, arena_.free_bytes(), config_);
    stride_ = p.stride;
    stats.bucket_pairs = p.bucket_pairs;
    stats.sample_stride = std::uint32_t(p.stride);
    stats.buckets = blocks_for(n, p.bucket_pairs);
    while ((std::uint64_t(1) << stats.merge_levels) < stats.buckets) ++stats.merge_levels;

    // An arena that holds the pairs twice beside a bucket sort keeps the runs between
    // levels: each pair is uploaded and downloaded once, and no level waits on transfers.
    if (stats.buckets > 1 && resident_bytes(n, p.bucket_pairs) <= arena_.largest_free_block()) {
      sort_resident(keys, values, n, p.bucket_pairs, stats);
      stats.traffic = arena_.traffic().total() - before;
      return stats;
    }

    ArenaScope<Device> scope(arena_);
    samples_ = scope.template allocate<Key>(blocks_for(n, stride_) + 1, "sort.samples");
    // The levels write the scratch whole: mapped first, in parallel (`touch_host_pages`).
    if (stats.merge_levels > 0) {
      touch_host_pages(scratch_keys, n * sizeof(Key));
      touch_host_pages(scratch_values, n * sizeof(Value));
    }
    // Ping-pong between the caller's arrays and the scratch so that the last level writes
    // the caller's arrays: the buckets go to the caller's arrays after an even number of
    // levels, to the scratch after an odd one.
    Key* src_keys = keys;
    Value* src_values = values;
    Key* dst_keys = scratch_keys;
    Value* dst_values = scratch_values;
    if (stats.merge_levels % 2 == 0) {
      std::swap(src_keys, dst_keys);
      std::swap(src_values, dst_values);
    }

    // Buckets: each sorted in-core (uploaded and downloaded, or where it lies), its
    // samples taken.
    auto start = std::chrono::steady_clock::now();
    sort_buckets(keys, values, dst_keys, dst_values, n, p.bucket_pairs, stats);
    stats.bucket_seconds = seconds_since(start);
    std::swap(src_keys, dst_keys);
    std::swap(src_values, dst_values);

    // Merge levels: runs of width w merge pairwise into runs of 2w.
    start = std::chrono::steady_clock::now();
    for (std::uint64_t width = p.bucket_pairs; width < n; width *= 2) {
      for (std::uint64_t first = 0; first < n; first += 2 * width) {
        const std::uint64_t left_count = std::min(width, n - first);
        const std::uint64_t right_count = std::min(width, n - first - left_count);
        if (right_count == 0) {
          // The last run has no partner at this level: it stays as it is.
          std::memcpy(dst_keys + first, src_keys + first, left_count * sizeof(Key));
          std::memcpy(dst_values + first, src_values + first, left_count * sizeof(Value));
          continue;
        }
        merge_runs(src_keys + first, src_values + first, left_count, right_count, dst_keys + first,
                   dst_values + first, first, stats);
      }
      std::swap(src_keys, dst_keys);
      std::swap(src_values, dst_values);
    }
    stats.merge_seconds = seconds_since(start);
    OOC_ASSERT(src_keys == keys);
    stats.traffic = arena_.traffic().total() - before;
    return stats;
  }

 private:
  static double seconds_since(std::chrono::steady_clock::time_point start) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }

  void extract_samples(DeviceSpan<Key> keys, std::uint64_t count, std::uint64_t first_position) {
    const std::uint64_t first_sample = (first_position + stride_ - 1) / stride_;
    const std::uint64_t end_sample = (first_position + count + stride_ - 1) / stride_;
    if (end_sample <= first_sample) return;
    arena_.device().launch("sort.extract_samples",
                           blocks_for(end_sample - first_sample, ExtractSamplesKernel<Key>::block_threads),
                           ExtractSamplesKernel<Key>{keys.data, count, first_position, stride_, samples_.data});
  }

  void sort_buckets(const Key* in_keys, const Value* in_values, Key* out_keys, Value* out_values, std::uint64_t n,
                    std::uint64_t bucket_pairs, OutOfCoreSortStats& stats) {
    auto device = arena_.counted_device("sort.bucket_sort");
    ArenaScope<Device> scope(arena_);
    auto bucket_keys = scope.template allocate<Key>(bucket_pairs, "sort.bucket_keys");
    auto bucket_values = scope.template allocate<Value>(bucket_pairs, "sort.bucket_values");
    const std::size_t temp_bytes = device_radix_sort_temp_bytes<Key, Value>(bucket_pairs);
    auto temp = scope.template allocate<unsigned char>(temp_bytes, "sort.radix_temp");
    // A bucket that goes back where it came from is sorted where it lies when the device
    // reads and writes host memory (`DeviceArena::host_in_place`), the same upload and
    // downloads counted: in-core, the sort then copies nothing.
    const bool same_place = in_keys == out_keys && (config_.values_are_positions || in_values == out_values);
    for (std::uint64_t first = 0; first < n; first += bucket_pairs) {
      const std::uint64_t count = std::min(bucket_pairs, n - first);
      DeviceSpan<Key> keys{};
      DeviceSpan<Value> values{};
      if (same_place) keys = arena_.host_in_place(out_keys + first, count, "sort.bucket");
      if (keys.data != nullptr) {
        ++stats.in_place_buckets;
        if (config_.values_are_positions) {
          values = arena_.host_output(out_values + first, count, "sort.bucket");
          load_values(values, 0, in_values, first, count, "sort.bucket");
        } else {
          values = arena_.host_in_place(out_values + first, count, "sort.bucket");
        }
      } else {
        keys = bucket_keys.subspan(0, count);
        values = bucket_values.subspan(0, count);
        arena_.upload(keys, in_keys + first, "sort.bucket");
        load_values(values, 0, in_values, first, count, "sort.bucket");
      }
      device_radix_sort_pairs(device, keys.data, values.data, count, temp.data, temp_bytes);
      extract_samples(keys, count, first);
      if (keys.data == bucket_keys.data) {
        arena_.download(out_keys + first, keys, "sort.bucket");
        arena_.download(out_values + first, values, "sort.bucket");
      }
    }
  }

  /// The sort with every run in the arena: buckets uploaded and sorted in place, the
  /// levels merged by rank from one device array into the other, the result downloaded.
  /// The same buckets and merges as the out-of-core path, so the same (stable) order.
  void sort_resident(Key* keys, Value* values, std::uint64_t n, std::uint64_t bucket_pairs,
                     OutOfCoreSortStats& stats) {
    stats.resident = true;
    auto device = arena_.counted_device("sort.bucket_sort");
    ArenaScope<Device> scope(arena_);
    PairSpan runs = allocate_pairs(scope, n, "sort.resident_runs");
    PairSpan merged = allocate_pairs(scope, n, "sort.resident_merged");
    const std::size_t temp_bytes = device_radix_sort_temp_bytes<Key, Value>(bucket_pairs);
    auto temp = scope.template allocate<unsigned char>(temp_bytes, "sort.radix_temp");
    auto start = std::chrono::steady_clock::now();
    for (std::uint64_t first = 0; first < n; first += bucket_pairs) {
      const std::uint64_t count = std::min(bucket_pairs, n - first);
      arena_.upload(runs.keys, first, keys + first, count, "sort.merge");
      load_values(runs.values, first, values, first, count, "sort.merge");
      device_radix_sort_pairs(device, runs.keys.data + first, runs.values.data + first, count, temp.data,
                              temp_bytes);
    }
    stats.bucket_seconds = seconds_since(start);
    start = std::chrono::steady_clock::now();
    Device& raw = arena_.device();
    for (std::uint64_t width = bucket_pairs; width < n; width *= 2) {
      for (std::uint64_t first = 0; first < n; first += 2 * width) {
        const std::uint64_t left_count = std::min(width, n - first);
        const std::uint64_t right_count = std::min(width, n - first - left_count);
        if (right_count == 0) {  // no partner at this level: the run moves over as it is
          raw.copy_on_device(merged.keys.data + first, runs.keys.data + first, left_count * sizeof(Key));
          raw.copy_on_device(merged.values.data + first, runs.values.data + first, left_count * sizeof(Value));
          continue;
        }
        merge_by_rank(raw, runs.keys.data + first, runs.values.data + first, left_count,
                      runs.keys.data + first + left_count, runs.values.data + first + left_count, right_count,
                      merged.keys.data + first, merged.values.data + first, "sort.merge_resident");
        ++stats.in_core_merges;
      }
      std::swap(runs, merged);
    }
    arena_.download(keys, runs.keys, 0, n, "sort.result");
    arena_.download(values, runs.values, 0, n, "sort.result");
    stats.merge_seconds = seconds_since(start);
  }

  /// One merged sample as the host plans rounds with it: where it is in its own run, and
  /// the last position its rank in the other run can take (the end of its sub-array).
  struct Boundary {
    bool from_right = false;
    std::uint64_t own = 0;         ///< Its position in its own run (exact).
    std::uint64_t other_first = 0; ///< First position its rank in the other run can take.
    std::uint64_t other_last = 0;  ///< Last position its rank in the other run can take.
    std::uint64_t left_max() const { return from_right ? other_last : own; }
    std::uint64_t right_max() const { return from_right ? own : other_last; }
  };

  /// Samples of both runs merged (Figure 3: S_L ∪ S_R with R_L ∪ R_R), LF and its scan
  /// PLSA (PRSA = i - PLSA), brought to the host as the boundaries of the rounds.
  std::vector<Boundary> plan_boundaries(std::uint64_t first, std::uint64_t left_count,
                                        std::uint64_t right_count) {
    auto device = arena_.counted_device("sort.plan");
    const std::uint64_t kl = blocks_for(left_count, stride_), kr = blocks_for(right_count, stride_), k = kl + kr;
    ArenaScope<Device> scope(arena_);
    auto left_samples = scope.template allocate<Key>(kl, "sort.plan");
    auto right_samples = scope.template allocate<Key>(kr, "sort.plan");
    auto left_origins = scope.template allocate<std::uint32_t>(kl, "sort.plan");
    auto right_origins = scope.template allocate<std::uint32_t>(kr, "sort.plan");
    auto merged_keys = scope.template allocate<Key>(k, "sort.plan");
    auto merged_origins = scope.template allocate<std::uint32_t>(k, "sort.plan");
    auto left_flags = scope.template allocate<std::uint32_t>(k, "sort.plan");
    auto left_before = scope.template allocate<std::uint32_t>(k, "sort.plan");
    const std::size_t scan_bytes = device_scan_temp_bytes<std::uint32_t>(k);
    auto scan_temp = scope.template allocate<unsigned char>(scan_bytes, "sort.plan");

    // Both runs start at multiples of the stride, so their samples are slices of the
    // array-wide samples kept in the arena.
    device.copy_on_device(left_samples.data, samples_.data + first / stride_, kl * sizeof(Key));
    device.copy_on_device(right_samples.data, samples_.data + (first + left_count) / stride_, kr * sizeof(Key));
    device.launch("sort.number_samples", blocks_for(kl, NumberSamplesKernel::block_threads),
                  NumberSamplesKernel{left_origins.data, kl, 0u});
    device.launch("sort.number_samples", blocks_for(kr, NumberSamplesKernel::block_threads),
                  NumberSamplesKernel{right_origins.data, kr, sample_from_right});
    merge_by_rank(device, left_samples.data, left_origins.data, kl, right_samples.data, right_origins.data, kr,
                  merged_keys.data, merged_origins.data, "sort.merge_samples");
    device.launch("sort.left_flags", blocks_for(k, LeftFlagsKernel::block_threads),
                  LeftFlagsKernel{merged_origins.data, left_flags.data, k});
    device_exclusive_sum(device, left_flags.data, left_before.data, k, scan_temp.data, scan_bytes);

    std::vector<std::uint32_t> origins(k), plsa(k);
    arena_.download(origins.data(), merged_origins, "sort.plan");
    arena_.download(plsa.data(), left_before, "sort.plan");

    std::vector<Boundary> boundaries(k + 1);
    for (std::uint64_t i = 0; i < k; ++i) {
      Boundary& b = boundaries[i];
      b.from_right = (origins[i] & sample_from_right) != 0;
      b.own = std::uint64_t(origins[i] & ~sample_from_right) * stride_;
      // PLSA / PRSA: samples of the other run before this one; its rank lies after the
      // last of them and no later than the next one.
      const std::uint64_t other_before = b.from_right ? plsa[i] : i - plsa[i];
      const std::uint64_t other_count = b.from_right ? left_count : right_count;
      b.other_first = other_before == 0 ? 0 : (other_before - 1) * stride_ + 1;
      b.other_last = std::min(other_before * stride_, other_count);
    }
    boundaries[k] = {false, left_count, right_count, right_count};  // the end of both runs
    return boundaries;
  }

  void merge_runs(const Key* keys, const Value* values, std::uint64_t left_count, std::uint64_t right_count,
                  Key* out_keys, Value* out_values, std::uint64_t first, OutOfCoreSortStats& stats) {
    Device& device = arena_.device();
    const std::uint64_t total = left_count + right_count;
    const Key* right_keys = keys + left_count;
    const Value* right_values = values + left_count;

    // In-core when both runs and the output fit at once (Figure 2); else sampled rounds.
    const std::uint64_t free = arena_.largest_free_block();
    const bool in_core = round_bytes(total) <= free;
    std::vector<Boundary> boundaries;
    std::uint64_t budget = total;
    if (in_core) {
      boundaries.push_back({false, left_count, right_count, right_count});
      ++stats.in_core_merges;
    } else {
      boundaries = plan_boundaries(first, left_count, right_count);
      ++stats.sampled_merges;
      // The largest rounds that fit what is free now.
      std::uint64_t lo = 0, hi = total;
      const std::uint64_t room = arena_.largest_free_block();
      while (lo < hi) {
        const std::uint64_t mid = lo + (hi - lo + 1) / 2;
        if (round_bytes(mid) <= room)
          lo = mid;
        else
          hi = mid - 1;
      }
      budget = lo;
      if (config_.round_pairs != 0) budget = std::min(budget, std::max<std::uint64_t>(config_.round_pairs, 4 * stride_));
      if (budget < 4 * stride_) {
        const std::uint64_t need = arena_.used() + round_bytes(4 * stride_);
        throw SortArenaTooSmall("ooc: out-of-core sort: a sampled merge round needs an arena of at least " +
                                std::to_string(need) + " bytes (" + format_bytes(need) + "), given " +
                                std::to_string(arena_.capacity()) + " bytes");
      }
    }

    ArenaScope<Device> scope(arena_);
    // A round's left range at the front of `in`, its right range right after it.
    auto in = allocate_pairs(scope, budget, "sort.merge_in");
    auto out = allocate_pairs(scope, budget, "sort.merge_out");
    auto rank = scope.template allocate<std::uint64_t>(1, "sort.rank");

    // Exact start of the current round in both runs, how far each run is in-core.
    std::uint64_t left_at = 0, right_at = 0, left_loaded = 0, right_loaded = 0;
    std::size_t next = 0;
    while (left_at < left_count || right_at < right_count) {
      // The farthest boundary whose bounded ranges fit this round's budget.
      std::size_t z = next;
      OOC_ASSERT(z < boundaries.size());
      auto span_of = [&](std::size_t j) {
        return (boundaries[j].left_max() - left_at) + (boundaries[j].right_max() - right_at);
      };
      OOC_ASSERT(span_of(z) <= budget);  // a range holds at most 4b pairs, and budget >= 4b
      while (z + 1 < boundaries.size() && span_of(z + 1) <= budget) ++z;
      const Boundary& b = boundaries[z];

      // The tails the last round carried, from the output buffer (where they waited) to
      // the front of their ranges; then what the round needs past them is uploaded.
      const std::uint64_t left_end = b.left_max(), right_end = b.right_max();
      const std::uint64_t left_span = left_end - left_at, right_span = right_end - right_at;
      const std::uint64_t left_carried = left_loaded - left_at, right_carried = right_loaded - right_at;
      const PairSpan right_in = in.subspan(left_span, right_span);
      move_pairs(in, 0, out, 0, left_carried);
      move_pairs(right_in, 0, out, left_carried, right_carried);
      upload_pairs(in, left_carried, keys + left_loaded, values + left_loaded, left_end - left_loaded);
      upload_pairs(right_in, right_carried, right_keys + right_loaded, right_values + right_loaded,
                   right_end - right_loaded);
      left_loaded = left_end;
      right_loaded = right_end;

      // The boundary's exact rank in the other run, searched in its in-core sub-array.
      std::uint64_t left_stop = b.left_max(), right_stop = b.right_max();
      if (z + 1 < boundaries.size()) {
        const bool from_right = b.from_right;
        const std::uint64_t other_at = from_right ? left_at : right_at;
        const std::uint64_t search_first = std::max(b.other_first, other_at);
        const Key key = from_right ? right_keys[b.own] : keys[b.own];
        const PairSpan& other = from_right ? in : right_in;
        device.launch("sort.boundary_rank", 1,
                      BoundaryRankKernel<Key>{other.keys.data + (search_first - other_at), b.other_last - search_first,
                                              key, from_right ? 1u : 0u, search_first, rank.data});
        std::uint64_t exact = 0;
        arena_.download(&exact, rank, "sort.rank");
        (from_right ? left_stop : right_stop) = exact;
      }

      // Merge the round's ranges and write them at the offset their ranks give.
      const std::uint64_t nl = left_stop - left_at, nr = right_stop - right_at;
      merge_by_rank(device, in.keys.data, in.values.data, nl, right_in.keys.data, right_in.values.data, nr,
                    out.keys.data, out.values.data, "sort.merge_range");
      extract_samples(out.keys, nl + nr, first + left_at + right_at);
      arena_.download(out_keys + left_at + right_at, out.keys, 0, nl + nr, "sort.merge");
      arena_.download(out_values + left_at + right_at, out.values, 0, nl + nr, "sort.merge");
      if (!in_core) ++stats.sampled_rounds;

      // What was loaded past the exact boundary waits in the output buffer, now
      // downloaded, for the next round (under b keys a run).
      OOC_ASSERT(left_loaded - left_stop + right_loaded - right_stop <= budget);
      move_pairs(out, 0, in, nl, left_loaded - left_stop);
      move_pairs(out, left_loaded - left_stop, right_in, nr, right_loaded - right_stop);
      left_at = left_stop;
      right_at = right_stop;
      next = z + 1;
    }
  }

  struct PairSpan {
    DeviceSpan<Key> keys;
    DeviceSpan<Value> values;
    /// Pairs [offset, offset + count) of this span.
    PairSpan subspan(std::uint64_t offset, std::uint64_t count) const {
      return {keys.subspan(offset, count), values.subspan(offset, count)};
    }
  };
  static PairSpan allocate_pairs(ArenaScope<Device>& scope, std::uint64_t count, const char* label) {
    PairSpan s;
    s.keys = scope.template allocate<Key>(count, label);
    s.values = scope.template allocate<Value>(count, label);
    return s;
  }
  /// The values of the input's pairs [first, first + count) (`values`: the host's input
  /// array) into `dst` from `offset`: uploaded, or numbered on the device when they are
  /// the positions (then `values` is not read).
  void load_values(DeviceSpan<Value> dst, std::uint64_t offset, const Value* values, std::uint64_t first,
                   std::uint64_t count, const char* label) {
    if (!config_.values_are_positions) {
      arena_.upload(dst, offset, values + first, count, label);
      return;
    }
    OOC_ASSERT(offset + count <= dst.size);
    if constexpr (std::is_integral_v<Value>)  // (`sort` refused other types)
      arena_.device().launch("sort.number_pairs", blocks_for(count, NumberPairsKernel<Value>::block_threads),
                             NumberPairsKernel<Value>{dst.data + offset, count, first});
  }
  void upload_pairs(const PairSpan& dst, std::uint64_t offset, const Key* keys, const Value* values,
                    std::uint64_t count) {
    arena_.upload(dst.keys, offset, keys, count, "sort.merge");
    arena_.upload(dst.values, offset, values, count, "sort.merge");
  }
  /// Copies `count` pairs from `src` at `src_offset` to `dst` at `dst_offset` within device
  /// memory; the two never overlap (as cudaMemcpy requires): they lie in different buffers.
  void move_pairs(const PairSpan& dst, std::uint64_t dst_offset, const PairSpan& src, std::uint64_t src_offset,
                  std::uint64_t count) {
    if (count == 0) return;
    OOC_ASSERT(dst_offset + count <= dst.keys.size && src_offset + count <= src.keys.size);
    Device& device = arena_.device();
    device.copy_on_device(dst.keys.data + dst_offset, src.keys.data + src_offset, count * sizeof(Key));
    device.copy_on_device(dst.values.data + dst_offset, src.values.data + src_offset, count * sizeof(Value));
  }

  Arena& arena_;
  OutOfCoreSortConfig config_;
  std::uint64_t stride_ = 0;
  DeviceSpan<Key> samples_;
};

}  // namespace detail

/// Sorts the host pairs (keys[i], values[i]), i < n, by key, stably, through `arena`;
/// `scratch_keys` and `scratch_values` are host arrays of n elements the sort uses as the
/// other side of its ping-pong (their contents are lost). Key: std::uint32_t or
/// std::uint64_t. Throws SortArenaTooSmall, naming the least capacity, when the arena's
/// free bytes cannot hold one step.
template <class Device, class Key, class Value>
OutOfCoreSortStats out_of_core_sort(DeviceArena<Device>& arena, Key* keys, Value* values, std::uint64_t n,
                                    Key* scratch_keys, Value* scratch_values, const OutOfCoreSortConfig& config = {}) {
  return detail::OutOfCoreSorter<Device, Key, Value>(arena, config).sort(keys, values, n, scratch_keys,
                                                                         scratch_values);
}

/// The least arena capacity with which `out_of_core_sort` of n pairs succeeds under
/// `config` (its sample stride lowered as far as needed).
template <class Device, class Key, class Value>
std::uint64_t out_of_core_sort_min_arena_bytes(std::uint64_t n, const OutOfCoreSortConfig& config = {}) {
  using Sorter = detail::OutOfCoreSorter<Device, Key, Value>;
  std::uint64_t best = UINT64_MAX;
  for (std::uint64_t stride = config.sample_stride; stride >= 1; stride /= 2)
    best = std::min(best, Sorter::min_bytes(n, stride));
  return best;
}

}  // namespace ooc
