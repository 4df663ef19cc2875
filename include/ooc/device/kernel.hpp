/// \file
/// What every kernel is, whatever the back end: a functor with a compile-time block size,
/// a block-shared storage type, and a call operator templated on the block context.
///
///     struct Negate {
///       static constexpr std::uint32_t block_threads = 256;   // threads per block
///       struct Shared { float staged[256]; };                 // block shared storage
///       const float* in; float* out; std::uint64_t n;         // a POD view, by value
///       template <class Block>
///       OOC_HD void operator()(Block& block, Shared& shared) const {
///         block.phase([&](std::uint32_t t) {                  // one barrier-separated phase
///           std::uint64_t i = block.global_thread(t);
///           if (i < n) shared.staged[t] = -in[i];
///         });
///         block.phase([&](std::uint32_t t) { ... });          // sees every write above
///       }
///     };
///
/// The code between two phases is block-uniform: on a GPU every thread of the block runs
/// it with the same values (read from shared storage after a barrier); on the CPU
/// emulator it runs once. Per-thread values that cross a phase live in `Shared`.
/// Kernels use no std containers, exceptions or virtual calls, so that a CUDA back end
/// compiles the same source (one call per `threadIdx.x`, `__syncthreads()` after it).
#pragma once

#include <cstdint>
#include <type_traits>

#include "ooc/config.hpp"

namespace ooc {

/// Shared storage of a kernel that needs none.
struct NoShared {};

namespace detail {
template <class Kernel, class = void>
struct SharedOf {
  using type = NoShared;
};
template <class Kernel>
struct SharedOf<Kernel, std::void_t<typename Kernel::Shared>> {
  using type = typename Kernel::Shared;
};
}  // namespace detail

/// The block shared storage type of `Kernel` (`Kernel::Shared`, or `NoShared`).
template <class Kernel>
using shared_storage_t = typename detail::SharedOf<Kernel>::type;

/// Blocks needed to give one thread to each of `items` items, `per_block` items a block.
OOC_HD constexpr std::uint64_t blocks_for(std::uint64_t items, std::uint64_t per_block) {
  return (items + per_block - 1) / per_block;
}

/// A thread's contiguous share [begin, end) of a block's items.
struct ThreadShare {
  std::uint64_t begin;  ///< First item.
  std::uint64_t end;    ///< One past the last.
};

/// Thread `t`'s contiguous share of `count` items split over `threads` threads: on the CPU
/// emulator, whose phase runs a block's threads one after the other, the block then
/// sweeps the items once, where a stride of the block size between a thread's items would
/// sweep them once a thread. A GPU reads the shares uncoalesced, at the same result.
OOC_HD inline ThreadShare thread_share(std::uint32_t t, std::uint32_t threads, std::uint64_t count) {
  const std::uint64_t per = (count + threads - 1) / threads;
  const std::uint64_t begin = std::uint64_t(t) * per < count ? std::uint64_t(t) * per : count;
  return ThreadShare{begin, begin + per < count ? begin + per : count};
}

}  // namespace ooc
