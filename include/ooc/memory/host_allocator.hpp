/// \file
/// The allocator of the host arrays a scene's size (the build's codes and its sort's
/// scratch, the final hierarchy's segments): large blocks on 2 MiB pages
/// (`device/large_pages.hpp`), and a `resize` that leaves new elements unwritten.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <new>
#include <type_traits>
#include <utility>
#include <vector>

#include "ooc/device/large_pages.hpp"

namespace ooc {

/// `std::allocator`, except that blocks of at least `large_page_bytes` are mapped on
/// 2 MiB pages, and that `resize` leaves the elements it adds default-initialised (for
/// plain words: unwritten) instead of zero-filled. The build fills these arrays by copies
/// from the device: a zero-fill first was one more pass over the largest host arrays, and
/// on 4 KiB pages the copy into fresh memory cost a page fault every 4 KiB (4M triangles,
/// 300 MB of segments: 90-100 ms, against 20-35 ms on huge pages, on the 2-core VM).
template <class T>
struct HostAllocator {
  using value_type = T;  ///< The element type.
  /// The same allocator for another type.
  template <class U>
  struct rebind {
    using other = HostAllocator<U>;  ///< The rebound allocator.
  };
  HostAllocator() = default;
  /// Converts from the allocator of another type (it holds no state).
  template <class U>
  HostAllocator(const HostAllocator<U>&) noexcept {}

  /// Room for `count` elements, uninitialised.
  T* allocate(std::size_t count) {
    if (count > std::size_t(-1) / sizeof(T)) throw std::bad_array_new_length();
    static_assert(alignof(T) <= small_block_alignment, "over-aligned element type");
    return static_cast<T*>(allocate_large_pages(count * sizeof(T)));
  }
  /// Frees room for `count` elements from `allocate(count)`.
  void deallocate(T* p, std::size_t count) noexcept { free_large_pages(p, count * sizeof(T)); }

  /// Default-initialises `*p` (no zero-fill).
  template <class U>
  void construct(U* p) noexcept(std::is_nothrow_default_constructible<U>::value) {
    ::new (static_cast<void*>(p)) U;
  }
  /// Constructs `*p` from `args`, as std::allocator does.
  template <class U, class... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }

  /// Every HostAllocator frees what any other allocated.
  template <class U>
  bool operator==(const HostAllocator<U>&) const noexcept {
    return true;
  }
  /// See `operator==`.
  template <class U>
  bool operator!=(const HostAllocator<U>&) const noexcept {
    return false;
  }
};

/// A host array a scene's size (see `HostAllocator`).
template <class T>
using HostVector = std::vector<T, HostAllocator<T>>;

/// Bytes from which `touch_host_pages` spreads its work over the OpenMP threads.
inline constexpr std::size_t parallel_touch_from = std::size_t(4) << 20;

/// Maps the pages of fresh memory [data, data + bytes) now, by writing a zero in every
/// 4 KiB: from `parallel_touch_from` bytes up, from the OpenMP threads (their default
/// count), each a contiguous share. Only for memory the caller will overwrite whole (what
/// was there is lost).
///
/// Why: the first write to a page costs its mapping and zero-fill, and on a VM whose host
/// backs the guest's memory lazily much more (the 2-core CI VM: 300 MiB first written from
/// one thread in 270-450 ms, from two in 120-165 ms). Arrays that a small arena fills by
/// many small downloads (1 MiB rounds) take those faults one page at a time, the
/// copy's other worker waiting on the same 2 MiB page: touched first, they fault in
/// parallel, and the copies go to mapped memory.
inline void touch_host_pages(void* data, std::size_t bytes) {
  constexpr std::size_t page = 4096;
  unsigned char* const first = static_cast<unsigned char*>(data);
  const std::int64_t pages = std::int64_t((bytes + page - 1) / page);
#pragma omp parallel for schedule(static) if (bytes >= parallel_touch_from)
  for (std::int64_t i = 0; i < pages; ++i) first[std::size_t(i) * page] = 0;
  if (bytes > 0) first[bytes - 1] = 0;  // the last page, when `data` is not on a page start
}

}  // namespace ooc
