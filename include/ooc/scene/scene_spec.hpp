/// \file
/// Names of built-in (procedural) scenes on the command line:
/// `builtin:NAME[:KEY=VALUE]...`, e.g. `builtin:shelves:copies=300:model=bunny`. The
/// parser only splits and checks syntax; each scene checks its own keys and values, and
/// every error lists what exists.
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace ooc {

/// Prefix of every built-in scene name.
inline constexpr const char* builtin_scene_prefix = "builtin:";

/// A parsed `builtin:` name: the scene and its key=value parameters, in order.
struct SceneSpec {
  std::string name;                                        ///< e.g. "shelves".
  std::vector<std::pair<std::string, std::string>> params;  ///< e.g. {{"copies", "300"}}.
  std::string text;                                        ///< The spec as written, for messages.

  /// The value of `key`, or nullptr when absent (the last one wins when repeated).
  const std::string* find(const std::string& key) const {
    const std::string* found = nullptr;
    for (const auto& kv : params)
      if (kv.first == key) found = &kv.second;
    return found;
  }
};

/// True when `spec` names a built-in scene.
inline bool is_builtin_scene(const std::string& spec) { return spec.rfind(builtin_scene_prefix, 0) == 0; }

/// Splits `builtin:NAME:k=v:...`; throws std::invalid_argument on bad syntax.
inline SceneSpec parse_scene_spec(const std::string& spec) {
  if (!is_builtin_scene(spec)) throw std::invalid_argument("ooc: '" + spec + "' is not a builtin: scene name");
  SceneSpec out;
  out.text = spec;
  std::vector<std::string> parts;
  std::size_t at = std::string(builtin_scene_prefix).size();
  for (;;) {
    std::size_t colon = spec.find(':', at);
    parts.push_back(spec.substr(at, colon == std::string::npos ? std::string::npos : colon - at));
    if (colon == std::string::npos) break;
    at = colon + 1;
  }
  out.name = parts[0];
  if (out.name.empty()) throw std::invalid_argument("ooc: '" + spec + "': missing scene name after builtin:");
  for (std::size_t i = 1; i < parts.size(); ++i) {
    std::size_t eq = parts[i].find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == parts[i].size())
      throw std::invalid_argument("ooc: '" + spec + "': parameter '" + parts[i] + "' is not KEY=VALUE");
    out.params.emplace_back(parts[i].substr(0, eq), parts[i].substr(eq + 1));
  }
  return out;
}

/// Parses a count with an optional k, M or G suffix (powers of 1000); throws
/// std::invalid_argument naming `what` when it is not one.
inline std::uint64_t parse_count(const std::string& value, const std::string& what) {
  std::uint64_t scale = 1;
  std::string digits = value;
  if (!digits.empty()) {
    char s = digits.back();
    if (s == 'k' || s == 'K') scale = 1000ull;
    if (s == 'm' || s == 'M') scale = 1000000ull;
    if (s == 'g' || s == 'G') scale = 1000000000ull;
    if (scale != 1) digits.pop_back();
  }
  bool ok = !digits.empty() && digits.find_first_not_of("0123456789") == std::string::npos && digits.size() <= 15;
  if (!ok) throw std::invalid_argument("ooc: " + what + "=" + value + " is not a count (digits, optional k/M/G)");
  return std::stoull(digits) * scale;
}

/// Parses a finite number; throws std::invalid_argument naming `what` when it is not one.
inline double parse_number(const std::string& value, const std::string& what) {
  errno = 0;
  char* end = nullptr;
  double d = std::strtod(value.c_str(), &end);
  if (value.empty() || end != value.c_str() + value.size() || errno == ERANGE || !std::isfinite(d))
    throw std::invalid_argument("ooc: " + what + "=" + value + " is not a finite number");
  return d;
}

}  // namespace ooc
