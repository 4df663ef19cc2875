/// \file
/// Binary operators for reductions and scans: small POD functors that a kernel can hold
/// by value, so that the same scan source runs on every back end (no std::function, no
/// captured lambdas crossing the host/device boundary).
#pragma once

#include "ooc/config.hpp"

namespace ooc {

/// a + b: the sum, with 0 as identity.
struct Plus {
  /// Returns a + b.
  template <class T>
  OOC_HD T operator()(const T& a, const T& b) const {
    return static_cast<T>(a + b);
  }
};

/// min(a, b), with the type's largest value as identity.
struct Min {
  /// Returns the smaller of a and b (a on ties, so the op is order-stable).
  template <class T>
  OOC_HD T operator()(const T& a, const T& b) const {
    return b < a ? b : a;
  }
};

/// max(a, b), with the type's lowest value as identity.
struct Max {
  /// Returns the larger of a and b (a on ties).
  template <class T>
  OOC_HD T operator()(const T& a, const T& b) const {
    return a < b ? b : a;
  }
};

/// a | b, with 0 as identity.
struct BitOr {
  /// Returns a | b.
  template <class T>
  OOC_HD T operator()(const T& a, const T& b) const {
    return static_cast<T>(a | b);
  }
};

}  // namespace ooc
