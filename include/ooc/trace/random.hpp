/// \file
/// Counter-based random numbers for the path tracer (§7): every number is a pure function
/// of (pixel, sample, bounce, dimension, seed), so an image is bit-identical whatever the
/// thread count, the arena size, the order in which rays are traced or requests served.
/// There is no generator state to share, split or advance.
///
/// The function is Philox4x32-10 (Salmon, Moraes, Dror, Shaw, "Parallel Random Numbers: As
/// Easy as 1, 2, 3", SC 2011): a 128-bit counter and a 64-bit key go through ten rounds of
/// multiply-xor bijections; it passes BigCrush with any counter pattern, including the
/// structured ones used here, and costs a few integer multiplies on any back end.
#pragma once

#include <cstdint>

#include "ooc/config.hpp"

namespace ooc {

/// Four 32-bit outputs of one Philox call.
struct Philox4x32 {
  std::uint32_t v[4];  ///< The outputs.
};

/// Philox4x32-10 of `counter` under `key`, as Random123 defines it (its known-answer
/// vectors hold: tests check them).
OOC_HD inline Philox4x32 philox4x32_10(const std::uint32_t counter[4], const std::uint32_t key[2]) {
  constexpr std::uint32_t m0 = 0xD2511F53u, m1 = 0xCD9E8D57u;  // round multipliers
  constexpr std::uint32_t w0 = 0x9E3779B9u, w1 = 0xBB67AE85u;  // Weyl key increments
  std::uint32_t c0 = counter[0], c1 = counter[1], c2 = counter[2], c3 = counter[3];
  std::uint32_t k0 = key[0], k1 = key[1];
  for (int round = 0; round < 10; ++round) {
    const std::uint64_t p0 = std::uint64_t(m0) * c0, p1 = std::uint64_t(m1) * c2;
    const std::uint32_t hi0 = std::uint32_t(p0 >> 32), lo0 = std::uint32_t(p0);
    const std::uint32_t hi1 = std::uint32_t(p1 >> 32), lo1 = std::uint32_t(p1);
    c0 = hi1 ^ c1 ^ k0;
    c1 = lo1;
    c2 = hi0 ^ c3 ^ k1;
    c3 = lo0;
    k0 += w0;
    k1 += w1;
  }
  return Philox4x32{{c0, c1, c2, c3}};
}

/// A 32-bit word as a float uniform in [0, 1): its top 24 bits times 2^-24, so every value
/// is exact and 1 is never reached (a float has 24 significand bits).
OOC_HD inline float uniform_float(std::uint32_t bits) { return float(bits >> 8) * (1.0f / 16777216.0f); }

/// Four uniform floats in [0, 1): dimensions 4*group .. 4*group+3 of (pixel, sample,
/// bounce) under `seed`. One Philox call; the path tracer draws its numbers a group at a
/// time. Counter: (pixel low, pixel high, sample, bounce | group << 16); key: the seed.
OOC_HD inline void random_group(std::uint64_t pixel, std::uint32_t sample, std::uint32_t bounce, std::uint32_t group,
                                std::uint64_t seed, float out[4]) {
  const std::uint32_t counter[4] = {std::uint32_t(pixel), std::uint32_t(pixel >> 32), sample,
                                    (bounce & 0xFFFFu) | (group << 16)};
  const std::uint32_t key[2] = {std::uint32_t(seed), std::uint32_t(seed >> 32)};
  const Philox4x32 r = philox4x32_10(counter, key);
  for (int i = 0; i < 4; ++i) out[i] = uniform_float(r.v[i]);
}

/// The uniform float in [0, 1) of dimension `dimension` of (pixel, sample, bounce) under
/// `seed`: the same value `random_group` gives for that dimension. Bounces below 2^16 and
/// dimensions below 2^18 are distinct streams.
OOC_HD inline float random_uniform(std::uint64_t pixel, std::uint32_t sample, std::uint32_t bounce,
                                   std::uint32_t dimension, std::uint64_t seed) {
  float group[4];
  random_group(pixel, sample, bounce, dimension / 4, seed, group);
  return group[dimension % 4];
}

}  // namespace ooc
