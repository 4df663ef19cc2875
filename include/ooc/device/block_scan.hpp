/// \file
/// Block-wide exclusive scan: thread t gets the combination of the values of threads
/// 0..t-1, and the block gets the total. Called from inside a kernel on the block
/// context, with storage the kernel keeps in its `Shared`.
///
///     struct Shared { ooc::BlockScanStorage<std::uint32_t, 128> scan; };
///     block.phase([&](std::uint32_t t) { shared.scan.items[t] = count_of(t); });
///     std::uint32_t total = ooc::block_exclusive_scan(block, shared.scan, ooc::Plus{}, 0u);
///     block.phase([&](std::uint32_t t) { use(shared.scan.items[t]); });   // prefix of t
///
/// Blelloch's work-efficient up-sweep/down-sweep ("Prefix Sums and Their Applications",
/// 1990) over a fixed tree in 2*log2(BlockThreads)-1 phases: the op need only be
/// associative (thread order is kept), and the association is the same on every back end,
/// so float scans are bit-identical.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/operators.hpp"

namespace ooc {

/// Shared storage of `block_exclusive_scan` for a block of `BlockThreads` threads.
template <class T, std::uint32_t BlockThreads>
struct BlockScanStorage {
  static_assert(BlockThreads > 0 && (BlockThreads & (BlockThreads - 1)) == 0,
                "block primitives need a power-of-two block size");
  T items[BlockThreads];  ///< In: thread t's value. Out: the exclusive prefix of thread t.
  T aggregate;            ///< Out: the combination of all inputs (the block total).
};

/// Exclusive scan of `storage.items` (filled by the caller in an earlier phase) with `op`
/// and its `identity`, in place; returns the block total, block-uniform, also left in
/// `storage.aggregate`. Thread t reads its prefix from `storage.items[t]` in a later phase.
template <class Block, class T, std::uint32_t BlockThreads, class Op>
OOC_HD T block_exclusive_scan(Block& block, BlockScanStorage<T, BlockThreads>& storage, Op op, T identity) {
  static_assert(Block::threads == BlockThreads, "storage sized for another block size");
  T* a = storage.items;
  if constexpr (BlockThreads == 1) {
    block.phase([&](std::uint32_t) {
      storage.aggregate = a[0];
      a[0] = identity;
    });
  } else {
    // Up-sweep: after the step of width 2d, a[k*2d + 2d-1] holds the combination of its
    // 2d-wide segment. The last step (d = N/2) is fused with the first down-sweep step.
    for (std::uint32_t d = 1; d < BlockThreads / 2; d *= 2) {
      block.phase([&](std::uint32_t t) {
        const std::uint32_t i = 2 * d * (t + 1) - 1;
        if (i < BlockThreads) a[i] = op(a[i - d], a[i]);
      });
    }
    // Root: the total is left + right; the root's prefix is the identity, which goes to
    // its left child, and the right child's prefix is the left half's combination.
    block.phase([&](std::uint32_t t) {
      if (t == 0) {
        const T left = a[BlockThreads / 2 - 1];
        storage.aggregate = op(left, a[BlockThreads - 1]);
        a[BlockThreads / 2 - 1] = identity;
        a[BlockThreads - 1] = left;
      }
    });
    // Down-sweep: each node passes its prefix to its left child and prefix + left-subtree
    // combination to its right child.
    for (std::uint32_t d = BlockThreads / 4; d >= 1; d /= 2) {
      block.phase([&](std::uint32_t t) {
        const std::uint32_t i = 2 * d * (t + 1) - 1;
        if (i < BlockThreads) {
          const T left = a[i - d];
          a[i - d] = a[i];
          a[i] = op(a[i], left);
        }
      });
    }
  }
  return storage.aggregate;
}

}  // namespace ooc
