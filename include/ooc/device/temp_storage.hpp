/// \file
/// Caller-owned temporary storage of device algorithms. An algorithm never allocates
/// device memory: it states the bytes it needs for `n` items (`*_temp_bytes(n)`), the
/// caller hands it a buffer of at least that size (from the arena), and the algorithm
/// carves its arrays out of it with `TempCarver`, as CUB's `d_temp_storage` does.
#pragma once

#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>

#include "ooc/config.hpp"

namespace ooc {

/// Alignment of every array carved out of a temporary buffer (that of a device allocation).
inline constexpr std::size_t temp_alignment = 256;

/// `bytes` rounded up to a multiple of `temp_alignment`.
OOC_HD constexpr std::size_t align_temp_bytes(std::size_t bytes) {
  return (bytes + temp_alignment - 1) / temp_alignment * temp_alignment;
}

/// Bytes of a temporary array of `count` values of `T`, padded to the alignment.
template <class T>
constexpr std::size_t temp_array_bytes(std::uint64_t count) {
  return align_temp_bytes(std::size_t(count) * sizeof(T));
}

/// Slack every `*_temp_bytes` adds so that a buffer of any alignment can be aligned up.
inline constexpr std::size_t temp_alignment_slack = temp_alignment - 1;

/// Throws std::invalid_argument naming the bytes needed and given when the caller's
/// temporary buffer is too small (or null while bytes are needed).
inline void require_temp_bytes(const char* algorithm, std::size_t needed, const void* temp, std::size_t given) {
  if (given < needed || (temp == nullptr && needed > 0))
    throw std::invalid_argument(std::string("ooc: ") + algorithm + " needs " + std::to_string(needed) +
                                " bytes of temporary storage, given " + std::to_string(temp ? given : 0));
}

/// Hands out aligned arrays from a caller's temporary buffer, front to back. The caller
/// has checked the size with `require_temp_bytes`, so carving never runs past the end.
class TempCarver {
 public:
  /// Starts at the first aligned address of `temp`.
  explicit TempCarver(void* temp)
      : next_((reinterpret_cast<std::uintptr_t>(temp) + (temp_alignment - 1)) & ~std::uintptr_t(temp_alignment - 1)) {}

  /// The next array of `count` values of `T` (uninitialised).
  template <class T>
  T* take(std::uint64_t count) {
    T* p = reinterpret_cast<T*>(next_);
    next_ += temp_array_bytes<T>(count);
    return p;
  }

  /// The rest of the buffer, aligned, for a nested algorithm.
  void* rest() const { return reinterpret_cast<void*>(next_); }

 private:
  std::uintptr_t next_;
};

}  // namespace ooc
