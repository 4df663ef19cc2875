/// \file
/// The small kernels of the out-of-core sort (§5.1) besides the merge by rank: keeping the
/// every-b-th-key samples of the host array up to date in the arena, marking where the
/// merged samples came from (the LF flags of Figure 3), and the binary search of one
/// round boundary's rank inside the sub-array that PLSA/PRSA bound.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/sort/merge_by_rank.hpp"

namespace ooc {

/// Marks a merged sample that came from the right run (bit 31 of its origin word); the
/// low 31 bits number the sample within its run.
inline constexpr std::uint32_t sample_from_right = 0x80000000u;

/// `samples[g / stride] = keys[i]` for every element i whose global position
/// g = `first_position + i` is a multiple of `stride` (a power of two): the sampled keys
/// of §5.1, kept for the whole array as it is sorted.
template <class Key>
struct ExtractSamplesKernel {
  static constexpr std::uint32_t block_threads = 256;
  const Key* keys;                ///< Device keys of the piece just sorted or merged.
  std::uint64_t count;            ///< Elements of the piece.
  std::uint64_t first_position;   ///< Global position of keys[0] in the host array.
  std::uint64_t stride;           ///< Sample stride b (a power of two).
  Key* samples;                   ///< Device samples of the whole array, one per stride.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t s = block.global_thread(t);  // one thread per sample in the piece
      const std::uint64_t first_sample = (first_position + stride - 1) / stride;
      const std::uint64_t g = (first_sample + s) * stride;
      if (g < first_position + count) samples[first_sample + s] = keys[g - first_position];
    });
  }
};

/// `origins[i] = i | flag` for the samples of one run, so that after merging the samples
/// each one still says which run it came from and where (Figure 3's ranks R_L and R_R are
/// `(origin & ~sample_from_right) * stride`).
struct NumberSamplesKernel {
  static constexpr std::uint32_t block_threads = 256;
  std::uint32_t* origins;  ///< Device output, one word per sample.
  std::uint64_t count;     ///< Samples.
  std::uint32_t flag;      ///< 0 for the left run, sample_from_right for the right one.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < count) origins[i] = std::uint32_t(i) | flag;
    });
  }
};

/// `values[i] = first_position + i` for i < count: the input positions of a piece of
/// pairs whose values are their positions (`OutOfCoreSortConfig::values_are_positions`),
/// written on the device instead of uploaded.
template <class Value>
struct NumberPairsKernel {
  static constexpr std::uint32_t block_threads = 256;
  Value* values;                 ///< Device values of the piece.
  std::uint64_t count;           ///< Pairs of the piece.
  std::uint64_t first_position;  ///< Input position of the piece's first pair.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < count) values[i] = Value(first_position + i);
    });
  }
};

/// LF of Figure 3: 1 where a merged sample came from the left run, else 0.
struct LeftFlagsKernel {
  static constexpr std::uint32_t block_threads = 256;
  const std::uint32_t* origins;  ///< Merged sample origins.
  std::uint32_t* left_flags;     ///< Device output LF.
  std::uint64_t count;           ///< Merged samples.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < count) left_flags[i] = (origins[i] & sample_from_right) ? 0u : 1u;
    });
  }
};

/// The rank of one key in `run[0, count)` (device memory): the keys `< key` when
/// `inclusive` is 0, `<= key` otherwise; written to `*rank` as `base + rank`. One thread.
template <class Key>
struct BoundaryRankKernel {
  static constexpr std::uint32_t block_threads = 1;
  const Key* run;        ///< The bounded sub-array of the other run, in-core.
  std::uint64_t count;   ///< Its elements.
  Key key;               ///< The sample's key.
  std::uint32_t inclusive;  ///< 1 for a right sample searching the left run (ties go left).
  std::uint64_t base;    ///< Position of run[0] in its run.
  std::uint64_t* rank;   ///< Device output.

  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t) { *rank = base + detail::rank_in(run, 0, count, key, inclusive != 0); });
  }
};

}  // namespace ooc
