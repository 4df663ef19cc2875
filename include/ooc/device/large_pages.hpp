/// \file
/// Large blocks of CPU memory on 2 MiB pages where the OS gives them: the CPU back end's
/// device memory (a GPU's memory is mapped in pages of 2 MiB and more) and the host
/// buffers of a whole scene's size (the build's codes, the final hierarchy). A block of at
/// least `large_page_bytes` is mapped on its own, aligned to 2 MiB, and marked for
/// transparent huge pages (Linux `madvise(MADV_HUGEPAGE)`, as Embree marks its own
/// allocations, `common/sys/alloc.cpp`); smaller blocks come from `operator new`.
///
/// Why: on 4 KiB pages a sweep over hundreds of MiB takes a page fault every 4 KiB when
/// the memory is fresh, and a random walk over it (the traversal's nodes) a TLB miss at
/// nearly every node; on a VM each miss walks two page tables. A block that the OS does not
/// back with huge pages (the mode `never`, or no free 2 MiB frames) behaves as before.
#pragma once

#include <cstddef>
#include <cstdint>
#include <new>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace ooc {

/// Blocks of at least this many bytes are mapped on their own on 2 MiB pages.
inline constexpr std::size_t large_page_bytes = std::size_t(2) << 20;

/// Bytes of memory `allocate_large_pages(bytes)` takes: a large block rounded up to whole
/// 2 MiB pages, a small one as asked.
inline std::size_t large_pages_footprint(std::size_t bytes) {
  return bytes >= large_page_bytes ? (bytes + large_page_bytes - 1) / large_page_bytes * large_page_bytes : bytes;
}

/// Alignment of a small block (below `large_page_bytes`): cudaMalloc's 256 bytes.
inline constexpr std::size_t small_block_alignment = 256;

/// `bytes` of uninitialised memory, aligned to 2 MiB when `bytes >= large_page_bytes`,
/// else to `small_block_alignment`. Throws std::bad_alloc. Free with `free_large_pages`
/// and the same `bytes`.
inline void* allocate_large_pages(std::size_t bytes) {
#if defined(__linux__)
  if (bytes >= large_page_bytes) {
    const std::size_t size = large_pages_footprint(bytes);
    // Map one page more and trim both ends to the first 2 MiB boundary: mmap promises
    // only 4 KiB alignment, and a huge page covers an aligned 2 MiB only.
    const std::size_t mapped = size + large_page_bytes;
    void* p = ::mmap(nullptr, mapped, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (p == MAP_FAILED) throw std::bad_alloc();
    const std::uintptr_t begin = reinterpret_cast<std::uintptr_t>(p);
    const std::uintptr_t aligned = (begin + large_page_bytes - 1) / large_page_bytes * large_page_bytes;
    if (aligned > begin) ::munmap(p, aligned - begin);
    const std::uintptr_t tail = begin + mapped - (aligned + size);
    if (tail > 0) ::munmap(reinterpret_cast<void*>(aligned + size), tail);
    void* block = reinterpret_cast<void*>(aligned);
#if defined(MADV_HUGEPAGE)
    ::madvise(block, size, MADV_HUGEPAGE);  // a hint: refused, the block stays on 4 KiB pages
#endif
    return block;
  }
#endif
  return ::operator new(bytes > 0 ? bytes : 1, std::align_val_t{small_block_alignment});
}

/// Frees a block of `bytes` from `allocate_large_pages`.
inline void free_large_pages(void* p, std::size_t bytes) noexcept {
  if (p == nullptr) return;
#if defined(__linux__)
  if (bytes >= large_page_bytes) {
    ::munmap(p, large_pages_footprint(bytes));
    return;
  }
#endif
  ::operator delete(p, std::align_val_t{small_block_alignment});
}

}  // namespace ooc
