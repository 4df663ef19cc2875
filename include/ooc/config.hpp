/// \file
/// The one place that knows which compiler and back end a translation unit is built for:
/// host/device macros, assertions and the library version. Algorithm code has no other
/// `#ifdef`.
#pragma once

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#define OOC_VERSION_MAJOR 0
#define OOC_VERSION_MINOR 1
#define OOC_VERSION_PATCH 0

#if defined(__CUDACC__)
/// Marks a function callable from host and device code.
#define OOC_HD __host__ __device__
/// Marks a function callable from device code only.
#define OOC_DEVICE __device__
#else
#define OOC_HD
#define OOC_DEVICE
#endif

#if defined(_MSC_VER)
#define OOC_FORCE_INLINE __forceinline
#else
/// Asks the compiler to inline a hot helper (phase bodies, paged reads).
#define OOC_FORCE_INLINE inline __attribute__((always_inline))
#endif

#if defined(__CUDA_ARCH__) || defined(_MSC_VER)
#define OOC_PREFETCH(address) ((void)(address))
#else
/// Hints that `address` will be read soon (a traversal's next nodes); no effect on results.
#define OOC_PREFETCH(address) __builtin_prefetch(address)
#endif

/// Checks a precondition that, when broken, means a bug in ooc itself (never bad input:
/// bad input raises an error with a message). Active in every build type, because a
/// corrupted tree is worse than a slower one; cheap checks only.
/// In CUDA device code a broken check traps the kernel (the launch then reports an error).
#if defined(__CUDA_ARCH__)
#define OOC_ASSERT(condition) \
  do {                        \
    if (!(condition)) {       \
      __trap();               \
    }                         \
  } while (false)
#else
#define OOC_ASSERT(condition)                                                              \
  do {                                                                                     \
    if (!(condition)) {                                                                    \
      std::fprintf(stderr, "ooc: internal error: %s (%s:%d)\n", #condition, __FILE__,     \
                   __LINE__);                                                              \
      std::abort();                                                                        \
    }                                                                                      \
  } while (false)
#endif

namespace ooc {

/// The bits of a float (std::bit_cast is C++20; memcpy is not device code everywhere).
OOC_HD inline std::uint32_t float_bits(float f) {
#if defined(__CUDA_ARCH__)
  return __float_as_uint(f);
#else
  std::uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
#endif
}

/// The float with bits `u`.
OOC_HD inline float bits_float(std::uint32_t u) {
#if defined(__CUDA_ARCH__)
  return __uint_as_float(u);
#else
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
#endif
}

/// Leading zero bits of a nonzero 64-bit word (the highest differing bit of two codes).
OOC_HD inline std::uint32_t count_leading_zeros64(std::uint64_t x) {
#if defined(__CUDA_ARCH__)
  return std::uint32_t(__clzll(static_cast<long long>(x)));
#else
  return std::uint32_t(__builtin_clzll(x));
#endif
}

/// Trailing zero bits of a nonzero 32-bit word (the lowest set lane of a mask).
OOC_HD inline std::uint32_t count_trailing_zeros32(std::uint32_t x) {
#if defined(__CUDA_ARCH__)
  return std::uint32_t(__ffs(static_cast<int>(x)) - 1);
#else
  return std::uint32_t(__builtin_ctz(x));
#endif
}

/// Set bits of a 32-bit word. Without the POPCNT instruction (x86-64's baseline has
/// none) `__builtin_popcount` is a call into libgcc; the bit-parallel sum is a dozen
/// inline operations.
OOC_HD inline std::uint32_t count_set_bits32(std::uint32_t x) {
#if defined(__CUDA_ARCH__)
  return std::uint32_t(__popc(x));
#elif defined(__POPCNT__) || !(defined(__x86_64__) || defined(__i386__))
  return std::uint32_t(__builtin_popcount(x));
#else
  x = x - ((x >> 1) & 0x55555555u);
  x = (x & 0x33333333u) + ((x >> 2) & 0x33333333u);
  x = (x + (x >> 4)) & 0x0F0F0F0Fu;
  return (x * 0x01010101u) >> 24;
#endif
}

/// The library version as a single number, major * 10000 + minor * 100 + patch.
inline constexpr int version = OOC_VERSION_MAJOR * 10000 + OOC_VERSION_MINOR * 100 + OOC_VERSION_PATCH;

}  // namespace ooc
