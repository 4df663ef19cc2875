/// \file
/// Paged arrays (§4): a host array (the caller's storage) split into pages of P elements,
/// P a power of two (16K elements by default, §7), with a pool of device page slots taken
/// from the arena, a page table (page_table.hpp) and the kernel-side view that translates
/// an element index into (page, offset). A read of a page that is not in-core raises the
/// page's request bit and fails; a write marks the page modified. The round driver
/// (round_driver.hpp) serves the requests between launches.
///
/// The restart contract: a thread that fails a `read`, `write` or `require` gives up for
/// this launch and is run again, from its start, in the next one. Until it has every page
/// it needs it must make no side effect that the rerun would repeat differently: writes
/// through a view are fine when they store values computed from the thread's inputs (the
/// rerun stores the same ones); atomics on shared counters, appends, and reading back
/// what the thread itself wrote are not. The simple way to keep it: `require` (or `read`)
/// every page first, write only when all of them are present, clear the status flag last.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/host_copy.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/fill_kernels.hpp"
#include "ooc/memory/page_table.hpp"

namespace ooc {

/// Elements per page by default: 16K, the paper's page size for every out-of-core array (§7).
inline constexpr std::uint32_t default_page_elements = 16 * 1024;
/// The thread id a page's focus word holds when no active thread touched it.
inline constexpr std::uint32_t no_thread = 0xFFFFFFFFu;

/// The kernel-side view of a paged array: a POD passed by value.
template <class T>
struct PagedView {
  T* pool;                   ///< Device page slots, slot s at pool + s * page_elements.
  std::uint32_t* table;      ///< Device copy of the page table.
  std::uint32_t* requester;  ///< Focus mode only: per page, the smallest thread that touched it; else null.
  std::uint64_t size;        ///< Elements of the host array.
  std::uint32_t page_shift;  ///< log2 of the elements per page.

  /// The page of element `i`.
  OOC_HD std::uint64_t page_of(std::uint64_t i) const { return i >> page_shift; }
  /// The offset of element `i` in its page.
  OOC_HD std::uint64_t offset_of(std::uint64_t i) const { return i & ((std::uint64_t(1) << page_shift) - 1); }

  /// The device address of element `i` when its page is in-core; else raises the page's
  /// request bit and returns null. `thread` is the round driver's thread id.
  template <class Block>
  OOC_HD OOC_FORCE_INLINE T* locate(Block& block, std::uint64_t i, std::uint32_t thread) const {
    OOC_ASSERT(i < size);
    const std::uint64_t page = page_of(i);
    // Focus rounds only: the page remembers its smallest active user (round_driver.hpp).
    if (requester != nullptr) block.atomic_min(requester + page, thread);
    const std::uint32_t e = block.atomic_load(table + page);
    if (!page_entry::in_core(e)) {
      if (!page_entry::requested(e)) block.atomic_or(table + page, page_entry::requested_bit);
      return nullptr;
    }
    return pool + ((std::uint64_t(page_entry::slot(e)) << page_shift) | offset_of(i));
  }
  /// Hints that element `i` will be read soon: when its page is in-core, its address is
  /// prefetched (`OOC_PREFETCH`); nothing is requested or changed, whatever the page, and
  /// an `i` past the array is ignored. Nothing at all in CUDA device code, which has no
  /// such hint (the table's load would be a wasted read).
  template <class Block>
  OOC_HD OOC_FORCE_INLINE void prefetch(Block& block, std::uint64_t i) const {
#if defined(__CUDA_ARCH__)
    (void)block;
    (void)i;
#else
    if (i >= size) return;
    const std::uint32_t e = block.atomic_load(table + page_of(i));
    if (page_entry::in_core(e)) OOC_PREFETCH(pool + ((std::uint64_t(page_entry::slot(e)) << page_shift) | offset_of(i)));
#endif
  }
  /// True when element `i`'s page is in-core; else requests it and returns false.
  template <class Block>
  OOC_HD OOC_FORCE_INLINE bool require(Block& block, std::uint64_t i, std::uint32_t thread) const {
    return locate(block, i, thread) != nullptr;
  }
  /// Reads element `i` into `out`; false (and the page requested) when it is not in-core.
  template <class Block>
  OOC_HD OOC_FORCE_INLINE bool read(Block& block, std::uint64_t i, std::uint32_t thread, T& out) const {
    const T* p = locate(block, i, thread);
    if (p == nullptr) return false;
    out = *p;
    return true;
  }
  /// Writes `value` to element `i` and marks its page modified; false (and the page
  /// requested) when it is not in-core.
  template <class Block>
  OOC_HD OOC_FORCE_INLINE bool write(Block& block, std::uint64_t i, std::uint32_t thread, const T& value) const {
    T* p = locate(block, i, thread);
    if (p == nullptr) return false;
    *p = value;
    const std::uint64_t page = page_of(i);
    if (!page_entry::modified(block.atomic_load(table + page))) block.atomic_or(table + page, page_entry::modified_bit);
    return true;
  }
};

/// Divides `bytes` among arrays in proportion to `weights` (§4 "Mapping Multiple Arrays":
/// the device memory of a phase is divided among its arrays). Shares are rounded down to
/// the arena alignment, so they always sum to at most `bytes`.
inline std::vector<std::uint64_t> split_budget(std::uint64_t bytes, const std::vector<double>& weights) {
  double sum = 0.0;
  for (double w : weights) {
    if (!(w >= 0.0)) throw std::invalid_argument("ooc: split_budget: weights must be non-negative");
    sum += w;
  }
  if (!(sum > 0.0)) throw std::invalid_argument("ooc: split_budget: at least one weight must be positive");
  std::vector<std::uint64_t> shares;
  for (double w : weights) {
    std::uint64_t share = std::uint64_t(double(bytes) * (w / sum));
    share = share > bytes ? bytes : share;
    shares.push_back(share / 256 * 256);
  }
  return shares;
}

/// How a paged array is cut and how much device memory it gets.
template <class T, class Device>
class PagedArray {
 public:
  static_assert(std::is_trivially_copyable_v<T>, "paged arrays hold plain data");

  /// Pages of `page_elements` elements cover `size` elements.
  static std::uint64_t pages_for(std::uint64_t size, std::uint32_t page_elements) {
    return (size + page_elements - 1) / page_elements;
  }
  /// Arena bytes of an array with `slots` slots, beside its data: the table and the focus
  /// words (4 bytes a page each), each rounded to the arena alignment.
  static std::uint64_t arena_bytes(std::uint64_t size, std::uint32_t page_elements, std::uint64_t slots) {
    const std::uint64_t pages = pages_for(size, page_elements);
    return DeviceArena<Device>::template footprint<T>(slots * page_elements) +
           2 * DeviceArena<Device>::template footprint<std::uint32_t>(pages);
  }
  /// The most slots (never more than the array's pages) that fit in `budget_bytes`
  /// together with the table; 0 when not even one does.
  static std::uint64_t slots_for_budget(std::uint64_t budget_bytes, std::uint64_t size, std::uint32_t page_elements) {
    const std::uint64_t pages = pages_for(size, page_elements);
    const std::uint64_t overhead = 2 * DeviceArena<Device>::template footprint<std::uint32_t>(pages) + 256;
    if (budget_bytes <= overhead) return 0;
    std::uint64_t slots = (budget_bytes - overhead) / (std::uint64_t(page_elements) * sizeof(T));
    return slots < pages ? slots : pages;
  }

  /// Maps `host[0, size)` (the caller keeps the storage) with `slots` device page slots
  /// of `page_elements` elements (a power of two) from `arena`. `name` labels traffic
  /// and errors.
  PagedArray(DeviceArena<Device>& arena, T* host, std::uint64_t size, std::uint64_t slots,
             std::uint32_t page_elements = default_page_elements, std::string name = "paged")
      : arena_(arena),
        host_(host),
        size_(size),
        page_elements_(checked_page_elements(page_elements, name)),
        page_shift_(log2(page_elements)),
        slots_(checked_slots(slots, size, page_elements, name)),
        name_(std::move(name)),
        table_(arena, pages_for(size, page_elements), slots_, (name_ + ".table").c_str()),
        stamps_(slots_, 0),
        requester_host_(table_.pages(), no_thread) {
    pool_ = arena_.template allocate<T>(slots_ * page_elements_, (name_ + ".pool").c_str());
    try {
      requester_ = arena_.template allocate<std::uint32_t>(table_.pages(), (name_ + ".focus").c_str());
    } catch (...) {
      arena_.free(pool_);
      throw;
    }
  }
  PagedArray(const PagedArray&) = delete;
  PagedArray& operator=(const PagedArray&) = delete;
  /// Returns the pool and focus words to the arena (the table returns its own).
  ~PagedArray() {
    arena_.free(requester_);
    arena_.free(pool_);
  }

  /// The name used in labels and errors.
  const std::string& name() const { return name_; }
  /// Pages in-core now.
  std::uint64_t resident_pages() const {
    std::uint64_t n = 0;
    for (std::int64_t page : table_.slot_pages()) n += page != PageTable<Device>::empty_slot ? 1 : 0;
    return n;
  }
  /// Elements of the host array.
  std::uint64_t size() const { return size_; }
  /// Elements per page.
  std::uint32_t page_elements() const { return page_elements_; }
  /// Host pages.
  std::uint64_t pages() const { return table_.pages(); }
  /// Device page slots.
  std::uint64_t slots() const { return slots_; }
  /// The page table (host copy, device copy, host page index array).
  const PageTable<Device>& table() const { return table_; }
  /// The host storage.
  T* host() const { return host_; }
  /// Keep the pages resident from one run to the next (a read-only array that several
  /// runs gather from, with LRU eviction): a run then starts with the last one's pages
  /// instead of an empty table. Off by default (§4: a run starts with a clear table).
  /// Only for arrays no run writes and whose host data does not change between runs.
  /// When the pool holds every page, the first run starts with all of them, uploaded in
  /// one copy: the runs would request each page once anyway, and the first launch then
  /// does its work instead of only raising requests.
  void keep_resident(bool on) { keep_resident_ = on; }

  /// The kernel-side view for the coming launch (with focus words in a focus round).
  PagedView<T> view() const {
    return {pool_.data, table_.device_entries().data, focus_ ? requester_.data : nullptr, size_, page_shift_};
  }

  // ---- The round driver's side (round_driver.hpp calls these, in this order) ----

  /// What serving one round's requests did.
  struct Served {
    std::uint64_t requests = 0;  ///< Pages requested in the launch.
    std::uint64_t served = 0;    ///< Pages uploaded.
  };

  /// Start of a run: every page absent, every slot empty, table uploaded (§4 "Initially,
  /// we clear the page table"); see `keep_resident` for the exceptions. Returns the pages
  /// uploaded.
  std::uint64_t begin_run(const std::string& label) {
    std::uint64_t uploaded = 0;
    if (!keep_resident_) {
      table_.clear();
      for (auto& s : stamps_) s = 0;
    } else if (slots_ == table_.pages() && size_ > 0 && resident_pages() == 0) {
      arena_.upload(pool_, 0, host_, size_, (label + "." + name_ + ".page_in").c_str());
      for (std::uint64_t page = 0; page < slots_; ++page) {
        table_.entries()[page] = page_entry::resident(std::uint32_t(page));
        table_.slot_pages()[page] = std::int64_t(page);
      }
      uploaded = slots_;
    }
    focus_ = false;
    table_.upload((label + "." + name_ + ".table").c_str());
    return uploaded;
  }
  /// Turns the focus words on or off for the coming launch; on resets them (a kernel).
  void set_focus(bool on, const std::string& label) {
    focus_ = on;
    if (on && pages() > 0)
      arena_.device().launch((label + "." + name_ + ".focus_reset").c_str(),
                             blocks_for(pages(), FillKernel<std::uint32_t>::block_threads),
                             FillKernel<std::uint32_t>{requester_.data, pages(), no_thread});
  }
  /// After a launch: the device table comes back to the host.
  void pull_table(const std::string& label) { table_.download((label + "." + name_ + ".table").c_str()); }
  /// Writes every modified page back to the host and clears its bit; returns the pages.
  std::uint64_t write_back(const std::string& label) {
    const std::string l = label + "." + name_ + ".write_back";
    std::uint64_t written = 0;
    auto& entries = table_.entries();
    for (std::uint64_t page = 0; page < entries.size(); ++page) {
      const std::uint32_t e = entries[page];
      if (!page_entry::modified(e)) continue;
      OOC_ASSERT(page_entry::in_core(e));
      arena_.download(host_ + page * page_elements_, pool_, std::uint64_t(page_entry::slot(e)) * page_elements_,
                      page_length(page), l.c_str());
      entries[page] = e & ~page_entry::modified_bit;
      ++written;
    }
    return written;
  }
  /// Focus rounds: the focus words come back to the host; returns the smallest thread id
  /// recorded (no_thread when none).
  std::uint32_t pull_focus(const std::string& label) {
    std::uint32_t smallest = no_thread;
    if (pages() == 0) return smallest;
    arena_.download(requester_host_.data(), requester_, (label + "." + name_ + ".focus").c_str());
    for (std::uint32_t r : requester_host_) smallest = r < smallest ? r : smallest;
    return smallest;
  }
  /// Focus rounds: the pages thread `focus` touched, resident and missing.
  void focus_pages(std::uint32_t focus, std::uint64_t& resident, std::uint64_t& missing) const {
    resident = missing = 0;
    for (std::uint64_t page = 0; page < pages(); ++page) {
      if (requester_host_[page] != focus) continue;
      if (page_entry::in_core(table_.entries()[page])) ++resident;
      else ++missing;
    }
  }
  /// Serves the requests of the last launch into victim slots (see EvictionPolicy in
  /// round_driver.hpp: `lru` false = the paper's reuse of slots in order). Requests go
  /// in ascending page order, or shuffled by `shuffle_seed` when non-zero; thread
  /// `focus`'s pages first and its resident pages never evicted (focus rounds; else
  /// no_thread). `stamp` orders uploads for LRU.
  Served serve(const std::string& label, bool lru, std::uint32_t focus, std::uint64_t shuffle_seed,
               std::uint64_t stamp) {
    const std::string l = label + "." + name_ + ".page_in";
    auto& entries = table_.entries();
    auto& slot_pages = table_.slot_pages();
    const bool focused = focus != no_thread;
    // Collect the requests (clearing their bits), the focus thread's first.
    std::vector<std::uint64_t> requests, others;
    for (std::uint64_t page = 0; page < entries.size(); ++page) {
      if (!page_entry::requested(entries[page])) continue;
      entries[page] &= ~page_entry::requested_bit;
      OOC_ASSERT(!page_entry::in_core(entries[page]));
      (focused && requester_host_[page] == focus ? requests : others).push_back(page);
    }
    if (shuffle_seed != 0) {
      shuffle(requests, shuffle_seed);
      shuffle(others, shuffle_seed ^ 0x5bd1e995u);
    }
    requests.insert(requests.end(), others.begin(), others.end());
    Served result;
    result.requests = requests.size();
    if (requests.empty()) return result;
    // Victim slots: never one holding a page of the focus thread.
    std::vector<std::uint64_t> victims;
    auto is_protected = [&](std::uint64_t slot) {
      const std::int64_t page = slot_pages[slot];
      return focused && page >= 0 && requester_host_[std::uint64_t(page)] == focus;
    };
    if (!lru) {
      // The paper: the slots of the previous round are reused, in slot order.
      for (std::uint64_t s = 0; s < slots_; ++s)
        if (!is_protected(s)) victims.push_back(s);
    } else {
      // LRU: empty slots first, then the least recently uploaded (ties by slot).
      std::vector<std::uint64_t> used;
      for (std::uint64_t s = 0; s < slots_; ++s) {
        if (is_protected(s)) continue;
        (slot_pages[s] < 0 ? victims : used).push_back(s);
      }
      std::stable_sort(used.begin(), used.end(),
                       [&](std::uint64_t a, std::uint64_t b) { return stamps_[a] < stamps_[b]; });
      victims.insert(victims.end(), used.begin(), used.end());
    }
    const std::uint64_t n = requests.size() < victims.size() ? requests.size() : victims.size();
    // The round's pages go up as one batch (a small arena's pages, tens of KiB each, would
    // otherwise be copied one after another on one thread).
    copies_.clear();
    for (std::uint64_t k = 0; k < n; ++k) {
      const std::uint64_t page = requests[k], slot = victims[k];
      // Evict: a modified victim was written back before serving, so it is clean.
      const std::int64_t old = slot_pages[slot];
      if (old >= 0) entries[std::uint64_t(old)] = page_entry::absent;
      copies_.push_back(HostToDeviceCopy{pool_.data + slot * page_elements_, host_ + page * page_elements_,
                                         std::size_t(page_length(page) * sizeof(T))});
      entries[page] = page_entry::resident(std::uint32_t(slot));
      slot_pages[slot] = std::int64_t(page);
      stamps_[slot] = stamp;
    }
    arena_.upload_batch(copies_.data(), copies_.size(), l.c_str());
    result.served = n;
    return result;
  }
  /// Before the next launch: the host table goes to the device.
  void push_table(const std::string& label) { table_.upload((label + "." + name_ + ".table").c_str()); }

 private:
  static std::uint32_t log2(std::uint32_t v) {
    std::uint32_t s = 0;
    while ((1u << s) < v) ++s;
    return s;
  }
  static std::uint32_t checked_page_elements(std::uint32_t page_elements, const std::string& name) {
    if (page_elements == 0 || (page_elements & (page_elements - 1)) != 0)
      throw std::invalid_argument("ooc: paged array '" + name + "': page size " + std::to_string(page_elements) +
                                  " elements is not a power of two");
    return page_elements;
  }
  static std::uint64_t checked_slots(std::uint64_t slots, std::uint64_t size, std::uint32_t page_elements,
                                     const std::string& name) {
    const std::uint64_t pages = pages_for(size, page_elements);
    if (slots == 0 && pages > 0)
      throw std::invalid_argument("ooc: paged array '" + name + "' has no device page slot (" +
                                  std::to_string(pages) + " pages of " + std::to_string(page_elements) +
                                  " elements): give it more of the arena");
    if (slots > page_entry::max_slots)
      throw std::invalid_argument("ooc: paged array '" + name + "': " + std::to_string(slots) +
                                  " slots exceed the 2^29 a page table entry addresses");
    return slots < pages ? slots : pages;  // more slots than pages would never be used
  }
  std::uint64_t page_length(std::uint64_t page) const {
    const std::uint64_t start = page * page_elements_;
    return size_ - start < page_elements_ ? size_ - start : page_elements_;
  }
  static void shuffle(std::vector<std::uint64_t>& v, std::uint64_t seed) {
    if (seed == 0 || v.size() < 2) return;
    std::uint64_t state = seed;
    for (std::uint64_t i = v.size() - 1; i > 0; --i) {
      state += 0x9E3779B97F4A7C15ull;  // SplitMix64: the order depends only on the seed
      std::uint64_t z = state;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
      z ^= z >> 31;
      std::swap(v[i], v[z % (i + 1)]);
    }
  }

  DeviceArena<Device>& arena_;
  T* host_;
  std::uint64_t size_;
  std::uint32_t page_elements_;
  std::uint32_t page_shift_;
  std::uint64_t slots_;
  std::string name_;
  PageTable<Device> table_;
  std::vector<std::uint64_t> stamps_;          // per slot: the stamp of its last upload (LRU)
  std::vector<std::uint32_t> requester_host_;  // per page: host copy of the focus words
  DeviceSpan<T> pool_{};
  DeviceSpan<std::uint32_t> requester_{};
  bool focus_ = false;
  bool keep_resident_ = false;
  std::vector<HostToDeviceCopy> copies_;  // a round's page-ins, kept for their capacity
};

}  // namespace ooc
