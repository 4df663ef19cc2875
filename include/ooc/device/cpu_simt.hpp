/// \file
/// The CPU SIMT emulation back end: runs the blocks of a grid in parallel with OpenMP and
/// the threads of each block in barrier-separated phases, with real per-block shared
/// storage. A debug mode runs every phase's threads in a shuffled order and poisons
/// shared storage at the start of each block, which exposes races and uninitialised reads
/// that an in-order loop hides.
#pragma once

#include <omp.h>
#if defined(__SSE2__) && defined(__x86_64__)
#include <emmintrin.h>
#endif

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <memory>
#include <new>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/host_copy.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/large_pages.hpp"

namespace ooc {

/// Options of the CPU SIMT back end.
struct CpuSimtOptions {
  int threads = 0;        ///< OpenMP threads that run blocks; 0 = the OpenMP default.
  bool shuffle = false;   ///< Debug mode: shuffled thread order in each phase, poisoned shared storage.
  std::uint64_t seed = 0x243F6A8885A308D3ull;  ///< Seed of the shuffled orders (debug mode).
  /// The cache the device reports (`CpuSimtDevice::cache_bytes`); 0 = the CPU's
  /// last-level cache. Tests set it to take either side of a cache-size decision.
  std::size_t cache_bytes = 0;
  /// Whether kernels may read inputs from host memory and write results into it
  /// (`host_input`, `host_output`): true here, where device memory is host memory. Tests
  /// turn it off to run the callers' other path, device buffers with their uploads and
  /// downloads, as on a discrete GPU.
  bool host_access = true;
};

/// Bytes and copies a device made across the host/device boundary, as the device itself
/// saw them: the check that every such copy was also counted by the arena.
struct DeviceCopyCounts {
  std::uint64_t to_device_bytes = 0;      ///< Bytes copied host -> device.
  std::uint64_t to_device_transfers = 0;  ///< Copies host -> device.
  std::uint64_t to_host_bytes = 0;        ///< Bytes copied device -> host.
  std::uint64_t to_host_transfers = 0;    ///< Copies device -> host.
  /// Of `to_device_bytes`, those kernels read where they lay in host memory (`host_input`).
  std::uint64_t mapped_to_device_bytes = 0;
  /// Of `to_host_bytes`, those kernels wrote straight into host memory (`host_output`).
  std::uint64_t mapped_to_host_bytes = 0;
};

/// Launch count and wall time of every kernel label, for statistics and logs.
struct KernelStats {
  std::uint64_t launches = 0;  ///< Number of launches with this label.
  std::uint64_t blocks = 0;    ///< Blocks run, over all launches.
  double seconds = 0.0;        ///< Wall time, over all launches.
};

namespace detail {
/// `copy_streaming` on the CPU: x86 non-temporal stores (SSE2, which every x86-64 has) for
/// 4- and 8-byte items, 16 bytes at a time once the destination is aligned; a plain
/// copy elsewhere. The stores bypass the caches and skip the read of the lines they fill.
/// (Plain stores for the partial lines at a run's ends measured slower.)
template <class T>
inline void copy_streaming(T* to, const T* from, std::uint32_t count) {
#if defined(__SSE2__) && defined(__x86_64__)
  if constexpr ((sizeof(T) == 4 || sizeof(T) == 8) && alignof(T) == sizeof(T)) {
    using Word = std::conditional_t<sizeof(T) == 8, long long, int>;
    auto store_one = [&](std::uint32_t q) {
      Word w;
      std::memcpy(&w, from + q, sizeof(T));
      if constexpr (sizeof(T) == 8)
        _mm_stream_si64(reinterpret_cast<long long*>(to + q), w);
      else
        _mm_stream_si32(reinterpret_cast<int*>(to + q), w);
    };
    std::uint32_t q = 0;
    for (; q < count && (reinterpret_cast<std::uintptr_t>(to + q) & 15u) != 0; ++q) store_one(q);
    constexpr std::uint32_t per_vector = 16 / sizeof(T);
    for (; q + per_vector <= count; q += per_vector)
      _mm_stream_si128(reinterpret_cast<__m128i*>(to + q), _mm_loadu_si128(reinterpret_cast<const __m128i*>(from + q)));
    for (; q < count; ++q) store_one(q);
    return;
  }
#endif
  for (std::uint32_t q = 0; q < count; ++q) to[q] = from[q];
}

/// The CPU's last-level cache in bytes: the largest cache Linux lists for CPU 0 (sysfs
/// `cache/index*/size`, e.g. "32768K"; glibc's sysconf value can be the sum over a whole
/// socket), 32 MiB when there is none to read.
inline std::size_t last_level_cache_bytes() {
  std::size_t largest = 0;
  for (int index = 0; index < 8; ++index) {
    std::ifstream in("/sys/devices/system/cpu/cpu0/cache/index" + std::to_string(index) + "/size");
    std::size_t value = 0;
    char unit = 0;
    if (!(in >> value)) continue;
    if (in >> unit) value <<= unit == 'K' ? 10 : unit == 'M' ? 20 : unit == 'G' ? 30 : 0;
    largest = value > largest ? value : largest;
  }
  return largest > 0 ? largest : std::size_t(32) << 20;
}

/// This thread's block shared storage: a 64-byte aligned buffer of at least `bytes` that
/// lives as long as the thread and only grows, so that a launch's workers (OpenMP keeps
/// its threads between parallel regions) take no allocation per launch; a fresh mapping
/// per launch also page-faulted every block's first touch of it.
inline void* worker_shared_storage(std::size_t bytes) {
  struct Buffer {
    void* data = nullptr;
    std::size_t bytes = 0;
    ~Buffer() { ::operator delete(data, std::align_val_t(64)); }
  };
  thread_local Buffer buffer;
  if (buffer.bytes < bytes) {
    ::operator delete(buffer.data, std::align_val_t(64));
    buffer.data = nullptr;  // an exception below leaves no dangling buffer
    buffer.bytes = 0;
    buffer.data = ::operator new(bytes, std::align_val_t(64));
    buffer.bytes = bytes;
  }
  return buffer.data;
}

/// Orders this thread's streaming stores before what follows (they are weakly ordered).
inline void streaming_store_fence() {
#if defined(__SSE2__) && defined(__x86_64__)
  _mm_sfence();
#endif
}

/// SplitMix64: a counter-based generator, so a shuffled order depends only on its inputs.
inline std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

template <class T>
T atomic_cas_loop_min(T* address, T value) {
  T old = __atomic_load_n(address, __ATOMIC_RELAXED);
  while (value < old &&
         !__atomic_compare_exchange_n(address, &old, value, true, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {
  }
  return old;
}
template <class T>
T atomic_cas_loop_max(T* address, T value) {
  T old = __atomic_load_n(address, __ATOMIC_RELAXED);
  while (value > old &&
         !__atomic_compare_exchange_n(address, &old, value, true, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {
  }
  return old;
}
}  // namespace detail

/// The context a kernel sees on the CPU SIMT back end: one block of `BlockThreads`
/// threads. `phase` runs a per-thread body for every thread of the block and then acts as
/// the block barrier.
template <std::uint32_t BlockThreads>
class CpuBlock {
 public:
  /// Threads in this block (the kernel's `block_threads`).
  static constexpr std::uint32_t threads = BlockThreads;

  CpuBlock(std::uint32_t block_index, std::uint32_t grid_blocks, std::uint32_t* shuffle_order,
           std::uint64_t shuffle_seed)
      : index_(block_index), grid_blocks_(grid_blocks), order_(shuffle_order), seed_(shuffle_seed) {}

  /// Index of this block in the grid (CUDA `blockIdx.x`).
  std::uint32_t index() const { return index_; }
  /// Blocks in the grid (CUDA `gridDim.x`).
  std::uint32_t grid_blocks() const { return grid_blocks_; }
  /// Index of thread `t` of this block in the whole grid.
  std::uint64_t global_thread(std::uint32_t t) const {
    return std::uint64_t(index_) * BlockThreads + t;
  }
  /// Threads in the whole grid.
  std::uint64_t grid_threads() const { return std::uint64_t(grid_blocks_) * BlockThreads; }

  /// Runs `body(t)` for every thread `t` of the block, then synchronises the block: every
  /// write of this phase is visible to every thread in the next one.
  template <class Body>
  OOC_FORCE_INLINE void phase(Body&& body) {
    if (order_ == nullptr) {
      for (std::uint32_t t = 0; t < BlockThreads; ++t) body(t);
    } else {
      shuffle_order();
      for (std::uint32_t k = 0; k < BlockThreads; ++k) body(order_[k]);
    }
  }

  // Device-wide atomics on global memory (any block may touch the word at the same time).
  /// Atomically adds `v` to `*p`; returns the old value.
  template <class T>
  T atomic_add(T* p, T v) const {
    return __atomic_fetch_add(p, v, __ATOMIC_RELAXED);
  }
  /// Atomically ORs `v` into `*p`; returns the old value.
  template <class T>
  T atomic_or(T* p, T v) const {
    return __atomic_fetch_or(p, v, __ATOMIC_RELAXED);
  }
  /// Atomically ANDs `v` into `*p`; returns the old value.
  template <class T>
  T atomic_and(T* p, T v) const {
    return __atomic_fetch_and(p, v, __ATOMIC_RELAXED);
  }
  /// Atomically stores min(`*p`, `v`); returns the old value.
  template <class T>
  T atomic_min(T* p, T v) const {
    return detail::atomic_cas_loop_min(p, v);
  }
  /// Atomically stores max(`*p`, `v`); returns the old value.
  template <class T>
  T atomic_max(T* p, T v) const {
    return detail::atomic_cas_loop_max(p, v);
  }
  /// Atomically replaces `*p` by `desired` if it equals `expected`; returns the old value.
  template <class T>
  T atomic_cas(T* p, T expected, T desired) const {
    __atomic_compare_exchange_n(p, &expected, desired, false, __ATOMIC_RELAXED, __ATOMIC_RELAXED);
    return expected;
  }
  /// Reads `*p` that other blocks may be writing atomically.
  template <class T>
  T atomic_load(const T* p) const {
    return __atomic_load_n(p, __ATOMIC_RELAXED);
  }

  /// Copies `from[0..count)` to global memory at `to` with streaming stores where the
  /// hardware has them (x86 non-temporal stores; CUDA's `__stcs` on a GPU back end): for
  /// output this launch does not read again, whose cached stores would first read every
  /// line they write. The launch ends with a store fence, so the copies are visible to
  /// the host and to later launches; this launch must not read them.
  template <class T>
  OOC_FORCE_INLINE void copy_streaming(T* to, const T* from, std::uint32_t count) const {
    detail::copy_streaming(to, from, count);
  }

  /// Adds `v` to a word of this block's shared storage; returns the old value. Only the
  /// threads of this block touch it, and on the CPU they never run at the same time.
  template <class T>
  T block_atomic_add(T* p, T v) const {
    T old = *p;
    *p = old + v;
    return old;
  }

 private:
  void shuffle_order() {
    std::uint64_t state = detail::splitmix64(seed_ ^ (std::uint64_t(index_) << 32) ^ phase_counter_++);
    for (std::uint32_t t = 0; t < BlockThreads; ++t) order_[t] = t;
    for (std::uint32_t t = BlockThreads - 1; t > 0; --t) {
      state = detail::splitmix64(state);
      std::uint32_t j = std::uint32_t(state % (t + 1));
      std::uint32_t tmp = order_[t];
      order_[t] = order_[j];
      order_[j] = tmp;
    }
  }

  std::uint32_t index_;
  std::uint32_t grid_blocks_;
  std::uint32_t* order_;
  std::uint64_t seed_;
  std::uint64_t phase_counter_ = 0;
};

/// The CPU SIMT device: launches kernels, owns the (host) allocations that stand for
/// device memory, and copies between host and device memory. The memory layer's arena is
/// the only caller of `allocate` and the copies, so that traffic is always counted.
class CpuSimtDevice {
 public:
  /// Bytes of shared storage a block may declare: an H100 SM's opt-in maximum (227 KiB).
  static constexpr std::size_t max_shared_bytes = 227 * 1024;
  /// Most blocks in one launch (CUDA's `gridDim.x` limit).
  static constexpr std::uint64_t max_grid_blocks = 0x7FFFFFFFull;
  /// Alignment of every device allocation, as `cudaMalloc` gives.
  static constexpr std::size_t allocation_alignment = 256;

  explicit CpuSimtDevice(CpuSimtOptions options = {}) : options_(options),
        cache_bytes_(options.cache_bytes > 0 ? options.cache_bytes : detail::last_level_cache_bytes()) {}

  /// The options this device was made with.
  const CpuSimtOptions& options() const { return options_; }
  /// OpenMP threads that run blocks.
  int worker_threads() const { return options_.threads > 0 ? options_.threads : omp_get_max_threads(); }
  /// A short description for logs and statistics.
  std::string name() const {
    return "cpu-simt (" + std::to_string(worker_threads()) + " threads" +
           (options_.shuffle ? ", shuffled" : "") + ")";
  }

  /// Runs `kernel` over `grid_blocks` blocks of `Kernel::block_threads` threads. `label`
  /// names the launch in the statistics.
  template <class Kernel>
  void launch(const char* label, std::uint64_t grid_blocks, const Kernel& kernel) {
    constexpr std::uint32_t block_threads = Kernel::block_threads;
    using Shared = shared_storage_t<Kernel>;
    static_assert(block_threads > 0 && block_threads <= 1024, "a block has 1 to 1024 threads");
    static_assert(sizeof(Shared) <= max_shared_bytes, "shared storage exceeds the per-block limit");
    static_assert(std::is_trivially_default_constructible_v<Shared> && std::is_trivially_destructible_v<Shared>,
                  "shared storage is plain data, uninitialised at block start as on a GPU");
    if (grid_blocks > max_grid_blocks)
      throw std::length_error(std::string("ooc: launch '") + label + "' asks for " + std::to_string(grid_blocks) +
                              " blocks, more than a grid holds");
    auto start = std::chrono::steady_clock::now();
    const std::int64_t blocks = std::int64_t(grid_blocks);
    const bool shuffle = options_.shuffle;
    const std::uint64_t seed = options_.seed ^ detail::splitmix64(launch_counter_++);
    if (blocks > 0) {
      // No more workers than blocks, and no thread team at all for a one-worker launch:
      // small launches (a scan's top level, a check) then cost no wake-ups.
      const int workers = blocks < std::int64_t(worker_threads()) ? int(blocks) : worker_threads();
      // Every worker starts on an equal contiguous share of the blocks and takes them in
      // chunks from its front; a worker that runs out steals the back half of another's
      // rest (`run_blocks`), so blocks of unequal work (one a large root) and a worker
      // the OS has descheduled still balance, while a worker takes its own chunks from a
      // cache line no other touches until then (a shared counter, OpenMP's dynamic
      // schedule, cost every chunk a line transfer between the cores, and its loop a
      // second barrier). A chunk is one block for small grids and about a 64th of a
      // worker's share for large ones, so that taking it costs nothing beside the work.
      // Results cannot depend on it: blocks are independent.
      const std::int64_t chunk = std::max<std::int64_t>(1, blocks / (std::int64_t(workers) * 64));
      if (ranges_.size() < std::size_t(workers)) ranges_.resize(std::size_t(workers));
      for (int w = 0; w < workers; ++w)
        ranges_[std::size_t(w)].range.store(pack_range(std::uint64_t(blocks) * std::uint64_t(w) / std::uint64_t(workers),
                                                       std::uint64_t(blocks) * std::uint64_t(w + 1) / std::uint64_t(workers)),
                                            std::memory_order_relaxed);
#pragma omp parallel num_threads(workers) if (workers > 1)
      {
        // One shared-storage instance and one order buffer per worker, reused by its blocks
        // (and the storage by the worker's later launches).
        Shared* shared = static_cast<Shared*>(detail::worker_shared_storage(sizeof(Shared)));
        std::uint32_t order[block_threads];
        auto run_block = [&](std::int64_t b) {
          if (shuffle) std::memset(static_cast<void*>(shared), 0xA5, sizeof(Shared));
          CpuBlock<block_threads> block(std::uint32_t(b), std::uint32_t(blocks), shuffle ? order : nullptr, seed);
          kernel(block, *shared);
        };
        run_blocks(workers, chunk, run_block);
        detail::streaming_store_fence();  // this worker's copy_streaming stores, before the launch returns
      }
    }
    // The last label's entry is kept (map nodes do not move) and compared with its own
    // key: a launch in a loop of the same label then costs no string and no map search.
    auto*& last = last_stats_.entry;
    if (last == nullptr || last->first != label) last = &*stats_.try_emplace(label).first;
    KernelStats& stats = last->second;
    stats.launches += 1;
    stats.blocks += grid_blocks;
    stats.seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }

  /// Allocates `bytes` of device memory (uninitialised), on 2 MiB pages where the OS gives
  /// them (`large_pages.hpp`), as a GPU maps its memory. Only the arena calls this.
  void* allocate(std::size_t bytes) {
    const std::size_t rounded = rounded_allocation(bytes);
    void* p = allocate_large_pages(rounded);
    // Device memory is resident when cudaMalloc returns: touch every page now (in
    // parallel, where each thread will use it), so first-touch page faults do not land
    // in the kernels that happen to use fresh memory first and distort their timing.
    const unsigned char fill = options_.shuffle ? 0xA5 : 0x00;
    const std::int64_t chunks = std::int64_t((rounded + (1u << 20) - 1) >> 20);
#pragma omp parallel for schedule(static) num_threads(worker_threads())
    for (std::int64_t c = 0; c < chunks; ++c) {
      const std::size_t begin = std::size_t(c) << 20;
      const std::size_t len = rounded - begin < (std::size_t(1) << 20) ? rounded - begin : (std::size_t(1) << 20);
      std::memset(static_cast<unsigned char*>(p) + begin, fill, len);
    }
    return p;
  }
  /// Frees memory from `allocate(bytes)` (the same `bytes`, as `cudaFree` needs no size
  /// but `munmap` does).
  void deallocate(void* p, std::size_t bytes) { free_large_pages(p, rounded_allocation(bytes)); }
  /// Copies `bytes` from host memory to device memory.
  void copy_to_device(void* device_dst, const void* host_src, std::size_t bytes) {
    if (bytes == 0) return;
    copy(device_dst, host_src, bytes);
    copies_.to_device_bytes += bytes;
    copies_.to_device_transfers += 1;
  }
  /// Copies every region of `copies[0, n)` from host to device memory, `n` transfers
  /// (destinations must not overlap). The copies are independent, so they are spread over
  /// the workers (a CUDA back end issues them on a stream and waits once): the segment
  /// table serves a round's treelets, tens of copies, with one call.
  void copy_to_device_batch(const HostToDeviceCopy* copies, std::size_t n) {
    std::size_t bytes = 0, largest = 0;
    for (std::size_t i = 0; i < n; ++i) {
      bytes += copies[i].bytes;
      largest = copies[i].bytes > largest ? copies[i].bytes : largest;
    }
    if (n == 1 || worker_threads() < 2 || largest >= split_batch_from) {  // each copy split itself
      for (std::size_t i = 0; i < n; ++i) copy(copies[i].device_dst, copies[i].host_src, copies[i].bytes);
    } else {
#pragma omp parallel for num_threads(worker_threads()) schedule(dynamic, 1)
      for (std::int64_t i = 0; i < std::int64_t(n); ++i)
        std::memcpy(copies[i].device_dst, copies[i].host_src, copies[i].bytes);
    }
    for (std::size_t i = 0; i < n; ++i) copies_.to_device_transfers += copies[i].bytes > 0 ? 1 : 0;
    copies_.to_device_bytes += bytes;
  }
  /// Copies `bytes` from device memory to host memory.
  void copy_to_host(void* host_dst, const void* device_src, std::size_t bytes) {
    if (bytes == 0) return;
    copy(host_dst, device_src, bytes);
    copies_.to_host_bytes += bytes;
    copies_.to_host_transfers += 1;
  }
  /// Host memory [host, host + bytes) as the pointer a kernel writes it through, for a
  /// result the host keeps: the kernel's stores take the place of a device buffer and its
  /// download, and count as one device-to-host copy of `bytes`. Here device memory is host
  /// memory, so it is `host` itself (4M triangles in-core: the 300 MB of treelet segments
  /// were 25-40 ms of copying). Null when `CpuSimtOptions::host_access` is off. A CUDA
  /// back end on a discrete GPU returns null and keeps the download: stage 3b's refit
  /// reads back the child boxes it wrote, which through mapped pinned memory would cross
  /// the bus again; one on a coherent system may return the pointer, and must then finish
  /// the launch before the host reads the memory (here launches are synchronous).
  void* host_output(void* host, std::size_t bytes) {
    if (!options_.host_access) return nullptr;
    if (bytes > 0) {
      copies_.to_host_bytes += bytes;
      copies_.to_host_transfers += 1;
      copies_.mapped_to_host_bytes += bytes;
    }
    return host;
  }
  /// Host memory [host, host + bytes) as the pointer a kernel reads it through, for an
  /// input the kernels only read: the kernels' loads take the place of a device buffer and
  /// its upload, which count as one host-to-device copy of `bytes`. Here it is `host`
  /// itself (4M triangles in-core: stages 1 and 3b read the codes, the setup the indices,
  /// where they lie, 108 MiB not copied; with `host_output` the sort sorts its bucket where
  /// it lies, 77 MiB more). Null when `CpuSimtOptions::host_access` is off. A CUDA back
  /// end on a discrete GPU returns null and keeps the upload (a kernel reading mapped
  /// pinned memory crosses the bus on every load, and most inputs are read more than
  /// once); one on a coherent system may return the device pointer. A device maps host
  /// memory both ways or neither, and `host_input` and `host_output` of the same memory
  /// give the same pointer (`DeviceArena::host_in_place` relies on it).
  const void* host_input(const void* host, std::size_t bytes) {
    if (!options_.host_access) return nullptr;
    if (bytes > 0) {
      copies_.to_device_bytes += bytes;
      copies_.to_device_transfers += 1;
      copies_.mapped_to_device_bytes += bytes;
    }
    return host;
  }
  /// Every host/device copy this device made, counted by the device itself.
  const DeviceCopyCounts& copy_counts() const { return copies_; }
  /// Copies `bytes` within device memory.
  void copy_on_device(void* device_dst, const void* device_src, std::size_t bytes) {
    if (bytes > 0) std::memmove(device_dst, device_src, bytes);
  }
  /// Waits until every launch and copy has finished (launches are synchronous here).
  void synchronize() {}
  /// Bytes of the last-level cache that the device's memory goes through (the CPU's L3):
  /// algorithms whose data exceeds it write their output with streaming stores, which
  /// would only push data that fits out of the cache (`CpuBlock::copy_streaming`).
  std::size_t cache_bytes() const { return cache_bytes_; }

  /// Launch counts and times by label.
  const std::map<std::string, KernelStats>& kernel_stats() const { return stats_; }
  /// Forgets the launch statistics.
  void reset_kernel_stats() {
    stats_.clear();
    last_stats_.entry = nullptr;
  }

 private:
  /// Bytes an allocation of `bytes` takes: whole `allocation_alignment` units, at least one.
  static std::size_t rounded_allocation(std::size_t bytes) {
    return bytes == 0 ? allocation_alignment : (bytes + allocation_alignment - 1) / allocation_alignment * allocation_alignment;
  }
  /// A large copy runs on every worker, as a GPU's copy engine runs beside the host: a
  /// one-thread memcpy would make the emulator's transfers, not its kernels, the cost.
  /// Bytes from which one copy is split over the workers: waking the team costs a few
  /// microseconds, a 128 KiB copy about ten. A small arena's copies are pages and sort
  /// chunks of 100 KiB to 1 MiB; split only from 4 MiB, they left one worker waiting
  /// while the other copied.
  static constexpr std::size_t parallel_copy_from = std::size_t(128) << 10;
  /// Bytes of a batch's largest copy from which the batch's copies are split one after
  /// another instead of spread whole over the workers: below it, a whole copy a worker
  /// balances as well (16K-element pages of 12 bytes are 192 KiB each).
  static constexpr std::size_t split_batch_from = std::size_t(4) << 20;
  void copy(void* dst, const void* src, std::size_t bytes) {
    const int workers = worker_threads();
    if (bytes < parallel_copy_from || workers < 2) {
      std::memcpy(dst, src, bytes);
      return;
    }
    const std::size_t chunk = (bytes + std::size_t(workers) - 1) / std::size_t(workers);
#pragma omp parallel for num_threads(workers) schedule(static)
    for (int w = 0; w < workers; ++w) {
      const std::size_t begin = std::size_t(w) * chunk;
      if (begin < bytes)
        std::memcpy(static_cast<unsigned char*>(dst) + begin, static_cast<const unsigned char*>(src) + begin,
                    begin + chunk < bytes ? chunk : bytes - begin);
    }
  }

  /// One worker's share of a launch's blocks, [lo, hi) packed in one word (lo low), on
  /// a cache line of its own: the owner takes blocks from the front, a worker that has run
  /// out steals half of what is left from the back.
  struct alignas(64) BlockRange {
    std::atomic<std::uint64_t> range{0};
    BlockRange() = default;
    BlockRange(const BlockRange&) {}
    BlockRange& operator=(const BlockRange&) { return *this; }
  };
  static std::uint64_t pack_range(std::uint64_t lo, std::uint64_t hi) { return (hi << 32) | lo; }

  /// Runs, on this worker, `run_block(b)` for blocks of the ranges `ranges_[0..workers)`
  /// until they are all empty (called inside the launch's parallel region by every worker;
  /// each block runs exactly once, on whichever worker took it by its compare-exchange).
  template <class RunBlock>
  void run_blocks(int workers, std::int64_t chunk, RunBlock& run_block) {
    const int me = workers > 1 ? omp_get_thread_num() : 0;
    std::atomic<std::uint64_t>& mine = ranges_[std::size_t(me)].range;
    for (;;) {
      std::uint64_t r = mine.load(std::memory_order_relaxed);
      const std::uint64_t lo = r & 0xFFFFFFFFull, hi = r >> 32;
      if (lo < hi) {
        const std::uint64_t take = std::min<std::uint64_t>(std::uint64_t(chunk), hi - lo);
        if (mine.compare_exchange_weak(r, pack_range(lo + take, hi), std::memory_order_relaxed)) {
          for (std::uint64_t b = lo; b < lo + take; ++b) run_block(std::int64_t(b));
        }
        continue;
      }
      // Out of blocks: steal the back half of another worker's range into our own.
      bool stolen = false;
      for (int k = 1; k < workers && !stolen; ++k) {
        std::atomic<std::uint64_t>& victim = ranges_[std::size_t((me + k) % workers)].range;
        std::uint64_t v = victim.load(std::memory_order_relaxed);
        for (;;) {
          const std::uint64_t vlo = v & 0xFFFFFFFFull, vhi = v >> 32;
          if (vlo >= vhi) break;
          const std::uint64_t half = (vhi - vlo + 1) / 2;
          if (victim.compare_exchange_weak(v, pack_range(vlo, vhi - half), std::memory_order_relaxed)) {
            mine.store(pack_range(vhi - half, vhi), std::memory_order_relaxed);
            stolen = true;
            break;
          }
        }
      }
      if (!stolen) return;
    }
  }

  std::vector<BlockRange> ranges_;  ///< Per worker, the blocks of the running launch.
  CpuSimtOptions options_;
  std::size_t cache_bytes_;
  std::map<std::string, KernelStats> stats_;
  /// The last launch's entry of `stats_`; a copied device starts without (it would point
  /// into the other device's map).
  struct LastStats {
    std::pair<const std::string, KernelStats>* entry = nullptr;
    LastStats() = default;
    LastStats(const LastStats&) {}
    LastStats& operator=(const LastStats&) {
      entry = nullptr;
      return *this;
    }
  };
  LastStats last_stats_;
  DeviceCopyCounts copies_;
  std::uint64_t launch_counter_ = 0;
};

}  // namespace ooc
