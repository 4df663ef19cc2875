/// \file
/// In-core merge of two sorted key-value runs by rank (§5.1, Figure 2): an element at
/// position P of one run goes to P + R in the output, R being its rank in the other run.
/// Ties go left first (a left key's rank counts the right keys strictly less than it, a
/// right key's rank counts the left keys less than or equal to it), so the merge is
/// stable and a stable bucket sort followed by these merges is a stable sort.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"

namespace ooc {

namespace detail {

/// Number of keys of `run[begin, end)` before which `key` goes: those `< key` when
/// `inclusive` is false (lower bound), those `<= key` when it is true (upper bound).
template <class Key>
OOC_HD OOC_FORCE_INLINE std::uint64_t rank_in(const Key* run, std::uint64_t begin, std::uint64_t end, Key key,
                                             bool inclusive) {
  while (begin < end) {
    std::uint64_t mid = begin + (end - begin) / 2;
    bool before = inclusive ? !(key < run[mid]) : run[mid] < key;
    if (before)
      begin = mid + 1;
    else
      end = mid;
  }
  return begin;
}

/// The rank of `key` in `run[0, n)` given the rank `from` of a smaller or equal key of the
/// same run: galloping (1, 2, 4, ... steps) then a binary search, so a thread that walks a
/// sorted chunk pays O(log gap) per element, never a long linear walk.
template <class Key>
OOC_HD OOC_FORCE_INLINE std::uint64_t advance_rank(const Key* run, std::uint64_t n, std::uint64_t from, Key key,
                                                  bool inclusive) {
  auto before = [&](std::uint64_t i) { return inclusive ? !(key < run[i]) : run[i] < key; };
  if (from >= n || !before(from)) return from;
  std::uint64_t step = 1, lo = from + 1;  // run[from] is before key
  while (lo + step - 1 < n && before(lo + step - 1)) {
    lo += step;
    step *= 2;
  }
  std::uint64_t hi = lo + step - 1 < n ? lo + step - 1 : n;
  return rank_in(run, lo, hi, key, inclusive);
}

}  // namespace detail

/// Kernel of `merge_by_rank`: each thread places `items_per_thread` consecutive elements of
/// the concatenation [left | right] at position + rank.
template <class Key, class Value>
struct MergeByRankKernel {
  static constexpr std::uint32_t block_threads = 64;
  /// Consecutive elements a thread places: its first rank costs a binary search over the
  /// other run (cache misses on a large run), the others a gallop from the previous rank,
  /// so long runs amortise the search.
  static constexpr std::uint32_t items_per_thread = 256;

  const Key* left_keys;
  const Value* left_values;
  std::uint64_t left_count;
  const Key* right_keys;
  const Value* right_values;
  std::uint64_t right_count;
  Key* out_keys;
  Value* out_values;

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t total = left_count + right_count;
      std::uint64_t first = block.global_thread(t) * items_per_thread;
      std::uint64_t last = first + items_per_thread < total ? first + items_per_thread : total;
      std::uint64_t rank = 0;
      bool have_rank = false;
      for (std::uint64_t i = first; i < last; ++i) {
        const bool from_left = i < left_count;
        if (from_left) {
          // Rank among right keys: strictly smaller ones (left goes first on ties).
          Key key = left_keys[i];
          rank = have_rank ? detail::advance_rank(right_keys, right_count, rank, key, false)
                           : detail::rank_in(right_keys, 0, right_count, key, false);
          out_keys[i + rank] = key;
          out_values[i + rank] = left_values[i];
        } else {
          std::uint64_t j = i - left_count;
          if (j == 0) have_rank = false;  // crossed from the left run into the right one
          Key key = right_keys[j];
          rank = have_rank ? detail::advance_rank(left_keys, left_count, rank, key, true)
                           : detail::rank_in(left_keys, 0, left_count, key, true);
          out_keys[j + rank] = key;
          out_values[j + rank] = right_values[j];
        }
        have_rank = true;
      }
    });
  }
};

/// Merges the sorted runs `left` and `right` (device memory) into `out` (device memory,
/// `left_count + right_count` elements, not overlapping the inputs). Stable: of equal
/// keys, the left run's come first, each run's in its own order.
template <class Device, class Key, class Value>
void merge_by_rank(Device& device, const Key* left_keys, const Value* left_values, std::uint64_t left_count,
                   const Key* right_keys, const Value* right_values, std::uint64_t right_count, Key* out_keys,
                   Value* out_values, const char* label = "sort.merge_by_rank") {
  using Kernel = MergeByRankKernel<Key, Value>;
  const std::uint64_t per_block = std::uint64_t(Kernel::block_threads) * Kernel::items_per_thread;
  device.launch(label, blocks_for(left_count + right_count, per_block),
                Kernel{left_keys, left_values, left_count, right_keys, right_values, right_count, out_keys,
                       out_values});
}

}  // namespace ooc
