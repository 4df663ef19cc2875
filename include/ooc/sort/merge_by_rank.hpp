/// \file
/// In-core merge of two sorted key-value runs by rank (§5.1, Figure 2): an element at
/// position P of one run goes to P + R in the output, R being its rank in the other run.
/// Ties go left first (a left key's rank counts the right keys strictly less than it, a
/// right key's rank counts the left keys less than or equal to it), so the merge is
/// stable and a stable bucket sort followed by these merges is a stable sort.
#pragma once

#include <cstdint>
#include <type_traits>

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

/// `pick ? a : b` for `pick` 0 or 1, without a branch: GCC turns a select of two loaded
/// values into a branch, which a merge of random keys mispredicts every other element.
template <class T>
OOC_HD OOC_FORCE_INLINE const T* select_pointer(std::uint64_t pick, const T* a, const T* b) {
  const std::uintptr_t mask = std::uintptr_t(0) - std::uintptr_t(pick);
  return reinterpret_cast<const T*>((reinterpret_cast<std::uintptr_t>(a) & mask) |
                                    (reinterpret_cast<std::uintptr_t>(b) & ~mask));
}

/// `pick ? a : b` for `pick` 0 or 1 and unsigned integers, without a branch (see
/// `select_pointer`).
template <class T>
OOC_HD OOC_FORCE_INLINE T select_loaded(std::uint64_t pick, T a, T b) {
  static_assert(std::is_unsigned_v<T>, "keys are unsigned integers");
  const T mask = T(0) - T(pick);
  return T((a & mask) | (b & ~mask));
}

}  // namespace detail

/// The number of left elements among the first `diagonal` outputs of the stable merge of
/// `left[0, left_count)` and `right[0, right_count)`: the merge-path split [GPM11's
/// contemporaries, ModernGPU], one binary search along the diagonal.
template <class Key>
OOC_HD OOC_FORCE_INLINE std::uint64_t merge_path_split(const Key* left, std::uint64_t left_count, const Key* right,
                                                      std::uint64_t right_count, std::uint64_t diagonal) {
  std::uint64_t lo = diagonal > right_count ? diagonal - right_count : 0;
  std::uint64_t hi = diagonal < left_count ? diagonal : left_count;
  while (lo < hi) {
    const std::uint64_t mid = lo + (hi - lo) / 2;
    // left[mid] goes out before right[diagonal - 1 - mid] (ties go left): more left ones.
    if (!(right[diagonal - 1 - mid] < left[mid]))
      lo = mid + 1;
    else
      hi = mid;
  }
  return lo;
}

namespace detail {

/// One step of a stable two-pointer merge, without a branch (which run a random merge
/// takes from is unpredictable, and a mispredicted branch costs more than the step): ties
/// go left. The output slot is `i + j`, the elements of both runs before it. Both
/// `i < left_count` and `j < right_count` must hold.
template <class Key, class Value>
OOC_HD OOC_FORCE_INLINE void merge_step(const Key* lk, const Value* lv, const Key* rk, const Value* rv, Key* ok,
                                        Value* ov, std::uint64_t& i, std::uint64_t& j) {
  const Key a = lk[i], b = rk[j];
  const std::uint64_t tl = !(b < a) ? 1 : 0;
  ok[i + j] = select_loaded(tl, a, b);
  ov[i + j] = *select_pointer(tl, lv + i, rv + j);
  i += tl;
  j += 1 - tl;
}

/// The output slots [slot, last) of a stable merge from the split (i, j), with every check:
/// a walk's end, where one run may be exhausted.
template <class Key, class Value>
OOC_HD OOC_FORCE_INLINE void merge_finish(const Key* lk, const Value* lv, std::uint64_t ln, const Key* rk,
                                          const Value* rv, std::uint64_t rn, Key* ok, Value* ov, std::uint64_t i,
                                          std::uint64_t j, std::uint64_t slot, std::uint64_t last) {
  for (; slot < last && i < ln && j < rn; ++slot) merge_step(lk, lv, rk, rv, ok, ov, i, j);
  // One run is exhausted: the rest of the slots come from the other.
  for (; slot < last && i < ln; ++slot, ++i) {
    ok[slot] = lk[i];
    ov[slot] = lv[i];
  }
  for (; slot < last; ++slot, ++j) {
    ok[slot] = rk[j];
    ov[slot] = rv[j];
  }
}

}  // namespace detail

/// Kernel of `merge_by_rank`: each thread writes `items_per_thread` consecutive output
/// slots. Where each of its walks starts, the split between the runs comes from one binary
/// search (the ranks of the elements there); from there a two-pointer walk hands every
/// element its slot P + R — its position in its own run plus its rank in the other —
/// exactly the slots of Figure 2, at a compare per element instead of a binary search.
template <class Key, class Value>
struct MergeByRankKernel {
  static constexpr std::uint32_t block_threads = 16;
  /// Consecutive output slots a thread writes: 1024 (instead of 256) shrink the searches'
  /// share; a block still covers only 16K slots, so small merges spread over the workers.
  static constexpr std::uint32_t items_per_thread = 1024;
  /// Independent walks a thread interleaves over equal parts of its slots: one walk's step
  /// waits on its previous compare (load, compare, pointer update), so a lone walk runs at
  /// the latency of that chain; interleaved walks overlap their chains.
  static constexpr std::uint32_t walks = 2;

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
      // The views in locals: the stores below could alias the kernel's own fields as far
      // as the compiler knows, which made it reload every pointer after every store.
      const Key* const lk = left_keys;
      const Value* const lv = left_values;
      const Key* const rk = right_keys;
      const Value* const rv = right_values;
      Key* const ok = out_keys;
      Value* const ov = out_values;
      const std::uint64_t ln = left_count, rn = right_count, total = ln + rn;
      const std::uint64_t first = block.global_thread(t) * items_per_thread;
      if (first >= total) return;
      const std::uint64_t last = first + items_per_thread < total ? first + items_per_thread : total;
      // Walk w writes the slots [i[w] + j[w], end[w]); all walks are (within one) as long,
      // so they end together unless one exhausts a run.
      std::uint64_t i[walks], j[walks], end[walks];
      for (std::uint32_t w = 0; w < walks; ++w) {
        const std::uint64_t start = first + (last - first) * w / walks;
        end[w] = first + (last - first) * (w + 1) / walks;
        i[w] = merge_path_split(lk, ln, rk, rn, start);
        j[w] = start - i[w];
      }
      // Steps that no walk can take past its end or past either run (a step takes one
      // element): those run without checks, the walks interleaved. Ties go left in every
      // walk, so the merge is stable.
      for (;;) {
        std::uint64_t safe = end[0] - i[0] - j[0];
        for (std::uint32_t w = 0; w < walks; ++w) {
          const std::uint64_t slots = end[w] - i[w] - j[w];
          safe = slots < safe ? slots : safe;
          safe = ln - i[w] < safe ? ln - i[w] : safe;
          safe = rn - j[w] < safe ? rn - j[w] : safe;
        }
        if (safe < 8) break;  // near an end: the checked loops below finish
        for (std::uint64_t k = 0; k < safe; ++k)
          for (std::uint32_t w = 0; w < walks; ++w) detail::merge_step(lk, lv, rk, rv, ok, ov, i[w], j[w]);
      }
      for (std::uint32_t w = 0; w < walks; ++w)
        detail::merge_finish(lk, lv, ln, rk, rv, rn, ok, ov, i[w], j[w], i[w] + j[w], end[w]);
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
