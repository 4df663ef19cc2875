/// \file
/// Block-wide reduction: every thread of a block contributes one value, the block gets
/// their combination. Called from inside a kernel on the block context, with storage the
/// kernel keeps in its `Shared` (as CUB's `BlockReduce::TempStorage`).
///
///     struct Shared { ooc::BlockReduceStorage<float, 128> reduce; };
///     block.phase([&](std::uint32_t t) { shared.reduce.items[t] = value_of(t); });
///     float sum = ooc::block_reduce(block, shared.reduce, ooc::Plus{});   // block-uniform
///
/// The combination order is a fixed binary tree over thread indices (thread order is
/// kept, so the op need only be associative, not commutative), hence the same bits for
/// floats on every back end, thread count and phase order.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/operators.hpp"

namespace ooc {

/// Shared storage of `block_reduce` for a block of `BlockThreads` threads.
template <class T, std::uint32_t BlockThreads>
struct BlockReduceStorage {
  static_assert(BlockThreads > 0 && (BlockThreads & (BlockThreads - 1)) == 0,
                "block primitives need a power-of-two block size");
  T items[BlockThreads];  ///< Thread t's input; overwritten by the tree.
  T aggregate;            ///< The result; written only by the last phase of the call.
};

/// Reduces `storage.items[0..BlockThreads)` (filled by the caller in an earlier phase) with
/// `op` over a fixed tree in log2(BlockThreads) phases; returns the result, block-uniform,
/// also left in `storage.aggregate`. `items` is clobbered.
template <class Block, class T, std::uint32_t BlockThreads, class Op>
OOC_HD T block_reduce(Block& block, BlockReduceStorage<T, BlockThreads>& storage, Op op) {
  static_assert(Block::threads == BlockThreads, "storage sized for another block size");
  if constexpr (BlockThreads == 1) {
    block.phase([&](std::uint32_t) { storage.aggregate = storage.items[0]; });
  } else {
    // Step `stride`: thread t combines the pair that starts at 2*stride*t. The last step
    // writes the aggregate instead of items[0], so that a caller who rewrites items in
    // its next phase never races with a thread still reading the result (CUDA hazard).
    for (std::uint32_t stride = 1; stride < BlockThreads / 2; stride *= 2) {
      block.phase([&](std::uint32_t t) {
        const std::uint32_t i = 2 * stride * t;
        if (i + stride < BlockThreads) storage.items[i] = op(storage.items[i], storage.items[i + stride]);
      });
    }
    block.phase([&](std::uint32_t t) {
      if (t == 0) storage.aggregate = op(storage.items[0], storage.items[BlockThreads / 2]);
    });
  }
  return storage.aggregate;
}

/// The block-wide sum of `storage.items` (see `block_reduce`).
template <class Block, class T, std::uint32_t BlockThreads>
OOC_HD T block_sum(Block& block, BlockReduceStorage<T, BlockThreads>& storage) {
  return block_reduce(block, storage, Plus{});
}

}  // namespace ooc
