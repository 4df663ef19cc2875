/// \file
/// Block-wide stable LSD radix sort of one run of key-value pairs that one block owns (a
/// bucket of the device sort's MSD path, a root's corners in stage 3a): 8-bit digits,
/// least significant first, each pass a count of every thread's share, a scan of the
/// counts across threads per digit and across digits, and a scatter of each thread's share
/// in order, so items of equal digits keep their order. The run and its double buffer are
/// meant to stay in the device's cache, so the passes need no launch, device scan or
/// per-tile histogram of their own.
///
/// The scatter also counts the next pass's digits, by the thread whose share each item
/// lands in (shares are a power of two long, so that thread is a shift): only the first
/// pass reads the run just to count it. Digits in which no key varies are skipped, and so
/// is a pass in which one digit holds the whole run (the identity).
#pragma once

#include <cstdint>
#include <type_traits>

#include "ooc/config.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/operators.hpp"

namespace ooc {

namespace detail {

/// Bits of one radix digit.
inline constexpr std::uint32_t radix_bits = 8;
/// Digit values of one pass.
inline constexpr std::uint32_t radix_digits = 1u << radix_bits;
/// Threads of a radix sort block.
inline constexpr std::uint32_t radix_block_threads = 16;
static_assert(radix_digits % radix_block_threads == 0, "every thread owns the same number of digits");
/// Log2 of the fewest items a thread's share holds (small runs use fewer threads, so that
/// the per-thread digit counters do not cost more than the items they count).
inline constexpr std::uint32_t radix_min_run_log = 10;

}  // namespace detail

/// Shared storage of `block_radix_sort` for a block of `BlockThreads` threads.
template <std::uint32_t BlockThreads>
struct BlockRadixSortStorage {
  static_assert(detail::radix_digits % BlockThreads == 0, "every thread owns the same number of digits");
  std::uint32_t rank[2][BlockThreads][detail::radix_digits];  ///< This pass's and the next pass's counts, per thread and digit.
  std::uint32_t digit_start[detail::radix_digits];  ///< Per digit: its count, then its first slot in the run.
  std::uint32_t one_digit[BlockThreads];            ///< Per thread: one of its digits holds the whole run.
  BlockScanStorage<std::uint32_t, BlockThreads> scan;  ///< Digit counts of each thread's digits.
};

/// Sorts the m pairs (keys[i], values[i]) stably by the key bits [begin_bit, end_bit) in
/// 8-bit digits from `begin_bit` up, skipping digits whose bits `varying` (the bits some
/// keys differ in) has none of, and ending the range at its highest varying bit. A range
/// that is not a whole number of digits ends with the 8 bits below its end, overlapping
/// the digit before (a stable pass by the higher bits keeps the order the lower ones
/// gave), so that every pass masks its digit with the constant 255: a mask in a register
/// had made the passes 15 % slower. Only a range under 8 bits is one narrower pass. The pairs start in `keys`/`values`, or in
/// `keys_alt`/`values_alt` when `data_in_alt`; the other pair of arrays (m items each) is
/// the double buffer, and the result always ends in `keys`/`values`. `values` null: keys
/// alone.
template <class Block, std::uint32_t BlockThreads, class Key, class Value>
OOC_HD void block_radix_sort(Block& block, BlockRadixSortStorage<BlockThreads>& shared, Key* keys, Value* values,
                             Key* keys_alt, Value* values_alt, std::uint32_t m, bool data_in_alt,
                             std::uint32_t begin_bit, std::uint32_t end_bit, Key varying) {
  static_assert(Block::threads == BlockThreads, "storage sized for another block size");
  constexpr std::uint32_t per_thread = detail::radix_digits / BlockThreads;  // digits a thread scans
  constexpr std::uint32_t full = detail::radix_digits - 1;
  constexpr std::uint32_t key_bits = 8 * sizeof(Key);
  if (m == 0) return;
  // The range ends at its highest varying bit: the bits above it are equal in every key
  // (a root's vertex ids less its least, 17 bits: two passes, the second by bits 9-16).
  const Key below_end = end_bit >= key_bits ? ~Key(0) : Key((Key(1) << end_bit) - 1);
  const Key in_range = begin_bit >= end_bit ? Key(0) : Key(varying & below_end & ~Key((Key(1) << begin_bit) - 1));
  end_bit = in_range == 0 ? begin_bit : 64 - count_leading_zeros64(std::uint64_t(in_range));
  // The passes' shifts, least significant first, those whose new bits vary only.
  std::uint32_t shifts[key_bits / detail::radix_bits];
  std::uint32_t passes = 0;
  const bool narrow = end_bit - begin_bit < detail::radix_bits;
  for (std::uint32_t covered = begin_bit; covered < end_bit;) {
    const std::uint32_t shift = narrow || covered + detail::radix_bits <= end_bit ? covered : end_bit - detail::radix_bits;
    const std::uint32_t top = shift + detail::radix_bits < end_bit ? shift + detail::radix_bits : end_bit;
    if (((varying >> covered) & ((Key(1) << (top - covered)) - 1)) != 0) shifts[passes++] = shift;
    covered = top;
  }
  const std::uint32_t narrow_mask = narrow ? (1u << (end_bit - begin_bit)) - 1 : full;
  std::uint32_t run_log = detail::radix_min_run_log;
  while ((std::uint64_t(BlockThreads) << run_log) < m) ++run_log;
  const std::uint32_t run = 1u << run_log;
  const std::uint32_t active = std::uint32_t((std::uint64_t(m) + run - 1) >> run_log);
  const bool with_values = values != nullptr;
  bool in_alt = data_in_alt;
  std::uint32_t cur = 0;      // the table that holds this pass's counts
  bool counted = false;       // whether it holds them (the previous scatter counted them)
  for (std::uint32_t k = 0; k < passes && m > 1; ++k) {
    const std::uint32_t shift = shifts[k];
    const bool count_next = k + 1 < passes;
    const std::uint32_t next_shift = count_next ? shifts[k + 1] : 0u;
    const Key* const src = in_alt ? keys_alt : keys;
    Key* const dst = in_alt ? keys : keys_alt;
    const Value* const src_values = with_values ? (in_alt ? values_alt : values) : nullptr;
    Value* const dst_values = with_values ? (in_alt ? values : values_alt) : nullptr;
    // Step 1 (first pass, or after an identity pass): each thread counts its run's digits.
    if (!counted) {
      block.phase([&](std::uint32_t t) {
        if (t >= active) return;
        std::uint32_t* mine = shared.rank[cur][t];
        for (std::uint32_t d = 0; d < detail::radix_digits; ++d) mine[d] = 0;
        const std::uint32_t b = t * run, e = b + run < m ? b + run : m;
        if (narrow)
          for (std::uint32_t i = b; i < e; ++i) ++mine[std::uint32_t(src[i] >> shift) & narrow_mask];
        else
          for (std::uint32_t i = b; i < e; ++i) ++mine[std::uint32_t(src[i] >> shift) & full];
      });
    }
    // Step 2: per digit, an exclusive scan of the counts across threads, in thread order
    // (each thread owns adjacent digits, as in the downsweep), and the digit totals.
    block.phase([&](std::uint32_t t) {
      const std::uint32_t first = t * per_thread;
      std::uint32_t running[per_thread] = {};
      for (std::uint32_t u = 0; u < active; ++u) {
        std::uint32_t* row = shared.rank[cur][u] + first;
        for (std::uint32_t q = 0; q < per_thread; ++q) {
          const std::uint32_t c = row[q];
          row[q] = running[q];
          running[q] += c;
        }
      }
      std::uint32_t sum = 0, whole = 0;
      for (std::uint32_t q = 0; q < per_thread; ++q) {
        shared.digit_start[first + q] = running[q];
        sum += running[q];
        whole |= running[q] == m ? 1u : 0u;
      }
      shared.one_digit[t] = whole;
      shared.scan.items[t] = sum;
    });
    // Step 3: an exclusive scan over digits gives each digit's first slot.
    block_exclusive_scan(block, shared.scan, Plus{}, 0u);
    std::uint32_t identity = 0;
    for (std::uint32_t t = 0; t < BlockThreads; ++t) identity |= shared.one_digit[t];
    if (identity != 0) {  // one digit holds the run: the pass would keep the order
      counted = false;
      continue;
    }
    // Each thread's digits' first slots; the next pass's counters start at zero.
    block.phase([&](std::uint32_t t) {
      const std::uint32_t first = t * per_thread;
      std::uint32_t slot = shared.scan.items[t];
      for (std::uint32_t q = 0; q < per_thread; ++q) {
        const std::uint32_t count = shared.digit_start[first + q];
        shared.digit_start[first + q] = slot;
        slot += count;
      }
      if (count_next && t < active)
        for (std::uint32_t d = 0; d < detail::radix_digits; ++d) shared.rank[cur ^ 1][t][d] = 0;
    });
    // Step 4: each thread scatters its run, in order, to its slots, and counts the next
    // digit of every item for the thread whose run the slot falls in.
    block.phase([&](std::uint32_t t) {
      if (t >= active) return;
      std::uint32_t* mine = shared.rank[cur][t];
      for (std::uint32_t d = 0; d < detail::radix_digits; ++d) mine[d] += shared.digit_start[d];
      std::uint32_t(*next)[detail::radix_digits] = shared.rank[cur ^ 1];
      const std::uint32_t b = t * run, e = b + run < m ? b + run : m;
      // A narrow range is one pass: no next digit to count.
      auto scatter = [&](auto values_too, auto count_too, auto narrow_too) {
        for (std::uint32_t i = b; i < e; ++i) {
          const Key key = src[i];
          const std::uint32_t digit = std::uint32_t(key >> shift) & (decltype(narrow_too)::value ? narrow_mask : full);
          const std::uint32_t slot = mine[digit]++;
          dst[slot] = key;
          if constexpr (decltype(values_too)::value) dst_values[slot] = src_values[i];
          if constexpr (decltype(count_too)::value)
            block.block_atomic_add(&next[slot >> run_log][std::uint32_t(key >> next_shift) & full], 1u);
        }
      };
      auto with_counts = [&](auto values_too) {
        if (count_next) scatter(values_too, std::true_type{}, std::false_type{});
        else if (narrow) scatter(values_too, std::false_type{}, std::true_type{});
        else scatter(values_too, std::false_type{}, std::false_type{});
      };
      if (with_values) with_counts(std::true_type{});
      else with_counts(std::false_type{});
    });
    in_alt = !in_alt;
    cur ^= 1;
    counted = count_next;
  }
  if (in_alt) {
    block.phase([&](std::uint32_t t) {
      if (t >= active) return;
      const std::uint32_t b = t * run, e = b + run < m ? b + run : m;
      for (std::uint32_t i = b; i < e; ++i) keys[i] = keys_alt[i];
      if (with_values)
        for (std::uint32_t i = b; i < e; ++i) values[i] = values_alt[i];
    });
  }
}

}  // namespace ooc
