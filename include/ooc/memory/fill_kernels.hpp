/// \file
/// The memory layer's own small kernels: fill a device array with one value, and count
/// the non-zero words of one (the round driver's active threads). They are written here,
/// not taken from the device primitives, so that the memory layer depends only on the
/// device policy itself.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"

namespace ooc {

/// Sets `data[0, n)` to `value`.
template <class T>
struct FillKernel {
  static constexpr std::uint32_t block_threads = 256;  ///< Threads per block.
  T* data;                                              ///< Device array.
  std::uint64_t n;                                      ///< Elements.
  T value;                                              ///< Value every element gets.

  /// One element per thread.
  template <class Block>
  OOC_HD void operator()(Block& block, NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < n) data[i] = value;
    });
  }
};

/// Adds the number of non-zero words of `data[0, n)` to `*count`. Integer addition does
/// not depend on the order of the atomics, so the count is deterministic.
struct CountNonzeroKernel {
  static constexpr std::uint32_t block_threads = 256;  ///< Threads per block.
  /// The block's partial count.
  struct Shared {
    std::uint64_t partial;  ///< Non-zero words seen by this block.
  };
  const std::uint32_t* data;  ///< Device array of flags.
  std::uint64_t n;            ///< Flags.
  std::uint64_t* count;       ///< Device counter, zeroed by the caller.

  /// Block-local counts first, then one atomic per block.
  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    block.phase([&](std::uint32_t t) {
      if (t == 0) shared.partial = 0;
    });
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i < n && data[i] != 0) block.block_atomic_add(&shared.partial, std::uint64_t(1));
    });
    block.phase([&](std::uint32_t t) {
      if (t == 0 && shared.partial != 0) block.atomic_add(count, shared.partial);
    });
  }
};

}  // namespace ooc
