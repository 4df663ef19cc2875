/// \file
/// The positions of one byte value among 16 bytes, as a bit mask: SSE2 on the host (one
/// compare and one movemask), a byte loop elsewhere (`byte_match_mask_scalar`, tested
/// against the SSE2 form). Stage 3a counts and numbers its dedup marks 16 at a time with
/// it, and stage 3b's radix emission finds a node's split among its last 16 candidates.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"

#if defined(__SSE2__) && !defined(__CUDA_ARCH__)
#define OOC_BYTE_LANES 1
#include <emmintrin.h>
#else
#define OOC_BYTE_LANES 0
#endif

namespace ooc {

/// `byte_match_mask` a byte at a time, for back ends without SSE2 (and its test).
OOC_HD inline std::uint32_t byte_match_mask_scalar(const std::uint8_t* bytes, std::uint8_t value) {
  std::uint32_t mask = 0;
  for (std::uint32_t k = 0; k < 16; ++k) mask |= std::uint32_t(bytes[k] == value) << k;
  return mask;
}

/// Bit k set where `bytes[k]` (k < 16) equals `value`; reads exactly the 16 bytes.
OOC_HD inline std::uint32_t byte_match_mask(const std::uint8_t* bytes, std::uint8_t value) {
#if OOC_BYTE_LANES
  return std::uint32_t(_mm_movemask_epi8(
      _mm_cmpeq_epi8(_mm_loadu_si128(reinterpret_cast<const __m128i*>(bytes)), _mm_set1_epi8(char(value)))));
#else
  return byte_match_mask_scalar(bytes, value);
#endif
}

}  // namespace ooc
