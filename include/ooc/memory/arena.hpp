/// \file
/// The bounded device arena: one device allocation of the user's capacity, made up front,
/// sub-allocated into a few large buffers (first fit, aligned, coalescing frees), as the
/// paper does with "two or three 500 MB buffers" (§7). Every host<->device copy of the
/// project goes through `upload`/`download` here and is counted in `traffic()`.
#pragma once

#include <cstddef>
#include <cstdint>
#include <iterator>
#include <map>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/host_copy.hpp"
#include "ooc/memory/size.hpp"
#include "ooc/memory/traffic.hpp"

namespace ooc {

/// A typed piece of device memory, passed to kernels by value. The arena owns the memory.
/// Plain data (no initialisers), so it may sit in kernel shared storage; `{}` is empty.
template <class T>
struct DeviceSpan {
  T* data;             ///< First element, in device memory.
  std::uint64_t size;  ///< Elements.

  /// Element `i` (device code only on a real GPU).
  OOC_HD T& operator[](std::uint64_t i) const { return data[i]; }
  /// Bytes spanned.
  OOC_HD std::uint64_t bytes() const { return size * sizeof(T); }
  /// True when the span holds no element.
  OOC_HD bool empty() const { return size == 0; }
  /// Elements [offset, offset + count) of this span.
  OOC_HD DeviceSpan subspan(std::uint64_t offset, std::uint64_t count) const { return {data + offset, count}; }
};

/// Thrown when an arena allocation does not fit; the message says requested, free,
/// largest free block and capacity bytes.
class ArenaOverflow : public std::runtime_error {
 public:
  /// Builds the error for a request of `requested` bytes.
  ArenaOverflow(const std::string& what, std::uint64_t requested, std::uint64_t free, std::uint64_t capacity)
      : std::runtime_error(what), requested_(requested), free_(free), capacity_(capacity) {}
  /// Bytes asked for.
  std::uint64_t requested() const { return requested_; }
  /// Bytes free in the arena when it failed.
  std::uint64_t free_bytes() const { return free_; }
  /// The arena's capacity.
  std::uint64_t capacity() const { return capacity_; }

 private:
  std::uint64_t requested_, free_, capacity_;
};

/// The arena's device as device primitives (scans, sorts) see it: launches and device
/// copies go straight through, while the small host<->device copies a primitive makes
/// itself (a scan's total, a sort's per-pass skip flag) are counted in the arena's
/// traffic like every other copy. Algorithms hand this, not the raw device, to the
/// primitives (`DeviceArena::counted_device`).
template <class Device>
class CountedDevice {
 public:
  /// Forwards to `device`, counting copies in `traffic` under `label`.
  CountedDevice(Device& device, Traffic& traffic, const char* label)
      : device_(device), traffic_(traffic), label_(label) {}
  /// Launches as `Device::launch`.
  template <class Kernel>
  void launch(const char* label, std::uint64_t grid_blocks, const Kernel& kernel) {
    device_.launch(label, grid_blocks, kernel);
  }
  /// Copies host -> device, counted.
  void copy_to_device(void* device_dst, const void* host_src, std::size_t bytes) {
    device_.copy_to_device(device_dst, host_src, bytes);
    if (bytes > 0) traffic_.record(Direction::host_to_device, label_, bytes);
  }
  /// Copies device -> host, counted.
  void copy_to_host(void* host_dst, const void* device_src, std::size_t bytes) {
    device_.copy_to_host(host_dst, device_src, bytes);
    if (bytes > 0) traffic_.record(Direction::device_to_host, label_, bytes);
  }
  /// Copies within device memory (no bus traffic).
  void copy_on_device(void* device_dst, const void* device_src, std::size_t bytes) {
    device_.copy_on_device(device_dst, device_src, bytes);
  }
  /// Waits for the device.
  void synchronize() { device_.synchronize(); }
  /// The device's cache bytes (`Device::cache_bytes`).
  std::size_t cache_bytes() const { return device_.cache_bytes(); }

 private:
  Device& device_;
  Traffic& traffic_;
  const char* label_;
};

/// The bounded device arena over a device policy `Device` (e.g. CpuSimtDevice). Nothing
/// allocated from it ever lies outside its capacity; peak use and traffic are tracked.
template <class Device>
class DeviceArena {
 public:
  /// Alignment of every sub-allocation: that of a device allocation (256 B, as cudaMalloc).
  static constexpr std::uint64_t alignment = 256;

  /// Allocates `capacity_bytes` of device memory at once (nothing more is ever allocated).
  DeviceArena(Device& device, std::uint64_t capacity_bytes) : device_(device), capacity_(capacity_bytes) {
    if (capacity_ > 0) {
      base_ = static_cast<unsigned char*>(device_.allocate(std::size_t(capacity_)));
      free_blocks_[0] = capacity_;
    }
  }
  DeviceArena(const DeviceArena&) = delete;
  DeviceArena& operator=(const DeviceArena&) = delete;
  /// Returns the one device allocation.
  ~DeviceArena() {
    if (base_ != nullptr) device_.deallocate(base_, std::size_t(capacity_));
  }

  /// The device policy the arena allocates on and launches with.
  Device& device() const { return device_; }
  /// Bytes the arena may hand out, set by the user.
  std::uint64_t capacity() const { return capacity_; }
  /// Bytes handed out now (each allocation rounded up to `alignment`).
  std::uint64_t used() const { return used_; }
  /// Bytes not handed out.
  std::uint64_t free_bytes() const { return capacity_ - used_; }
  /// Most bytes handed out at any one time.
  std::uint64_t peak() const { return peak_; }
  /// Forgets the peak (sets it to the current use).
  void reset_peak() { peak_ = used_; }
  /// Live sub-allocations.
  std::size_t allocations() const { return live_.size(); }
  /// The largest single allocation that would succeed now.
  std::uint64_t largest_free_block() const {
    std::uint64_t largest = 0;
    for (const auto& block : free_blocks_) largest = block.second > largest ? block.second : largest;
    return largest;
  }

  /// Bytes an allocation of `count` elements of `T` takes from the arena (rounded up).
  template <class T>
  static constexpr std::uint64_t footprint(std::uint64_t count) {
    return round_up(count * sizeof(T));
  }

  /// Takes `bytes` (rounded up to `alignment`) from the first free block that holds them;
  /// throws ArenaOverflow when none does. `label` names the buffer in errors.
  void* allocate_bytes(std::uint64_t bytes, const char* label = "buffer") {
    // Sizes beyond the capacity never fit (and would overflow the rounding).
    const std::uint64_t size = bytes <= capacity_ ? round_up(bytes > 0 ? bytes : 1) : 0;
    for (auto it = free_blocks_.begin(); size != 0 && it != free_blocks_.end(); ++it) {
      if (it->second < size) continue;
      const std::uint64_t offset = it->first, remaining = it->second - size;
      free_blocks_.erase(it);
      if (remaining > 0) free_blocks_[offset + size] = remaining;
      live_[offset] = size;
      used_ += size;
      peak_ = used_ > peak_ ? used_ : peak_;
      OOC_ASSERT(offset + size <= capacity_);
      return base_ + offset;
    }
    throw ArenaOverflow("ooc: device arena cannot hold '" + std::string(label) + "': requested " +
                            std::to_string(bytes) + " bytes (" + format_bytes(bytes) + "), free " +
                            std::to_string(free_bytes()) + " bytes (largest free block " +
                            std::to_string(largest_free_block()) + "), capacity " + std::to_string(capacity_) +
                            " bytes (" + format_bytes(capacity_) + ")",
                        bytes, free_bytes(), capacity_);
  }
  /// Returns an allocation of `allocate_bytes`; neighbouring free blocks merge.
  void free_bytes(void* p) {
    if (p == nullptr) return;
    const std::uint64_t offset = std::uint64_t(static_cast<unsigned char*>(p) - base_);
    auto live = live_.find(offset);
    OOC_ASSERT(live != live_.end());
    std::uint64_t start = offset, size = live->second;
    live_.erase(live);
    used_ -= size;
    auto next = free_blocks_.lower_bound(start);
    if (next != free_blocks_.end() && next->first == start + size) {
      size += next->second;
      next = free_blocks_.erase(next);
    }
    if (next != free_blocks_.begin()) {
      auto prev = std::prev(next);
      if (prev->first + prev->second == start) {
        start = prev->first;
        size += prev->second;
        free_blocks_.erase(prev);
      }
    }
    free_blocks_[start] = size;
  }

  /// Takes room for `count` elements of `T` (uninitialised); throws ArenaOverflow.
  template <class T>
  DeviceSpan<T> allocate(std::uint64_t count, const char* label = "buffer") {
    static_assert(std::is_trivially_copyable_v<T>, "device buffers hold plain data");
    if (count > UINT64_MAX / sizeof(T))
      throw ArenaOverflow("ooc: device arena cannot hold '" + std::string(label) + "': size overflows", UINT64_MAX,
                          free_bytes(), capacity_);
    return {static_cast<T*>(allocate_bytes(count * sizeof(T), label)), count};
  }
  /// Returns a span from `allocate`.
  template <class T>
  void free(DeviceSpan<T> span) {
    free_bytes(span.data);
  }

  /// Copies `count` elements from host memory to `dst[offset, offset + count)`, counted
  /// under `label`.
  template <class T>
  void upload(DeviceSpan<T> dst, std::uint64_t offset, const T* host_src, std::uint64_t count,
              const char* label) {
    OOC_ASSERT(offset + count <= dst.size);
    if (count == 0) return;
    device_.copy_to_device(dst.data + offset, host_src, std::size_t(count * sizeof(T)));
    traffic_.record(Direction::host_to_device, label, count * sizeof(T));
  }
  /// Copies every region of `copies[0, n)` to the device in one batch (`Device::copy_to_device_batch`:
  /// spread over the device's copy engines or workers), each counted under `label`.
  void upload_batch(const HostToDeviceCopy* copies, std::size_t n, const char* label) {
    device_.copy_to_device_batch(copies, n);
    for (std::size_t i = 0; i < n; ++i)
      if (copies[i].bytes > 0) traffic_.record(Direction::host_to_device, label, copies[i].bytes);
  }
  /// Copies a whole host array of `dst.size` elements to `dst`.
  template <class T>
  void upload(DeviceSpan<T> dst, const T* host_src, const char* label) {
    upload(dst, 0, host_src, dst.size, label);
  }
  /// Copies `src[offset, offset + count)` to host memory, counted under `label`.
  template <class T>
  void download(T* host_dst, DeviceSpan<T> src, std::uint64_t offset, std::uint64_t count, const char* label) {
    OOC_ASSERT(offset + count <= src.size);
    if (count == 0) return;
    device_.copy_to_host(host_dst, src.data + offset, std::size_t(count * sizeof(T)));
    traffic_.record(Direction::device_to_host, label, count * sizeof(T));
  }
  /// Copies the whole of `src` to host memory.
  template <class T>
  void download(T* host_dst, DeviceSpan<T> src, const char* label) {
    download(host_dst, src, 0, src.size, label);
  }

  /// `count` elements of host memory at `host_dst` as a span the device's kernels write
  /// directly (`Device::host_output`), counted as one download of them under `label`, or
  /// an empty span (null data) when the device keeps results in its memory: then the
  /// caller allocates a buffer and downloads it. Takes no arena bytes.
  template <class T>
  DeviceSpan<T> host_output(T* host_dst, std::uint64_t count, const char* label) {
    void* mapped = device_.host_output(host_dst, std::size_t(count * sizeof(T)));
    if (mapped == nullptr) return {nullptr, 0};
    if (count > 0) traffic_.record(Direction::device_to_host, label, count * sizeof(T));
    return {static_cast<T*>(mapped), count};
  }

  /// `count` elements of host memory at `host_src` as a span the device's kernels read
  /// directly (`Device::host_input`), counted as one upload of them under `label`, or an
  /// empty span (null data) when the device reads its own memory only: then the caller
  /// uploads them into a buffer. Takes no arena bytes; the kernels must not write it.
  template <class T>
  DeviceSpan<const T> host_input(const T* host_src, std::uint64_t count, const char* label) {
    const void* mapped = device_.host_input(host_src, std::size_t(count * sizeof(T)));
    if (mapped == nullptr) return {nullptr, 0};
    if (count > 0) traffic_.record(Direction::host_to_device, label, count * sizeof(T));
    return {static_cast<const T*>(mapped), count};
  }

  /// `count` elements of host memory at `host` as a span the device's kernels read and
  /// write directly (an input they update where it lies: `Device::host_input` and
  /// `host_output` of the same memory), counted as one upload and one download of them
  /// under `label`, or an empty span when the device does not map host memory.
  template <class T>
  DeviceSpan<T> host_in_place(T* host, std::uint64_t count, const char* label) {
    const std::size_t bytes = std::size_t(count * sizeof(T));
    const void* read = device_.host_input(host, bytes);
    if (read == nullptr) return {nullptr, 0};
    void* mapped = device_.host_output(host, bytes);
    OOC_ASSERT(mapped == read);  // a device maps host memory both ways or neither, to one pointer
    if (count > 0) {
      traffic_.record(Direction::host_to_device, label, count * sizeof(T));
      traffic_.record(Direction::device_to_host, label, count * sizeof(T));
    }
    return {static_cast<T*>(mapped), count};
  }

  /// Makes `host_src[0, count)` readable by the kernels, counted as one upload under
  /// `label`: the host memory itself where the device reads it (`host_input`), else
  /// uploaded into `dst` from `offset`. Returns where the kernels read it.
  template <class T>
  const T* upload_or_map(DeviceSpan<T> dst, std::uint64_t offset, const T* host_src, std::uint64_t count,
                         const char* label) {
    OOC_ASSERT(offset + count <= dst.size);  // the buffer holds them, mapped or not
    const T* mapped = host_input(host_src, count, label).data;
    if (mapped != nullptr) return mapped;
    upload(dst, offset, host_src, count, label);
    return dst.data + offset;
  }

  /// The device for device primitives, with their own small copies counted under `label`.
  CountedDevice<Device> counted_device(const char* label) { return {device_, traffic_, label}; }

  /// The traffic of every upload and download so far.
  const Traffic& traffic() const { return traffic_; }
  /// The traffic counter, to reset it between measurements.
  Traffic& traffic() { return traffic_; }

 private:
  static constexpr std::uint64_t round_up(std::uint64_t bytes) {
    return (bytes + alignment - 1) / alignment * alignment;
  }

  Device& device_;
  std::uint64_t capacity_;
  unsigned char* base_ = nullptr;
  std::uint64_t used_ = 0;
  std::uint64_t peak_ = 0;
  std::map<std::uint64_t, std::uint64_t> free_blocks_;  // offset -> bytes, ordered: first fit
  std::map<std::uint64_t, std::uint64_t> live_;         // offset -> bytes
  Traffic traffic_;
};

/// Allocations that go back to the arena together when the scope ends, in reverse order,
/// also when an exception leaves it: an algorithm that fails (an arena too small for one
/// of its steps) leaves the arena as it found it, so the caller may retry on it.
template <class Device>
class ArenaScope {
 public:
  /// A scope over `arena` that holds nothing yet.
  explicit ArenaScope(DeviceArena<Device>& arena) : arena_(arena) {}
  ArenaScope(const ArenaScope&) = delete;
  ArenaScope& operator=(const ArenaScope&) = delete;
  /// Frees what the scope took.
  ~ArenaScope() {
    for (auto it = live_.rbegin(); it != live_.rend(); ++it) arena_.free_bytes(*it);
  }
  /// `DeviceArena::allocate`, freed with the scope.
  template <class T>
  DeviceSpan<T> allocate(std::uint64_t count, const char* label) {
    live_.reserve(live_.size() + 1);  // never fail after the arena allocation succeeded
    DeviceSpan<T> span = arena_.template allocate<T>(count, label);
    live_.push_back(span.data);
    return span;
  }

 private:
  DeviceArena<Device>& arena_;
  std::vector<void*> live_;
};

}  // namespace ooc
