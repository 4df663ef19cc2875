/// \file
/// Device-wide stable radix sort of key-value pairs (32- or 64-bit unsigned keys, any
/// trivially copyable value), 8-bit digits, over the key bits [begin_bit, end_bit). The
/// in-core sort of the paper's buckets (§5.1) and of every bucket merge.
///
/// First `radix_sort.varying` ORs every key's difference from the first key: digits in
/// which no key differs are no passes at all (60-bit Morton codes in 64-bit words, small
/// ranges), and the most significant varying digit is known. Then one of two paths:
///
/// MSD path, when the buckets of the 8 bits that end at the highest varying bit (with
/// fewer keys, of the top digit's varying bits alone: `radix_msd_partition_shift`) are
/// large enough on average to pay for a block each and the largest fits a share of the
/// device's cache (`radix_sort.largest` reads the largest back): one memory pass (the LSD
/// pass below, by those bits) partitions the items stably into up to 256 buckets, then
/// `radix_sort.buckets` sorts each bucket by the bits below, one block a bucket, with
/// passes that stay in the cache (random 64-bit keys: one pass through memory instead of
/// eight).
///
/// LSD path otherwise (small inputs, skewed keys): a pass a varying digit, each three
/// launches, as in Merrill and Grimshaw, "High Performance and Scalable Radix Sorting"
/// (2011), not the one-sweep decoupled look-back (which needs blocks to wait on one
/// another, a forward-progress guarantee the CPU back end does not give):
///  1. `radix_sort.upsweep`: every thread of every tile counts the digits of its run; the
///     tile's sums go into a digit-major histogram `[256][tiles]`, so that an exclusive
///     scan of it gives, for digit d and tile b, the first output slot of the items of
///     digit d in tile b, and the per-thread counts are kept for the downsweep, which
///     then need not count again;
///  2. `scan.*`: the device exclusive scan of that histogram;
///  3. `radix_sort.downsweep`: every tile ranks its items in thread order (per-thread
///     digit counters in shared storage, scanned across threads per digit, then across
///     digits), so items of equal digit keep their order: the pass is stable, and so is the
///     sort. The tile is first sorted locally in shared storage, then each digit's run is
///     written to its slots in one stretch (CUB's local exchange): on the CPU this keeps
///     the writes of a tile to 256 sequential runs instead of a scatter, which measured
///     faster there. Each thread copies the runs of its own digits (a CUDA back end that
///     wants coalesced stores would stride the copy over the block instead).
/// Passes ping-pong between the caller's arrays and a double buffer in `temp`; the result
/// always ends in the caller's arrays. Both paths are stable, so the result is the one
/// stable order whatever the path, the device or its thread count.
#pragma once

#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "ooc/config.hpp"
#include "ooc/device/block_radix_sort.hpp"
#include "ooc/device/block_reduce.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/temp_storage.hpp"

namespace ooc {

namespace detail {

/// The value type of a keys-only sort.
struct NoValue {};

/// Items each radix thread owns, a contiguous run ranked in order (stability): the most
/// whose staged tile fits the shared storage, 16K items a tile for 12-byte pairs. Long
/// tiles give long digit runs, so that the output writes stream.
template <class Key, class Value>
inline constexpr std::uint32_t radix_items_per_thread = sizeof(Key) + sizeof(Value) <= 12 ? 1024 : 512;
/// Items of one radix tile (one block).
template <class Key, class Value>
inline constexpr std::uint64_t radix_tile_items =
    std::uint64_t(radix_block_threads) * radix_items_per_thread<Key, Value>;
static_assert(radix_tile_items<std::uint64_t, std::uint64_t> <= 0xFFFFu, "per-thread digit counters are 16-bit");

/// First and one-past-last item of thread t of the tile that starts at `base`.
template <std::uint32_t Items>
OOC_HD inline void radix_run(std::uint64_t base, std::uint32_t t, std::uint64_t n, std::uint64_t& begin,
                             std::uint64_t& end) {
  begin = base + std::uint64_t(t) * Items;
  end = begin + Items < n ? begin + Items : n;
}

/// Pass 1: the digit histogram of every tile, digit-major: histogram[d * tiles + tile],
/// and every thread's digit counts (thread_counts[(tile * threads + t) * 256 + d]), which
/// the downsweep reads back instead of reading and counting its keys once more.
template <class Key, class Value>
struct RadixUpsweepKernel {
  static constexpr std::uint32_t items_per_thread = radix_items_per_thread<Key, Value>;
  static constexpr std::uint64_t tile_items = radix_tile_items<Key, Value>;
  static constexpr std::uint32_t block_threads = radix_block_threads;
  static constexpr std::uint32_t digits_per_thread = radix_digits / radix_block_threads;
  struct Shared {
    std::uint16_t counts[radix_block_threads][radix_digits];  ///< Per thread and digit.
  };
  const Key* keys;
  std::uint64_t n;
  std::uint32_t shift;
  Key mask;
  std::uint32_t* histogram;
  std::uint16_t* thread_counts;  ///< Out: counts[tile][thread][digit], for the downsweep.

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t base = std::uint64_t(block.index()) * tile_items;
    const std::uint64_t tiles = block.grid_blocks();
    block.phase([&](std::uint32_t t) {
      const Key* const in = keys;  // in locals: the compiler cannot prove the stores leave the fields alone
      const std::uint32_t s = shift;
      const Key m = mask;
      std::uint16_t* mine = shared.counts[t];
      for (std::uint32_t d = 0; d < radix_digits; ++d) mine[d] = 0;
      std::uint64_t begin, end;
      radix_run<items_per_thread>(base, t, n, begin, end);
      for (std::uint64_t i = begin; i < end; ++i) ++mine[std::uint32_t((in[i] >> s) & m)];
      std::uint16_t* out = thread_counts + (std::uint64_t(block.index()) * radix_block_threads + t) * radix_digits;
      for (std::uint32_t d = 0; d < radix_digits; ++d) out[d] = mine[d];
    });
    block.phase([&](std::uint32_t t) {
      for (std::uint32_t d = t * digits_per_thread; d < (t + 1) * digits_per_thread; ++d) {
        std::uint32_t sum = 0;
        for (std::uint32_t u = 0; u < radix_block_threads; ++u) sum += shared.counts[u][d];
        histogram[std::uint64_t(d) * tiles + block.index()] = sum;
      }
    });
  }
};

/// Before any pass: the key bits that vary, OR over the tile of (key ^ keys[0]), one word
/// a tile (`words[tile]`), so that digits no key differs in are never sorted by and the
/// most significant digit that varies is known before the first pass.
template <class Key>
struct RadixVaryingBitsKernel {
  static constexpr std::uint32_t block_threads = radix_block_threads;
  static constexpr std::uint32_t items_per_thread = 1024;
  static constexpr std::uint64_t tile_items = std::uint64_t(block_threads) * items_per_thread;
  struct Shared {
    BlockReduceStorage<Key, radix_block_threads> reduce;
  };
  const Key* keys;
  std::uint64_t n;
  Key* words;

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t base = std::uint64_t(block.index()) * tile_items;
    block.phase([&](std::uint32_t t) {
      const Key* const in = keys;
      const Key first = in[0];
      std::uint64_t begin, end;
      radix_run<items_per_thread>(base, t, n, begin, end);
      Key varying = 0;
      for (std::uint64_t i = begin; i < end; ++i) varying |= Key(in[i] ^ first);
      shared.reduce.items[t] = varying;
    });
    const Key all = block_reduce(block, shared.reduce, BitOr{});
    block.phase([&](std::uint32_t t) {
      if (t == 0) words[block.index()] = all;
    });
  }
};

/// The OR of the varying-bits kernel's tile words into `*out`; one block.
template <class Key>
struct RadixVaryingReduceKernel {
  static constexpr std::uint32_t block_threads = radix_digits;
  struct Shared {
    BlockReduceStorage<Key, radix_digits> reduce;
  };
  const Key* words;
  std::uint64_t count;
  Key* out;

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t t) {
      Key varying = 0;
      for (std::uint64_t i = t; i < count; i += block_threads) varying |= words[i];
      shared.reduce.items[t] = varying;
    });
    const Key all = block_reduce(block, shared.reduce, BitOr{});
    block.phase([&](std::uint32_t t) {
      if (t == 0) *out = all;
    });
  }
};

/// Between passes 2 and 3 of the MSD path's partition digit: `*largest` = the most items
/// one digit value holds (the largest bucket the partition by that digit would make),
/// from the scanned histogram; one block of 256 threads, one per digit.
struct RadixLargestDigitKernel {
  static constexpr std::uint32_t block_threads = radix_digits;
  struct Shared {
    BlockReduceStorage<std::uint32_t, radix_digits> reduce;
  };
  const std::uint32_t* scanned;
  std::uint64_t tiles;
  std::uint64_t n;
  std::uint32_t* largest;

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t d) {
      const std::uint64_t first = scanned[std::uint64_t(d) * tiles];
      const std::uint64_t next = d + 1 < radix_digits ? scanned[std::uint64_t(d + 1) * tiles] : n;
      shared.reduce.items[d] = std::uint32_t(next - first);
    });
    const std::uint32_t most = block_reduce(block, shared.reduce, Max{});
    block.phase([&](std::uint32_t t) {
      if (t == 0) *largest = most;
    });
  }
};

/// Pass 3: ranks every tile's items in thread order, sorts the tile locally in shared
/// storage, and writes each digit's run to its slots.
template <class Key, class Value>
struct RadixDownsweepKernel {
  static constexpr std::uint32_t items_per_thread = radix_items_per_thread<Key, Value>;
  static constexpr std::uint64_t tile_items = radix_tile_items<Key, Value>;
  static constexpr std::uint32_t block_threads = radix_block_threads;
  static constexpr std::uint32_t digits_per_thread = radix_digits / radix_block_threads;
  struct Shared {
    std::uint16_t rank[radix_block_threads][radix_digits];  ///< Per thread and digit: count, then first rank.
    std::uint32_t digit_start[radix_digits];  ///< Per digit: its count, then its first index in the sorted tile.
    std::uint32_t slot_base[radix_digits];    ///< Per digit: output slot of sorted-tile index 0 (mod 2^32).
    BlockScanStorage<std::uint32_t, radix_block_threads> scan;  ///< Digit counts of each thread's digits.
    Key staged_keys[tile_items];      ///< The tile, sorted by the digit.
    Value staged_values[tile_items];  ///< Its values.
  };
  const Key* keys_in;
  const Value* values_in;  ///< Null for a keys-only sort.
  Key* keys_out;
  Value* values_out;
  std::uint64_t n;
  std::uint32_t shift;
  Key mask;
  const std::uint32_t* scanned;  ///< The exclusive scan of the upsweep's histogram.
  const std::uint16_t* thread_counts;  ///< The upsweep's per-thread digit counts.
  bool streaming;  ///< Write the runs with streaming stores (the pass's data exceeds the device's cache).

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t base = std::uint64_t(block.index()) * tile_items;
    const std::uint64_t tiles = block.grid_blocks();
    const std::uint32_t tile_count = std::uint32_t(n - base < tile_items ? n - base : tile_items);
    // Step 1: each thread's digit counts of its own run, as the upsweep counted them (a
    // 512-byte row instead of a pass over 1024 keys). (The phases below copy the fields
    // they stream over to locals: the compiler cannot prove that the stores to shared or
    // output memory leave the kernel object alone, and reloaded them after every store.)
    block.phase([&](std::uint32_t t) {
      const std::uint16_t* in = thread_counts + (std::uint64_t(block.index()) * radix_block_threads + t) * radix_digits;
      std::uint16_t* mine = shared.rank[t];
      for (std::uint32_t d = 0; d < radix_digits; ++d) mine[d] = in[d];
    });
    // Step 2: per digit, an exclusive scan of the counts across threads (in thread order)
    // gives each thread's first rank among the tile's items of that digit. Thread t owns
    // adjacent digits, so that its walk down the threads' rows reads whole cache lines.
    block.phase([&](std::uint32_t t) {
      const std::uint32_t first = t * digits_per_thread;
      std::uint32_t running[digits_per_thread] = {};
      for (std::uint32_t u = 0; u < radix_block_threads; ++u) {
        std::uint16_t* row = shared.rank[u] + first;
        for (std::uint32_t k = 0; k < digits_per_thread; ++k) {
          const std::uint32_t c = row[k];
          row[k] = std::uint16_t(running[k]);
          running[k] += c;
        }
      }
      std::uint32_t sum = 0;
      for (std::uint32_t k = 0; k < digits_per_thread; ++k) {
        shared.digit_start[first + k] = running[k];
        sum += running[k];
      }
      shared.scan.items[t] = sum;
    });
    // Step 3: an exclusive scan over digits gives each digit's start in the sorted tile.
    block_exclusive_scan(block, shared.scan, Plus{}, 0u);
    block.phase([&](std::uint32_t t) {
      const std::uint32_t first = t * digits_per_thread;
      std::uint32_t start = shared.scan.items[t];
      for (std::uint32_t k = 0; k < digits_per_thread; ++k) {
        const std::uint32_t d = first + k;
        const std::uint32_t count = shared.digit_start[d];
        shared.digit_start[d] = start;
        shared.slot_base[d] = scanned[std::uint64_t(d) * tiles + block.index()] - start;
        start += count;
      }
    });
    // Step 4: each thread moves its run, in order, to its ranks in the sorted tile.
    block.phase([&](std::uint32_t t) {
      const Key* const in = keys_in;
      const Value* const in_values = values_in;
      const std::uint32_t s = shift;
      const Key m = mask;
      std::uint16_t* mine = shared.rank[t];
      // The thread's first slot of each digit in the sorted tile (< 2^16), so that
      // ranking an item is one load and one store.
      for (std::uint32_t d = 0; d < radix_digits; ++d) mine[d] = std::uint16_t(mine[d] + shared.digit_start[d]);
      std::uint64_t begin, end;
      radix_run<items_per_thread>(base, t, n, begin, end);
      if (in_values != nullptr) {
        for (std::uint64_t i = begin; i < end; ++i) {
          const Key k = in[i];
          const std::uint32_t d = std::uint32_t((k >> s) & m);
          const std::uint32_t local = mine[d]++;
          shared.staged_keys[local] = k;
          shared.staged_values[local] = in_values[i];
        }
      } else {
        for (std::uint64_t i = begin; i < end; ++i) {
          const Key k = in[i];
          const std::uint32_t d = std::uint32_t((k >> s) & m);
          shared.staged_keys[mine[d]++] = k;
        }
      }
    });
    // Step 5: the sorted tile goes out, each digit's run to consecutive slots: thread t
    // copies the runs of its digits, each a plain copy loop (no digit extraction or slot
    // lookup per item; 6-8 % faster on the CPU than one slot computed per item); with
    // streaming stores when the pass's data exceeds the device's cache, whose cached stores
    // would first read every line they write (5-8 % of a sort of 2^24 pairs), while a
    // sort that fits the cache is faster with its output kept there.
    block.phase([&](std::uint32_t t) {
      Key* const out = keys_out;
      Value* const out_values = values_out;
      const bool with_values = values_in != nullptr;
      const bool stream = streaming;
      for (std::uint32_t d = t * digits_per_thread; d < (t + 1) * digits_per_thread; ++d) {
        const std::uint32_t first = shared.digit_start[d];
        const std::uint32_t count = (d + 1 < radix_digits ? shared.digit_start[d + 1] : tile_count) - first;
        const std::uint32_t slot = shared.slot_base[d] + first;  // the run's first output slot
        if (stream) {
          block.copy_streaming(out + slot, shared.staged_keys + first, count);
          if (with_values) block.copy_streaming(out_values + slot, shared.staged_values + first, count);
        } else {
          for (std::uint32_t q = 0; q < count; ++q) out[slot + q] = shared.staged_keys[first + q];
          if (with_values)
            for (std::uint32_t q = 0; q < count; ++q) out_values[slot + q] = shared.staged_values[first + q];
        }
      }
    });
  }
};

/// The MSD path's second step: after one pass has partitioned the items by their top
/// varying bits (into `keys_alt`), block b sorts bucket b, the items of partition digit b,
/// by the bits below with `block_radix_sort` (block_radix_sort.hpp): a bucket
/// is small enough to stay in the cache (`radix_bucket_max_items`), so its passes read and
/// write the cache instead of memory, and need no launch, device scan or per-tile
/// histogram of their own. Every bucket ends in the caller's arrays.
template <class Key, class Value>
struct RadixBucketKernel {
  static constexpr std::uint32_t block_threads = radix_block_threads;
  using Shared = BlockRadixSortStorage<block_threads>;
  Key* keys;
  Value* values;  ///< Null for a keys-only sort.
  Key* keys_alt;
  Value* values_alt;
  std::uint64_t n;
  const std::uint32_t* scanned;  ///< The exclusive scan of the partition pass's histogram.
  std::uint64_t tiles;           ///< Tiles of that histogram.
  std::uint32_t begin_bit;       ///< Lowest key bit sorted by.
  std::uint32_t end_bit;         ///< The partition's lowest bit: the buckets sort the bits below.
  Key varying;                   ///< Key bits in which some keys differ.

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint32_t bucket = block.index();
    const std::uint64_t start = scanned[std::uint64_t(bucket) * tiles];
    const std::uint64_t end = bucket + 1 < radix_digits ? scanned[std::uint64_t(bucket + 1) * tiles] : n;
    block_radix_sort(block, shared, keys + start, values != nullptr ? values + start : nullptr, keys_alt + start,
                     values != nullptr ? values_alt + start : nullptr, std::uint32_t(end - start), true, begin_bit,
                     end_bit, varying);
  }
};

/// The value type the kernels stage: `NoValue` for a keys-only sort (`Value` = void).
template <class Value>
using RadixStagedValue = std::conditional_t<std::is_void_v<Value>, NoValue, Value>;

/// Tiles of a radix sort of n items.
template <class Key, class Value>
constexpr std::uint64_t radix_tiles(std::uint64_t n) {
  return blocks_for(n, radix_tile_items<Key, RadixStagedValue<Value>>);
}

}  // namespace detail

/// Most items one radix sort takes (output slots are 32-bit).
inline constexpr std::uint64_t radix_sort_max_items = 0xFFFFFFFFull;

/// Temporary bytes `device_radix_sort_pairs` needs for `n` pairs (`Value` = void for keys only).
template <class Key, class Value>
constexpr std::size_t device_radix_sort_temp_bytes(std::uint64_t n) {
  const std::uint64_t histogram = std::uint64_t(detail::radix_digits) * detail::radix_tiles<Key, Value>(n);
  std::size_t bytes = temp_alignment_slack + temp_array_bytes<Key>(n) + temp_array_bytes<std::uint32_t>(histogram) +
                      temp_array_bytes<std::uint16_t>(histogram * detail::radix_block_threads) +
                      temp_array_bytes<std::uint64_t>(2) + detail::tile_scan_levels_bytes<std::uint32_t>(histogram);
  if constexpr (!std::is_void_v<Value>) bytes += temp_array_bytes<Value>(n);
  return bytes;
}

namespace detail {

/// Fewest items the MSD path's buckets hold on average: below it a bucket's block spends
/// more on its per-pass digit counters than on its items, and the LSD passes (in the
/// cache anyway at such sizes) are faster (2^16 random pairs: 1.8 ms LSD, 2.2 ms MSD;
/// 2^17: 3.8 against 3.3 ms, one thread).
inline constexpr std::uint64_t radix_msd_min_bucket_items = 512;

/// The lowest bit of the MSD path's partition digit, or -1 for the LSD path, for n keys
/// whose highest varying bit is `top_bit`, in the digit that starts at `top_shift`, with
/// (`lower_digits`) or without varying digits below it: the 8 bits that end at `top_bit`
/// when they make 256 buckets of `radix_msd_min_bucket_items` on average; else the top
/// digit's varying bits alone when they make such buckets (fewer, and larger); else none.
/// (The 8 bits start above top_shift - 8, at or above the range's first bit, when there
/// is a varying digit below.)
inline int radix_msd_partition_shift(std::uint64_t n, int top_shift, int top_bit, bool lower_digits) {
  if (!lower_digits) return -1;
  if ((n >> radix_bits) >= radix_msd_min_bucket_items) return top_bit + 1 - int(radix_bits);
  if ((n >> (top_bit + 1 - top_shift)) >= radix_msd_min_bucket_items) return top_shift;
  return -1;
}

/// Largest bucket the MSD path sorts in one block: a bucket and its double buffer take at
/// most a quarter of the device's cache, so that the buckets two workers sort at once stay
/// there with room to spare (349K 12-byte pairs for a 32 MiB cache; buckets of 256K
/// pairs, 2^26 random keys, sorted 1.8x faster than by the LSD passes on one thread).
inline std::uint64_t radix_bucket_max_items(std::size_t cache_bytes, std::size_t pair_bytes) {
  return cache_bytes / (4 * 2 * pair_bytes);
}

template <class Device, class Key, class Value>
void radix_sort(Device& device, Key* keys, Value* values, std::uint64_t n, void* temp, std::size_t temp_bytes,
                int begin_bit, int end_bit, const char* name) {
  static_assert(std::is_same_v<Key, std::uint32_t> || std::is_same_v<Key, std::uint64_t>,
                "radix sort keys are 32- or 64-bit unsigned integers");
  static_assert(std::is_trivially_copyable_v<Value>, "radix sort values are plain data");
  static_assert(sizeof(Value) <= 8, "radix sort values are at most 8 bytes (the tile is staged in shared storage); "
                                    "sort indices and gather larger values");
  constexpr int key_bits = int(sizeof(Key) * 8);
  if (begin_bit < 0 || end_bit > key_bits || begin_bit > end_bit)
    throw std::invalid_argument(std::string("ooc: ") + name + ": bits [" + std::to_string(begin_bit) + ", " +
                                std::to_string(end_bit) + ") are not within a " + std::to_string(key_bits) +
                                "-bit key");
  if (n > radix_sort_max_items)
    throw std::length_error(std::string("ooc: ") + name + " sorts at most 2^32-1 items, asked for " +
                            std::to_string(n));
  constexpr bool typed_values = !std::is_same_v<Value, NoValue>;
  const std::size_t needed =
      typed_values ? device_radix_sort_temp_bytes<Key, Value>(n) : device_radix_sort_temp_bytes<Key, void>(n);
  const bool with_values = typed_values && values != nullptr;  // null values: sort the keys alone
  require_temp_bytes(name, needed, temp, temp_bytes);
  if (n <= 1 || begin_bit == end_bit) return;

  // Carve the double buffer, the histogram, the per-thread counts, the read-back words
  // and the histogram scan's levels. The varying-bits tile words use the per-thread
  // counts' room (a word a 16K keys, well inside), which no pass has filled yet.
  const std::uint64_t tiles = radix_tiles<Key, Value>(n);
  const std::uint64_t histogram_items = std::uint64_t(radix_digits) * tiles;
  TempCarver carver(temp);
  Key* keys_alt = carver.template take<Key>(n);
  Value* values_alt = typed_values ? carver.template take<Value>(n) : nullptr;
  if (!with_values) values_alt = nullptr;
  std::uint32_t* histogram = carver.template take<std::uint32_t>(histogram_items);
  std::uint16_t* thread_counts = carver.template take<std::uint16_t>(histogram_items * radix_block_threads);
  std::uint64_t* readback = carver.template take<std::uint64_t>(2);
  void* scan_temp = carver.rest();
  Key* varying_words = reinterpret_cast<Key*>(thread_counts);
  Key* varying_out = reinterpret_cast<Key*>(readback);
  std::uint32_t* largest_out = reinterpret_cast<std::uint32_t*>(readback + 1);

  // The key bits that vary (one read of the keys, one word back to the host): digits in
  // which no key differs are no passes at all (keys whose high digits are all equal:
  // Morton codes in wider words, small ranges, sorted runs of equal prefixes).
  const std::uint64_t varying_tiles = blocks_for(n, RadixVaryingBitsKernel<Key>::tile_items);
  device.launch("radix_sort.varying", varying_tiles, RadixVaryingBitsKernel<Key>{keys, n, varying_words});
  device.launch("radix_sort.varying_reduce", 1, RadixVaryingReduceKernel<Key>{varying_words, varying_tiles, varying_out});
  Key varying = 0;
  device.copy_to_host(&varying, varying_out, sizeof(varying));
  const Key range_mask = Key((end_bit - begin_bit == key_bits ? ~Key(0) : (Key(1) << (end_bit - begin_bit)) - 1)
                             << begin_bit);
  varying &= range_mask;
  if (varying == 0) return;  // every key has the same bits [begin_bit, end_bit)

  // The digits to sort by, least significant first.
  int shifts[key_bits / int(radix_bits) + 1];
  int digit_count = 0;
  for (int shift = begin_bit; shift < end_bit; shift += int(radix_bits))
    if (((varying >> shift) & Key(radix_digits - 1)) != 0) shifts[digit_count++] = shift;
  auto digit_mask = [&](int shift) {
    const int bits = end_bit - shift < int(radix_bits) ? end_bit - shift : int(radix_bits);
    return Key((Key(1) << bits) - 1);
  };

  const std::size_t pair_bytes = sizeof(Key) + (with_values ? sizeof(Value) : 0);
  const bool streaming = 2 * n * pair_bytes > device.cache_bytes();
  auto upsweep_and_scan = [&](const Key* src, int shift) {
    device.launch("radix_sort.upsweep", tiles,
                  RadixUpsweepKernel<Key, Value>{src, n, std::uint32_t(shift), digit_mask(shift), histogram,
                                                 thread_counts});
    tile_scan(device, histogram_items, LoadArray<std::uint32_t>{histogram}, StoreExclusive<std::uint32_t>{histogram},
              Plus{}, std::uint32_t(0), scan_temp, static_cast<std::uint32_t*>(nullptr),
              ScanLabels{"radix_sort.scan.reduce", "radix_sort.scan.downsweep", "radix_sort.scan.single"});
  };
  auto downsweep = [&](const Key* src, const Value* src_values, Key* dst, Value* dst_values, int shift) {
    device.launch("radix_sort.downsweep", tiles,
                  RadixDownsweepKernel<Key, Value>{src, src_values, dst, dst_values, n, std::uint32_t(shift),
                                                   digit_mask(shift), histogram, thread_counts, streaming});
  };

  // MSD path: one pass partitions by the 8 bits that end at the highest varying bit,
  // wherever they lie (stable), then each bucket is sorted by the bits below in the
  // cache, one block a bucket. Taken when the largest bucket fits the bound. Where the
  // top varying digit is partial, the buckets of its few varying bits alone would be
  // fewer and no fewer passes below; with clustered keys one of them can hold nearly
  // everything, and one block, one worker, sorts it: the out-of-core sort's buckets of
  // 180K Morton codes at an arena of 1/16 (4M triangles) put 87K-180K of them in one of
  // the 16 buckets by bits 56-59, and the bucket sorts ran 1.1x faster on 2 workers than
  // on 1; by bits 52-59 the sort stage took 121-154 ms against 141-179. (In-core, the
  // largest of those 16 had not fit at all, and the 256 by bits 52-59 did.) With too few
  // keys for 256 buckets of `radix_msd_min_bucket_items`, the top digit's own varying
  // bits partition. Skewed keys whose largest bucket does not fit take the LSD path,
  // having paid one extra upsweep for the look. A partition digit's bits above the top
  // varying one are equal in every key; the buckets sort the bits below it.
  const std::uint64_t bucket_max = radix_bucket_max_items(device.cache_bytes(), pair_bytes);
  auto partition_and_sort_buckets = [&](int shift) {
    upsweep_and_scan(keys, shift);
    device.launch("radix_sort.largest", 1, RadixLargestDigitKernel{histogram, tiles, n, largest_out});
    std::uint32_t largest = 0;
    device.copy_to_host(&largest, largest_out, sizeof(largest));
    if (largest > bucket_max) return false;
    downsweep(keys, with_values ? values : nullptr, keys_alt, values_alt, shift);
    device.launch("radix_sort.buckets", radix_digits,
                  RadixBucketKernel<Key, Value>{keys, with_values ? values : nullptr, keys_alt, values_alt, n, histogram,
                                                tiles, std::uint32_t(begin_bit), std::uint32_t(shift),
                                                Key(varying & ((Key(1) << shift) - 1))});
    return true;
  };
  const int top_shift = shifts[digit_count - 1];
  int top_bits = 0;
  while (top_bits < int(radix_bits) && (varying >> top_shift >> top_bits) != 0) ++top_bits;
  const int partition_shift = radix_msd_partition_shift(n, top_shift, top_shift + top_bits - 1, digit_count > 1);
  if (partition_shift >= 0 && partition_and_sort_buckets(partition_shift)) return;

  // LSD path: one pass a varying digit, ping-ponging between the caller's arrays and the
  // double buffer; the result always ends in the caller's arrays.
  Key* keys_src = keys;
  Value* values_src = with_values ? values : nullptr;
  Key* keys_dst = keys_alt;
  Value* values_dst = values_alt;
  for (int digit = 0; digit < digit_count; ++digit) {
    upsweep_and_scan(keys_src, shifts[digit]);
    downsweep(keys_src, values_src, keys_dst, values_dst, shifts[digit]);
    Key* k = keys_src;
    keys_src = keys_dst;
    keys_dst = k;
    Value* v = values_src;
    values_src = values_dst;
    values_dst = v;
  }
  if (keys_src != keys) {
    device.copy_on_device(keys, keys_src, std::size_t(n) * sizeof(Key));
    if (with_values) device.copy_on_device(values, values_src, std::size_t(n) * sizeof(Value));
  }
}

}  // namespace detail

/// Sorts the pairs (keys[i], values[i]), i < n, by the key bits [begin_bit, end_bit),
/// stably (pairs of equal digits keep their input order), in place in the caller's device
/// arrays. `Key` is std::uint32_t or std::uint64_t; `temp` holds
/// `device_radix_sort_temp_bytes<Key, Value>(n)` bytes, else std::invalid_argument; bad
/// bits raise std::invalid_argument, n > `radix_sort_max_items` std::length_error.
template <class Device, class Key, class Value>
void device_radix_sort_pairs(Device& device, Key* keys, Value* values, std::uint64_t n, void* temp,
                             std::size_t temp_bytes, int begin_bit = 0, int end_bit = int(sizeof(Key) * 8)) {
  detail::radix_sort(device, keys, values, n, temp, temp_bytes, begin_bit, end_bit, "device_radix_sort_pairs");
}

/// Sorts `keys[0..n)` by the bits [begin_bit, end_bit) (see `device_radix_sort_pairs`);
/// `temp` holds `device_radix_sort_temp_bytes<Key, void>(n)` bytes.
template <class Device, class Key>
void device_radix_sort_keys(Device& device, Key* keys, std::uint64_t n, void* temp, std::size_t temp_bytes,
                            int begin_bit = 0, int end_bit = int(sizeof(Key) * 8)) {
  detail::radix_sort(device, keys, static_cast<detail::NoValue*>(nullptr), n, temp, temp_bytes, begin_bit, end_bit,
                     "device_radix_sort_keys");
}

}  // namespace ooc
