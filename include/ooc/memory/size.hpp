/// \file
/// Byte sizes as people write them: `64MiB`, `1.5GiB`, `4096`, `16KiB`, `2GB`. Every place
/// that accepts a size (the arena capacity, `ooc_trace --arena`) parses it here, so that
/// one spelling means one number everywhere; `format_bytes` writes sizes for logs.
///
/// Units: `B` (or none) is bytes; `KiB MiB GiB TiB` and the short `K M G T` are binary
/// (powers of 1024, what memory is sized in); `kB KB MB GB TB` are decimal (powers of 1000,
/// as vendors write them), so `2GB` is 2,000,000,000 bytes and not a surprise. Units are
/// case-insensitive, a space may stand between number and unit, fractions are allowed
/// when the result is a whole number of bytes (`1.5KiB` = 1536, `0.3KiB` is an error).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <numeric>
#include <stdexcept>
#include <string>
#include <string_view>

namespace ooc {

namespace detail {
inline char size_lower(char c) { return (c >= 'A' && c <= 'Z') ? char(c - 'A' + 'a') : c; }

inline bool size_unit_multiplier(std::string_view unit, std::uint64_t& multiplier) {
  std::string u;
  for (char c : unit) u.push_back(size_lower(c));
  struct Unit {
    const char* name;
    std::uint64_t multiplier;
  };
  static constexpr Unit units[] = {
      {"", 1ull},           {"b", 1ull},
      {"k", 1ull << 10},    {"kib", 1ull << 10},  {"kb", 1000ull},
      {"m", 1ull << 20},    {"mib", 1ull << 20},  {"mb", 1000000ull},
      {"g", 1ull << 30},    {"gib", 1ull << 30},  {"gb", 1000000000ull},
      {"t", 1ull << 40},    {"tib", 1ull << 40},  {"tb", 1000000000000ull},
  };
  for (const Unit& candidate : units) {
    if (u == candidate.name) {
      multiplier = candidate.multiplier;
      return true;
    }
  }
  return false;
}

[[noreturn]] inline void size_error(std::string_view text, const char* why) {
  throw std::invalid_argument("ooc: cannot read '" + std::string(text) + "' as a size: " + why +
                              " (write e.g. 4096, 16KiB, 64MiB, 1.5GiB or 2GB)");
}
}  // namespace detail

/// Parses a byte size (`64MiB`, `1.5GiB`, `4096`, `2GB`); throws std::invalid_argument
/// whose message quotes the text when it is not a size.
inline std::uint64_t parse_size(std::string_view text) {
  std::size_t i = 0;
  auto skip_space = [&] {
    while (i < text.size() && (text[i] == ' ' || text[i] == '\t')) ++i;
  };
  skip_space();
  // Integer and fraction digits, kept exactly so that large sizes do not lose bytes to
  // floating point.
  std::uint64_t whole = 0;
  std::uint64_t fraction = 0, fraction_scale = 1;
  std::size_t digits = 0;
  while (i < text.size() && text[i] >= '0' && text[i] <= '9') {
    if (whole > (UINT64_MAX - 9) / 10) detail::size_error(text, "the number is too large");
    whole = whole * 10 + std::uint64_t(text[i] - '0');
    ++i, ++digits;
  }
  if (i < text.size() && text[i] == '.') {
    ++i;
    while (i < text.size() && text[i] >= '0' && text[i] <= '9') {
      if (fraction_scale > UINT64_MAX / 100) detail::size_error(text, "too many fraction digits");
      fraction = fraction * 10 + std::uint64_t(text[i] - '0');
      fraction_scale *= 10;
      ++i, ++digits;
    }
  }
  if (digits == 0) detail::size_error(text, "it does not start with a number");
  skip_space();
  std::size_t unit_end = text.size();
  while (unit_end > i && (text[unit_end - 1] == ' ' || text[unit_end - 1] == '\t')) --unit_end;
  std::uint64_t multiplier = 1;
  if (!detail::size_unit_multiplier(text.substr(i, unit_end - i), multiplier))
    detail::size_error(text, "unknown unit");
  if (whole != 0 && multiplier > UINT64_MAX / whole) detail::size_error(text, "the size overflows 64 bits");
  std::uint64_t bytes = whole * multiplier;
  if (fraction != 0) {
    // fraction / fraction_scale * multiplier must be a whole number of bytes: in lowest
    // terms, the denominator must divide the multiplier.
    const std::uint64_t g = std::gcd(fraction, fraction_scale);
    const std::uint64_t numerator = fraction / g, denominator = fraction_scale / g;
    if (multiplier % denominator != 0) detail::size_error(text, "it is not a whole number of bytes");
    const std::uint64_t step = multiplier / denominator;
    if (numerator > UINT64_MAX / step || numerator * step > UINT64_MAX - bytes)
      detail::size_error(text, "the size overflows 64 bits");
    bytes += numerator * step;
  }
  return bytes;
}

/// Writes `bytes` for logs: exact bytes below 1 KiB, else three significant digits in the
/// largest binary unit (`1.50 GiB`, `64.0 MiB`).
inline std::string format_bytes(std::uint64_t bytes) {
  if (bytes < 1024) return std::to_string(bytes) + " B";
  static constexpr const char* units[] = {"KiB", "MiB", "GiB", "TiB", "PiB", "EiB"};
  double value = double(bytes) / 1024.0;
  int unit = 0;
  while (value >= 1024.0 && unit < 5) value /= 1024.0, ++unit;
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), value < 10.0 ? "%.2f %s" : value < 100.0 ? "%.1f %s" : "%.0f %s", value,
                units[unit]);
  return buffer;
}

}  // namespace ooc
