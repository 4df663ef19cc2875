/// \file
/// The round driver (§4 "Out-of-Core Process, Request, and Swap" and "Iterative Kernels
/// Launches"): every thread's status flag is set; the caller's kernel runs over the paged
/// arrays' views; then the driver copies the page tables back, writes back the modified
/// pages, serves the requests into free or evicted slots, updates the tables and the host
/// page index arrays, copies the tables to the device, and launches again, until every
/// thread has cleared its flag. Modified pages are written back after every launch, the
/// last one included, so the host arrays hold every write when `run` returns.
///
/// Progress guarantee. A plain scheme can livelock: with two slots, thread 0 needing
/// pages {0, 2} and thread 1 pages {1, 3} evict each other forever. So after any round
/// (but the first, which starts with nothing in-core) that completes no thread, the next
/// round runs in *focus* mode: every access of an active thread also records
/// `atomic_min(requester[page], thread)`; afterwards the driver takes T*, the smallest
/// thread recorded, keeps T*'s resident pages, evicts only others, and serves T*'s
/// missing pages first. Each focus round T* keeps what it has and gains at least one
/// page, so it completes, unless it needs more pages of one array at once than the array
/// has slots: then `run` throws PagingError naming the array, the thread, the pages and
/// the slots. Threads that stay active without touching any page, and more than
/// `max_rounds` rounds, are errors too: `run` never loops forever. Normal rounds carry
/// no focus atomics. Kernels keep the restart contract of paged_array.hpp.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/fill_kernels.hpp"
#include "ooc/memory/paged_array.hpp"
#include "ooc/memory/traffic.hpp"

namespace ooc {

/// Which resident pages make room for requested ones.
enum class EvictionPolicy {
  paper,  ///< §4: the slots of the previous round are reused, in slot order, whatever they hold.
  lru,    ///< Pages stay resident across rounds; empty slots first, then the least recently uploaded.
};

/// Options of the round driver.
struct PagingConfig {
  EvictionPolicy eviction = EvictionPolicy::paper;  ///< Eviction policy; the paper's by default (§4).
  bool shuffle_requests = false;   ///< Debug: serve requests in a shuffled order (results must not change).
  std::uint64_t shuffle_seed = 0x9E3779B97F4A7C15ull;  ///< Seed of the shuffled orders (debug).
  std::uint64_t max_rounds = 1u << 20;  ///< Last-resort cap on rounds of one run; beyond it, PagingError.
  bool focus_rounds = true;  ///< The progress guarantee; off only to show the livelock it prevents (tests).
};

/// What one run of the driver did.
struct PagingStats {
  std::uint64_t threads = 0;             ///< Threads of the run.
  std::uint64_t rounds = 0;              ///< Launches of the caller's kernel.
  std::uint64_t focus_rounds = 0;        ///< Of which in focus mode.
  std::uint64_t pages_uploaded = 0;      ///< Pages copied host -> device.
  std::uint64_t pages_written_back = 0;  ///< Modified pages copied device -> host.
  TrafficCounts traffic;                 ///< Every byte the run moved (tables, pages, counters).
};

/// The round driver's error: a run that cannot make progress or ran past max_rounds.
class PagingError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// What the caller's launch function gets each round.
struct PagingRound {
  const char* label = "";                  ///< Label for the launch: "<run label>.round".
  std::uint64_t index = 0;                 ///< Round number, from 0.
  bool focus = false;                      ///< True in a focus round (views carry focus words).
  std::uint64_t threads = 0;               ///< Threads of the run; thread ids are [0, threads).
  DeviceSpan<std::uint32_t> status{};      ///< Per-thread flags: non-zero = still to do; a thread clears its own.
};

/// Runs kernels over paged arrays in rounds until every thread is done.
template <class Device>
class RoundDriver {
 public:
  /// A driver that takes its status flags from `arena`.
  explicit RoundDriver(DeviceArena<Device>& arena, PagingConfig config = {}) : arena_(arena), config_(config) {}

  /// Arena bytes `run` takes for `threads` threads (status flags and one counter).
  static std::uint64_t arena_bytes(std::uint64_t threads) {
    return DeviceArena<Device>::template footprint<std::uint32_t>(threads) +
           DeviceArena<Device>::template footprint<std::uint64_t>(1);
  }
  /// The options.
  const PagingConfig& config() const { return config_; }

  /// Runs `launch(const PagingRound&)` over `threads` threads and the paged `arrays` until
  /// every status flag is clear. `launch` launches the caller's kernel with
  /// `round.label`, `round.status` and each array's `view()`.
  template <class Launch, class... Arrays>
  PagingStats run(const char* label, std::uint64_t threads, Launch&& launch, Arrays&... arrays) {
    PagingStats stats;
    stats.threads = threads;
    if (threads == 0) return stats;
    if (threads >= no_thread)
      throw std::invalid_argument("ooc: paging run '" + std::string(label) + "': " + std::to_string(threads) +
                                  " threads exceed the 32-bit thread ids of the focus words");
    const std::string run_label = label;
    const std::string round_label = run_label + ".round";
    const TrafficCounts traffic_before = arena_.traffic().total();
    Device& device = arena_.device();

    // Status flags and the active-thread counter live in the arena for the whole run.
    Buffers buffers(arena_, threads, run_label);
    device.launch((run_label + ".status_init").c_str(), blocks_for(threads, FillKernel<std::uint32_t>::block_threads),
                  FillKernel<std::uint32_t>{buffers.status.data, threads, 1u});
    ((stats.pages_uploaded += arrays.begin_run(run_label)), ...);

    std::uint64_t active = threads;
    bool focus = false;
    for (std::uint64_t round = 0;; ++round) {
      if (round >= config_.max_rounds)
        throw PagingError("ooc: paging run '" + run_label + "' stopped after " + std::to_string(round) +
                          " rounds (max_rounds) with " + std::to_string(active) + " of " + std::to_string(threads) +
                          " threads still active");
      (arrays.set_focus(focus, run_label), ...);
      // Launch the caller's kernel.
      PagingRound info;
      info.label = round_label.c_str();
      info.index = round;
      info.focus = focus;
      info.threads = threads;
      info.status = buffers.status;
      launch(static_cast<const PagingRound&>(info));
      ++stats.rounds;
      stats.focus_rounds += focus ? 1 : 0;

      // Count the threads still active (a kernel, then 8 bytes down).
      const std::uint64_t before = active;
      active = count_active(buffers, threads, run_label);
      OOC_ASSERT(active <= before);
      const bool progressed = active < before;

      // Tables back to the host; modified pages written back.
      (arrays.pull_table(run_label), ...);
      ((stats.pages_written_back += arrays.write_back(run_label)), ...);
      if (active == 0) break;

      // Focus rounds: find T*, check that its pages can fit.
      std::uint32_t focus_thread = no_thread;
      if (focus) {
        ((focus_thread = min_thread(focus_thread, arrays.pull_focus(run_label))), ...);
        if (!progressed) check_focus(run_label, round, active, focus_thread, arrays...);
      }

      // Serve the requests; the stamp orders uploads across rounds for LRU.
      const std::uint64_t shuffle_seed =
          config_.shuffle_requests ? mix(config_.shuffle_seed ^ mix(round + 1)) | 1u : 0u;
      std::uint64_t requests = 0, served = 0;
      (serve_one(arrays, run_label, focus_thread, shuffle_seed, requests, served), ...);
      stats.pages_uploaded += served;
      if (!progressed && requests == 0 && focus)
        throw PagingError("ooc: paging run '" + run_label + "': round " + std::to_string(round) + ": " +
                          std::to_string(active) + " threads stay active but request no page (thread " +
                          std::to_string(focus_thread) + " first): a kernel that never clears its status flag");
      OOC_ASSERT(focus || requests == 0 || served > 0);  // without focus every slot is a victim

      (arrays.push_table(run_label), ...);
      // A round that completed no thread (the first excepted: it starts with nothing
      // in-core) may be a livelock: the next one runs in focus mode.
      focus = !progressed && (round > 0 || requests == 0) && config_.focus_rounds;
    }
    stats.traffic = arena_.traffic().total() - traffic_before;
    return stats;
  }

 private:
  struct Buffers {
    DeviceArena<Device>& arena;
    DeviceSpan<std::uint32_t> status{};
    DeviceSpan<std::uint64_t> counter{};
    Buffers(DeviceArena<Device>& a, std::uint64_t threads, const std::string& label) : arena(a) {
      status = arena.template allocate<std::uint32_t>(threads, (label + ".status").c_str());
      try {
        counter = arena.template allocate<std::uint64_t>(1, (label + ".counter").c_str());
      } catch (...) {
        arena.free(status);
        throw;
      }
    }
    ~Buffers() {
      arena.free(counter);
      arena.free(status);
    }
  };

  /// Zeroes the counter, counts the non-zero flags into it, brings it to the host.
  std::uint64_t count_active(Buffers& buffers, std::uint64_t threads, const std::string& label) {
    Device& device = arena_.device();
    device.launch((label + ".count_reset").c_str(), 1, FillKernel<std::uint64_t>{buffers.counter.data, 1, 0});
    device.launch((label + ".count").c_str(), blocks_for(threads, CountNonzeroKernel::block_threads),
                  CountNonzeroKernel{buffers.status.data, threads, buffers.counter.data});
    std::uint64_t count = 0;
    arena_.download(&count, buffers.counter, (label + ".count").c_str());
    return count;
  }

  template <class Array>
  void serve_one(Array& array, const std::string& label, std::uint32_t focus_thread, std::uint64_t shuffle_seed,
                 std::uint64_t& requests, std::uint64_t& served) {
    auto result = array.serve(label, config_.eviction == EvictionPolicy::lru, focus_thread, shuffle_seed,
                              ++upload_stamp_);
    requests += result.requests;
    served += result.served;
  }

  /// A focus round that completed nothing: T* must exist and fit in every array.
  template <class... Arrays>
  void check_focus(const std::string& label, std::uint64_t round, std::uint64_t active, std::uint32_t focus_thread,
                   Arrays&... arrays) {
    if (focus_thread == no_thread)
      throw PagingError("ooc: paging run '" + label + "': round " + std::to_string(round) + ": " +
                        std::to_string(active) +
                        " threads stay active but none touched a paged array: a kernel that never clears its "
                        "status flag");
    (check_fits(label, focus_thread, arrays), ...);
    std::uint64_t missing = 0;
    (add_missing(focus_thread, arrays, missing), ...);
    if (missing == 0)
      throw PagingError("ooc: paging run '" + label + "': round " + std::to_string(round) + ": thread " +
                        std::to_string(focus_thread) +
                        " has every page it touched in-core yet stays active: a kernel that never clears its "
                        "status flag");
  }
  template <class Array>
  static void add_missing(std::uint32_t focus_thread, const Array& array, std::uint64_t& missing) {
    std::uint64_t r = 0, m = 0;
    array.focus_pages(focus_thread, r, m);
    missing += m;
  }
  template <class Array>
  void check_fits(const std::string& label, std::uint32_t focus_thread, const Array& array) {
    std::uint64_t resident = 0, missing = 0;
    array.focus_pages(focus_thread, resident, missing);
    if (resident + missing > array.slots())
      throw PagingError("ooc: paging run '" + label + "' cannot make progress: thread " + std::to_string(focus_thread) +
                        " needs at least " + std::to_string(resident + missing) + " pages of array '" + array.name() +
                        "' at once, but it has only " + std::to_string(array.slots()) + " slots (" +
                        std::to_string(array.page_elements()) + " elements a page); give it at least " +
                        std::to_string(resident + missing) + " slots");
  }

  static std::uint32_t min_thread(std::uint32_t a, std::uint32_t b) { return a < b ? a : b; }
  static std::uint64_t mix(std::uint64_t x) {
    x += 0x9E3779B97F4A7C15ull;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    return x ^ (x >> 31);
  }

  DeviceArena<Device>& arena_;
  PagingConfig config_;
  std::uint64_t upload_stamp_ = 0;
};

}  // namespace ooc
