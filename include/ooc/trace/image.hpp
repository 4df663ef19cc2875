/// \file
/// The linear image the path tracer produces (§7): RGB floats, row 0 at the top, plus the
/// figures a run reports about it: a checksum of its exact bits (equal images, equal
/// checksums: the determinism check of `render.image_checksum`) and the count of pixels
/// that are not finite. Writing files lives in `image_io.hpp`.
#pragma once

#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/config.hpp"

namespace ooc {

/// A linear-RGB float image, row-major, top row first, 3 floats a pixel.
struct Image {
  std::uint32_t width = 0;   ///< Pixels per row.
  std::uint32_t height = 0;  ///< Rows.
  std::vector<float> rgb;    ///< 3 * width * height values, pixel (x, y) at 3 * (y * width + x).

  /// An image of `w` x `h` black pixels.
  Image(std::uint32_t w = 0, std::uint32_t h = 0) : width(w), height(h), rgb(std::size_t(3) * w * h, 0.0f) {}
  /// Pixels.
  std::uint64_t pixel_count() const { return std::uint64_t(width) * height; }
  /// Channel `c` (0 red, 1 green, 2 blue) of pixel (x, y).
  float& at(std::uint32_t x, std::uint32_t y, std::uint32_t c) { return rgb[3 * (std::size_t(y) * width + x) + c]; }
  /// Channel `c` of pixel (x, y).
  float at(std::uint32_t x, std::uint32_t y, std::uint32_t c) const {
    return rgb[3 * (std::size_t(y) * width + x) + c];
  }
};

/// A 64-bit hash of the image's exact contents: FNV-1a over the width, the height and the
/// bits of every float (little-endian bytes, row by row), then a SplitMix64 finalizer so
/// that close images give unrelated values. Bit-identical images, and only they (up to
/// collisions), share a checksum; -0 and +0 differ, as their bits do.
inline std::uint64_t image_checksum(const Image& image) {
  std::uint64_t h = 0xCBF29CE484222325ull;  // FNV-1a offset basis
  auto eat = [&h](std::uint32_t word) {
    for (int b = 0; b < 4; ++b) {
      h ^= (word >> (8 * b)) & 0xFFu;
      h *= 0x100000001B3ull;  // FNV prime
    }
  };
  eat(image.width);
  eat(image.height);
  for (float f : image.rgb) eat(float_bits(f));
  h ^= h >> 30;
  h *= 0xBF58476D1CE4E5B9ull;
  h ^= h >> 27;
  h *= 0x94D049BB133111EBull;
  return h ^ (h >> 31);
}

/// Pixels with at least one NaN or infinite channel (the renderer's guards keep this 0).
inline std::uint64_t nonfinite_pixel_count(const Image& image) {
  std::uint64_t bad = 0;
  for (std::size_t p = 0; p + 2 < image.rgb.size(); p += 3)
    if (!std::isfinite(image.rgb[p]) || !std::isfinite(image.rgb[p + 1]) || !std::isfinite(image.rgb[p + 2])) ++bad;
  return bad;
}

/// The sRGB transfer function (IEC 61966-2-1) of a linear value clamped to [0, 1], as an
/// 8-bit code rounded to nearest; NaN maps to 0.
inline std::uint8_t linear_to_srgb8(float linear) {
  if (!(linear > 0.0f)) return 0;
  if (linear >= 1.0f) return 255;
  const float s = linear <= 0.0031308f ? 12.92f * linear : 1.055f * std::pow(linear, 1.0f / 2.4f) - 0.055f;
  const float code = std::floor(s * 255.0f + 0.5f);
  return std::uint8_t(code < 0.0f ? 0.0f : (code > 255.0f ? 255.0f : code));
}

}  // namespace ooc
