/// \file
/// Block-wide votes: whether any or all threads of a block hold a predicate, and how many
/// (CUDA's `__syncthreads_or`, `__syncthreads_and`, `__syncthreads_count`). Called from
/// inside a kernel on the block context with storage the kernel keeps in its `Shared`;
/// the predicate `pred(t)` is evaluated for every thread in a phase of the vote's own.
///
///     struct Shared { ooc::BlockVoteStorage<64> vote; ... };
///     while (ooc::block_any(block, shared.vote, [&](std::uint32_t t) { return !done[t]; })) { ... }
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/block_reduce.hpp"
#include "ooc/device/operators.hpp"

namespace ooc {

/// Shared storage of the block votes for a block of `BlockThreads` threads.
template <std::uint32_t BlockThreads>
struct BlockVoteStorage {
  BlockReduceStorage<std::uint32_t, BlockThreads> count;  ///< One ballot per thread, then their sum.
};

/// Number of threads `t` of the block for which `pred(t)` holds (block-uniform).
template <class Block, std::uint32_t BlockThreads, class Pred>
OOC_HD std::uint32_t block_count(Block& block, BlockVoteStorage<BlockThreads>& storage, Pred pred) {
  block.phase([&](std::uint32_t t) { storage.count.items[t] = pred(t) ? 1u : 0u; });
  return block_reduce(block, storage.count, Plus{});
}

/// Whether `pred(t)` holds for at least one thread of the block (block-uniform).
template <class Block, std::uint32_t BlockThreads, class Pred>
OOC_HD bool block_any(Block& block, BlockVoteStorage<BlockThreads>& storage, Pred pred) {
  return block_count(block, storage, pred) > 0;
}

/// Whether `pred(t)` holds for every thread of the block (block-uniform).
template <class Block, std::uint32_t BlockThreads, class Pred>
OOC_HD bool block_all(Block& block, BlockVoteStorage<BlockThreads>& storage, Pred pred) {
  return block_count(block, storage, pred) == BlockThreads;
}

}  // namespace ooc
