/// \file
/// Device-wide segmented scans driven by head flags: a nonzero `heads[i]` starts a new
/// segment at i (item 0 always starts one), and the scan restarts there. The builder
/// fills the triangle references of every node with it (TIP from NSF, §5.2.3): NSF holds
/// 1s with each node's start index at its head, and the inclusive segmented sum of NSF is
/// start, start+1, ... within each node.
///
/// It is the plain tile scan over (flag, value) pairs with the segmented operator
/// (f1, a) . (f2, b) = (f1 | f2, f2 ? b : a op b), which is associative whenever `op` is
/// (Blelloch 1990), so it inherits the fixed association and determinism of `device_scan.hpp`.
#pragma once

#include <cstddef>
#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/device/temp_storage.hpp"

namespace ooc {

namespace detail {

/// A value with the flag "a segment starts in the range it combines".
template <class T>
struct SegmentedValue {
  std::uint32_t head;
  T value;
};

/// The segmented operator over `SegmentedValue`s.
template <class T, class Op>
struct SegmentedOp {
  Op op;
  OOC_HD SegmentedValue<T> operator()(const SegmentedValue<T>& a, const SegmentedValue<T>& b) const {
    return SegmentedValue<T>{a.head | b.head, b.head != 0 ? b.value : op(a.value, b.value)};
  }
};

/// Loads (heads[i] != 0, in[i]).
template <class T, class Flag>
struct LoadSegmented {
  const T* in;
  const Flag* heads;
  OOC_HD SegmentedValue<T> operator()(std::uint64_t i) const {
    return SegmentedValue<T>{heads[i] != 0 ? 1u : 0u, in[i]};
  }
};

/// Stores the inclusive (`Inclusive`) or exclusive segmented result of item i.
template <class T, class Op, bool Inclusive>
struct StoreSegmented {
  T* out;
  Op op;
  T identity;
  OOC_HD void operator()(std::uint64_t i, const SegmentedValue<T>& prefix, const SegmentedValue<T>& x) const {
    if (Inclusive)
      out[i] = x.head != 0 ? x.value : op(prefix.value, x.value);
    else
      out[i] = x.head != 0 ? identity : prefix.value;
  }
};

template <bool Inclusive, class Device, class T, class Flag, class Op>
void segmented_scan(Device& device, const T* in, const Flag* heads, T* out, std::uint64_t n, Op op, T identity,
                    void* temp, std::size_t temp_bytes, const char* name, const ScanLabels& labels);

}  // namespace detail

/// Temporary bytes the segmented scans need for `n` values of `T`.
template <class T>
constexpr std::size_t device_segmented_scan_temp_bytes(std::uint64_t n) {
  return temp_alignment_slack + detail::tile_scan_levels_bytes<detail::SegmentedValue<T>>(n);
}

/// Inclusive segmented scan: out[i] = in[s] op ... op in[i], s the last head at or before
/// i. `heads` holds one flag per item (any integral type, nonzero = head); `out` may be
/// `in`. `temp` holds `device_segmented_scan_temp_bytes<T>(n)` bytes, else
/// std::invalid_argument.
template <class Device, class T, class Flag, class Op>
void device_segmented_inclusive_scan(Device& device, const T* in, const Flag* heads, T* out, std::uint64_t n, Op op,
                                     T identity, void* temp, std::size_t temp_bytes) {
  detail::segmented_scan<true>(
      device, in, heads, out, n, op, identity, temp, temp_bytes, "device_segmented_inclusive_scan",
      detail::ScanLabels{"segmented_scan.reduce", "segmented_scan.downsweep", "segmented_scan.single"});
}

/// Exclusive segmented scan: out[i] = in[s] op ... op in[i-1], and the identity at every
/// head (s as above). Arguments as `device_segmented_inclusive_scan`.
template <class Device, class T, class Flag, class Op>
void device_segmented_exclusive_scan(Device& device, const T* in, const Flag* heads, T* out, std::uint64_t n, Op op,
                                     T identity, void* temp, std::size_t temp_bytes) {
  detail::segmented_scan<false>(
      device, in, heads, out, n, op, identity, temp, temp_bytes, "device_segmented_exclusive_scan",
      detail::ScanLabels{"segmented_scan.reduce", "segmented_scan.downsweep", "segmented_scan.single"});
}

template <bool Inclusive, class Device, class T, class Flag, class Op>
void detail::segmented_scan(Device& device, const T* in, const Flag* heads, T* out, std::uint64_t n, Op op,
                            T identity, void* temp, std::size_t temp_bytes, const char* name,
                            const ScanLabels& labels) {
  using Pair = SegmentedValue<T>;
  require_temp_bytes(name, device_segmented_scan_temp_bytes<T>(n), temp, temp_bytes);
  if (n == 0) return;
  TempCarver carver(temp);
  tile_scan(device, n, LoadSegmented<T, Flag>{in, heads}, StoreSegmented<T, Op, Inclusive>{out, op, identity},
            SegmentedOp<T, Op>{op}, Pair{0u, identity}, carver.rest(), static_cast<Pair*>(nullptr), labels);
}

}  // namespace ooc
