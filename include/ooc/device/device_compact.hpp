/// \file
/// Device-wide stream compaction: keeps the items whose flag is set (or for which a
/// predicate holds), in their input order, and returns how many. Stable and deterministic
/// because every kept item's output slot is an exclusive scan of the keep flags (a tile
/// scan from `device_scan.hpp`), never an atomic counter.
#pragma once

#include <cstddef>
#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/device/temp_storage.hpp"

namespace ooc {

namespace detail {

/// Loads 1 when flags[i] is nonzero, else 0.
template <class Flag>
struct LoadFlag {
  const Flag* flags;
  OOC_HD std::uint64_t operator()(std::uint64_t i) const { return flags[i] != 0 ? 1u : 0u; }
};

/// Loads 1 when pred(in[i]) holds, else 0.
template <class T, class Pred>
struct LoadPredicate {
  const T* in;
  Pred pred;
  OOC_HD std::uint64_t operator()(std::uint64_t i) const { return pred(in[i]) ? 1u : 0u; }
};

/// Copies a kept item to its slot: out[rank] = in[i].
template <class T>
struct StoreKept {
  const T* in;
  T* out;
  OOC_HD void operator()(std::uint64_t i, std::uint64_t rank, std::uint64_t keep) const {
    if (keep != 0) out[rank] = in[i];
  }
};

template <class Device, class T, class Load>
std::uint64_t compact(Device& device, const T* in, T* out, std::uint64_t n, Load load, void* temp,
                      std::size_t temp_bytes, const char* name);

}  // namespace detail

/// Temporary bytes the compactions need for `n` items (of any type).
constexpr std::size_t device_compact_temp_bytes(std::uint64_t n) {
  return temp_alignment_slack + temp_array_bytes<std::uint64_t>(1) + detail::tile_scan_levels_bytes<std::uint64_t>(n);
}

/// Copies every `in[i]` with a nonzero `flags[i]` to the front of `out`, in input order;
/// returns their count (read back through `device.copy_to_host`). `out` must not overlap
/// `in`. `temp` holds `device_compact_temp_bytes(n)` bytes, else std::invalid_argument.
template <class Device, class T, class Flag>
std::uint64_t device_compact_flagged(Device& device, const T* in, const Flag* flags, T* out, std::uint64_t n,
                                     void* temp, std::size_t temp_bytes) {
  return detail::compact(device, in, out, n, detail::LoadFlag<Flag>{flags}, temp, temp_bytes,
                         "device_compact_flagged");
}

/// Copies every `in[i]` for which `pred(in[i])` holds to the front of `out`, in input
/// order; returns their count. `pred` is a POD functor (it runs inside kernels). Otherwise
/// as `device_compact_flagged`.
template <class Device, class T, class Pred>
std::uint64_t device_compact_if(Device& device, const T* in, T* out, std::uint64_t n, Pred pred, void* temp,
                                std::size_t temp_bytes) {
  return detail::compact(device, in, out, n, detail::LoadPredicate<T, Pred>{in, pred}, temp, temp_bytes,
                         "device_compact_if");
}

template <class Device, class T, class Load>
std::uint64_t detail::compact(Device& device, const T* in, T* out, std::uint64_t n, Load load, void* temp,
                              std::size_t temp_bytes, const char* name) {
  require_temp_bytes(name, device_compact_temp_bytes(n), temp, temp_bytes);
  if (n == 0) return 0;
  TempCarver carver(temp);
  std::uint64_t* count = carver.template take<std::uint64_t>(1);
  tile_scan(device, n, load, StoreKept<T>{in, out}, Plus{}, std::uint64_t(0), carver.rest(), count,
            ScanLabels{"compact.reduce", "compact.scatter", "compact.single"});
  std::uint64_t result = 0;
  device.copy_to_host(&result, count, sizeof(result));
  return result;
}

}  // namespace ooc
