/// \file
/// Writing the linear image (§7): PNG (sRGB, 8 bits a channel) through stb_image_write
/// from Debian's libstb-dev, and PFM (linear floats, little-endian "PF"), chosen by the
/// extension of the output path.
///
/// How stb is built in: stb_image_write is a single-file library whose implementation is
/// compiled where `STB_IMAGE_WRITE_IMPLEMENTATION` is defined. Debian also ships it
/// prebuilt (libstb.so), but linking that would make every consumer of this header-only
/// library link -lstb. Instead this header compiles a private copy in each translation
/// unit that includes it, with internal linkage (`STB_IMAGE_WRITE_STATIC`) and without
/// stb's own file I/O (`STBI_WRITE_NO_STDIO`: the encoder writes to memory, this header
/// writes the file and reports errors in C++). Private copies cannot collide at link time,
/// so no translation unit has to be "the one". The cost is the encoder's code in each TU
/// that writes images (a few tens of KiB), which only the tools that write files include.
/// A translation unit that includes this header must not include
/// <stb/stb_image_write.h> itself before it (this header stops with an error then).
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/trace/image.hpp"

#if defined(INCLUDE_STB_IMAGE_WRITE_H) && !defined(OOC_STB_IMAGE_WRITE_PRIVATE)
#error "ooc/trace/image_io.hpp compiles a private stb_image_write: include it before <stb/stb_image_write.h>, or not both"
#endif
#ifndef OOC_STB_IMAGE_WRITE_PRIVATE
#define OOC_STB_IMAGE_WRITE_PRIVATE
#define STB_IMAGE_WRITE_STATIC
#define STBI_WRITE_NO_STDIO
#define STB_IMAGE_WRITE_IMPLEMENTATION
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wsign-compare"
#endif
#include <stb/stb_image_write.h>
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
#undef STB_IMAGE_WRITE_IMPLEMENTATION
#endif

namespace ooc {

/// Image file formats `write_image` knows.
enum class ImageFormat {
  png,  ///< 8-bit sRGB, lossless.
  pfm,  ///< 32-bit linear floats (Portable Float Map, "PF", little-endian).
};

/// The format named by the extension of `path` (.png or .pfm, any case); throws
/// std::invalid_argument naming the path and the formats known otherwise.
inline ImageFormat image_format_for(const std::string& path) {
  const std::size_t dot = path.find_last_of('.');
  const std::size_t slash = path.find_last_of("/\\");
  std::string ext = dot == std::string::npos || (slash != std::string::npos && dot < slash) ? "" : path.substr(dot + 1);
  for (char& ch : ext) ch = char(ch >= 'A' && ch <= 'Z' ? ch - 'A' + 'a' : ch);
  if (ext == "png") return ImageFormat::png;
  if (ext == "pfm") return ImageFormat::pfm;
  throw std::invalid_argument("ooc: output image '" + path + "': unknown extension" +
                              (ext.empty() ? std::string() : " '." + ext + "'") + " (known: .png, .pfm)");
}

namespace detail {
/// Writes `bytes` to `path` as the whole file; throws std::runtime_error naming the path.
inline void write_file_bytes(const std::string& path, const void* bytes, std::size_t size) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw std::runtime_error("ooc: cannot open '" + path + "' for writing: " + std::strerror(errno));
  out.write(static_cast<const char*>(bytes), std::streamsize(size));
  out.close();
  if (!out) throw std::runtime_error("ooc: writing '" + path + "' failed");
}
/// stb's write callback: appends to a std::vector<unsigned char>.
inline void append_to_vector(void* context, void* data, int size) {
  auto* out = static_cast<std::vector<unsigned char>*>(context);
  const unsigned char* p = static_cast<const unsigned char*>(data);
  out->insert(out->end(), p, p + size);
}
inline void check_image_shape(const Image& image, const std::string& path) {
  if (image.width == 0 || image.height == 0 || image.rgb.size() != std::size_t(3) * image.width * image.height)
    throw std::invalid_argument("ooc: cannot write '" + path + "': the image is empty or its pixel array has the wrong size");
}
}  // namespace detail

/// Writes `image` as an 8-bit sRGB PNG (each channel clamped to [0, 1], then the sRGB
/// curve, `linear_to_srgb8`). Throws std::runtime_error naming the path on failure.
inline void write_png(const std::string& path, const Image& image) {
  detail::check_image_shape(image, path);
  if (image.width > 0x7FFFFFFFu / 3 || image.height > 0x7FFFFFFFu)
    throw std::invalid_argument("ooc: cannot write '" + path + "': too large for PNG");
  std::vector<unsigned char> pixels(image.rgb.size());
  for (std::size_t i = 0; i < pixels.size(); ++i) pixels[i] = linear_to_srgb8(image.rgb[i]);
  std::vector<unsigned char> encoded;
  const int ok = stbi_write_png_to_func(detail::append_to_vector, &encoded, int(image.width), int(image.height), 3,
                                        pixels.data(), int(3 * image.width));
  if (ok == 0) throw std::runtime_error("ooc: PNG encoding of '" + path + "' failed");
  detail::write_file_bytes(path, encoded.data(), encoded.size());
}

/// Writes `image` as a PFM: the header "PF\n<width> <height>\n-1\n" (negative scale:
/// little-endian), then the floats, rows bottom to top as the format defines. Values are
/// written as they are (linear, unclamped, non-finite ones too).
inline void write_pfm(const std::string& path, const Image& image) {
  detail::check_image_shape(image, path);
  const std::string header = "PF\n" + std::to_string(image.width) + " " + std::to_string(image.height) + "\n-1\n";
  std::vector<unsigned char> bytes(header.begin(), header.end());
  bytes.reserve(header.size() + 4 * image.rgb.size());
  for (std::uint32_t row = image.height; row-- > 0;) {
    const float* src = image.rgb.data() + std::size_t(3) * row * image.width;
    for (std::size_t i = 0; i < std::size_t(3) * image.width; ++i) {
      const std::uint32_t bits = float_bits(src[i]);  // explicit little-endian bytes: any host
      for (int b = 0; b < 4; ++b) bytes.push_back(static_cast<unsigned char>((bits >> (8 * b)) & 0xFFu));
    }
  }
  detail::write_file_bytes(path, bytes.data(), bytes.size());
}

/// Writes `image` in the format the extension of `path` names (.png or .pfm); throws
/// std::invalid_argument for another extension, std::runtime_error when writing fails.
inline void write_image(const std::string& path, const Image& image) {
  switch (image_format_for(path)) {
    case ImageFormat::png: write_png(path, image); break;
    case ImageFormat::pfm: write_pfm(path, image); break;
  }
}

}  // namespace ooc
