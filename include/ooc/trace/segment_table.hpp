/// \file
/// The segment table of the out-of-core traversal (§6): every treelet of an Hlbvh is one
/// segment (its nodes with its local geometry, one contiguous run of words), paged into
/// fixed-size device slots the way §4 pages an array. The table is a `PageTable` (one
/// 32-bit entry a treelet: bit 31 in-core, bit 30 requested, bits 0-28 the slot), kept on
/// the host and on the device; the host page index array records the treelet in each slot.
///
/// Slots are all as large as the largest segment (rounded up to the arena's 256-byte
/// alignment), carved from one allocation of the caller's byte budget: a budget below one
/// slot is an error that names the least budget. The segment descriptors (32 bytes a
/// treelet) stay on the device for the whole render.
///
/// Serving policy (`serve`, between rounds): the device table is copied to the host; the
/// requested treelets are served in ascending treelet id (`ServeOrder::ascending_id`, the
/// default) or most waiting rays first (`most_requested`: the kernel also counts the rays
/// suspended on each treelet), as many as there are slots; each
/// goes into the slot a clock hand points at, the hand cycling over the slots in order, so
/// empty slots fill first and then the segment uploaded longest ago is evicted (FIFO). A
/// round never evicts a segment it uploaded itself, and a segment that rays did not request
/// stays resident until the hand comes round to it. A served request is always usable by
/// the next round (nothing changes during a round), so every round with requests lets the
/// rays waiting on at least one treelet advance: traversal cannot livelock.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/bvh/hlbvh.hpp"
#include "ooc/config.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/fill_kernels.hpp"
#include "ooc/memory/page_table.hpp"
#include "ooc/memory/size.hpp"

namespace ooc {

/// The order in which `SegmentTable::serve` serves a round's requests (results never
/// depend on it; rounds and traffic do).
enum class ServeOrder {
  ascending_id,    ///< Ascending treelet id (default).
  most_requested,  ///< Most waiting rays first, ties by ascending id: more rays advance per upload.
};

/// A tracer's error: a budget that cannot hold one segment, a batch that does not fit, a
/// run past its round cap. The message says what was needed.
class TraceError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The device view of a segment table, passed by value to the traversal kernel.
struct SegmentTableView {
  std::uint32_t* entries;           ///< One entry a treelet (page_entry bits).
  std::uint32_t* waiting;           ///< Rays waiting on each treelet this round (null: not counted).
  const TreeletSegment* segments;   ///< One descriptor a treelet.
  const std::uint32_t* pool;        ///< The slots, `stride_words` words each.
  std::uint64_t stride_words;       ///< Words of one slot.

  /// Fills treelet `k`'s view and first sorted position and returns true when it is
  /// in-core; else raises its request (once: the bit is tested first) and returns false.
  template <class Block>
  OOC_HD OOC_FORCE_INLINE bool find(const Block& block, std::uint32_t k, TreeletView& view,
                                    std::uint32_t& first) const {
    const std::uint32_t e = block.atomic_load(entries + k);
    if (!page_entry::in_core(e)) {
      if (!page_entry::requested(e)) block.atomic_or(entries + k, page_entry::requested_bit);
      if (waiting != nullptr) block.atomic_add(waiting + k, 1u);
      return false;
    }
    const TreeletSegment s = segments[k];
    view = treelet_view(pool + std::uint64_t(page_entry::slot(e)) * stride_words, s);
    first = std::uint32_t(s.first_primitive);
    return true;
  }
};

/// What one `serve` did.
struct SegmentServe {
  std::uint64_t requests = 0;  ///< Treelets requested in the last round.
  std::uint64_t served = 0;    ///< Of which uploaded now.
  std::uint64_t bytes = 0;     ///< Segment bytes uploaded.
};

/// The segment table of one Hlbvh on one arena: descriptors, table and slot pool.
template <class Device>
class SegmentTable {
 public:
  /// The slot size for `h`: its largest segment, rounded up to the arena alignment.
  static std::uint64_t slot_bytes(const Hlbvh& h) {
    const std::uint64_t a = DeviceArena<Device>::alignment;
    return (h.largest_segment_bytes() + a - 1) / a * a;
  }
  /// The least budget that holds one slot for `h` (0 when it has no treelet).
  static std::uint64_t min_budget_bytes(const Hlbvh& h) { return h.treelets.empty() ? 0 : slot_bytes(h); }
  /// Slots a budget of `budget_bytes` gives for `h` (never more than its treelets).
  static std::uint64_t slots_for(const Hlbvh& h, std::uint64_t budget_bytes) {
    if (h.treelets.empty()) return 0;
    const std::uint64_t slots = budget_bytes / slot_bytes(h);
    return slots < h.treelets.size() ? slots : h.treelets.size();
  }

  /// The table of `h` with the slots that `budget_bytes` holds, all taken from `arena`
  /// (descriptors uploaded now); throws TraceError naming the least budget when it holds
  /// no slot, and ArenaOverflow when the arena cannot hold the table.
  SegmentTable(DeviceArena<Device>& arena, const Hlbvh& h, std::uint64_t budget_bytes,
               ServeOrder order = ServeOrder::ascending_id)
      : arena_(arena), h_(h), order_(order), slots_(slots_for(h, budget_bytes)), stride_words_(slot_bytes(h) / 4),
        table_(arena, h.treelets.size(), slots_for(h, budget_bytes), "trace.segment_table") {
    if (!h.treelets.empty() && slots_ == 0)
      throw TraceError("ooc: trace: a segment budget of " + std::to_string(budget_bytes) + " bytes (" +
                       format_bytes(budget_bytes) + ") holds no treelet slot; the largest treelet segment needs at least " +
                       std::to_string(min_budget_bytes(h)) + " bytes (" + format_bytes(min_budget_bytes(h)) + ")");
    if (slots_ > page_entry::max_slots) throw TraceError("ooc: trace: more segment slots than a table entry addresses");
    // Descriptors and pool stay for the table's life; a failure returns what was taken.
    DeviceSpan<TreeletSegment> segments = arena_.template allocate<TreeletSegment>(h.treelets.size(), "trace.segments");
    try {
      pool_ = arena_.template allocate<std::uint32_t>(slots_ * stride_words_, "trace.segment_slots");
    } catch (...) {
      arena_.free(segments);
      throw;
    }
    if (order_ == ServeOrder::most_requested) {
      try {
        waiting_ = arena_.template allocate<std::uint32_t>(h.treelets.size(), "trace.segment_waiting");
      } catch (...) {
        arena_.free(pool_);
        arena_.free(segments);
        throw;
      }
      clear_waiting();
    }
    segments_ = segments;
    arena_.upload(segments_, h.treelets.data(), "trace.segments");
    table_.upload("trace.segment_table");
  }
  SegmentTable(const SegmentTable&) = delete;
  SegmentTable& operator=(const SegmentTable&) = delete;
  /// Returns the descriptors and the pool to the arena.
  ~SegmentTable() {
    if (waiting_.data != nullptr) arena_.free(waiting_);
    arena_.free(pool_);
    arena_.free(segments_);
  }

  /// Slots on the device.
  std::uint64_t slots() const { return slots_; }
  /// Bytes of one slot.
  std::uint64_t slot_stride_bytes() const { return 4 * stride_words_; }
  /// Device bytes the table holds: descriptors, entries and slots (each rounded as the arena does).
  std::uint64_t device_bytes() const {
    return DeviceArena<Device>::template footprint<TreeletSegment>(segments_.size) +
           (waiting_.data != nullptr ? DeviceArena<Device>::template footprint<std::uint32_t>(waiting_.size) : 0) +
           DeviceArena<Device>::template footprint<std::uint32_t>(table_.pages()) +
           DeviceArena<Device>::template footprint<std::uint32_t>(pool_.size);
  }
  /// Bytes of the segments resident now.
  std::uint64_t resident_segment_bytes() const {
    std::uint64_t bytes = 0;
    for (std::int64_t k : table_.slot_pages()) bytes += k >= 0 ? h_.treelets[std::size_t(k)].bytes() : 0;
    return bytes;
  }
  /// The host copy of the entries (tests).
  const std::vector<std::uint32_t>& entries() const { return table_.entries(); }

  /// The view for kernels.
  SegmentTableView view() const {
    return SegmentTableView{table_.device_entries().data, waiting_.data, segments_.data, pool_.data, stride_words_};
  }

  /// When every treelet has a slot, uploads those not resident yet (ascending id) and the
  /// table, so that traversal needs no request round; returns what it uploaded.
  SegmentServe preload_if_all_fit() {
    SegmentServe out;
    if (slots_ < h_.treelets.size()) return out;
    for (std::uint64_t k = 0; k < h_.treelets.size(); ++k)
      if (!page_entry::in_core(table_.entries()[k])) {
        out.bytes += place(k);
        ++out.served;
      }
    if (out.served > 0) table_.upload("trace.segment_table");
    return out;
  }

  /// Between rounds: pulls the device table, serves the requests (ascending id, clock
  /// eviction, see the file comment), clears the request bits and pushes the table back
  /// when anything was requested.
  SegmentServe serve() {
    SegmentServe out;
    table_.download("trace.segment_table");
    std::vector<std::uint32_t>& entries = table_.entries();
    std::vector<std::uint64_t> requested;
    for (std::uint64_t k = 0; k < entries.size(); ++k) {
      if (!page_entry::requested(entries[k])) continue;
      entries[k] &= ~page_entry::requested_bit;
      requested.push_back(k);
    }
    out.requests = requested.size();
    if (order_ == ServeOrder::most_requested && !requested.empty()) {
      // Most waiting rays first; a stable sort keeps ascending ids among equal counts.
      waiting_host_.resize(waiting_.size);
      arena_.download(waiting_host_.data(), waiting_, "trace.segment_waiting");
      std::stable_sort(requested.begin(), requested.end(), [this](std::uint64_t a, std::uint64_t b) {
        return waiting_host_[a] > waiting_host_[b];
      });
      clear_waiting();
    }
    for (std::uint64_t k : requested) {
      if (out.served == slots_) break;
      out.bytes += place(k);
      ++out.served;
    }
    if (out.requests > 0) table_.upload("trace.segment_table");
    return out;
  }

 private:
  /// Uploads treelet k into the clock hand's slot (evicting its segment); returns bytes.
  std::uint64_t place(std::uint64_t k) {
    const std::uint64_t slot = hand_;
    hand_ = hand_ + 1 == slots_ ? 0 : hand_ + 1;
    std::int64_t& held = table_.slot_pages()[slot];
    if (held >= 0) table_.entries()[std::size_t(held)] = page_entry::absent;
    held = std::int64_t(k);
    const TreeletSegment& s = h_.treelets[k];
    arena_.upload(pool_, slot * stride_words_, h_.segments.data() + s.offset, s.words(), "trace.segment");
    table_.entries()[k] = page_entry::resident(std::uint32_t(slot));
    return s.bytes();
  }

  /// Zeroes the device's waiting counts (a fill kernel: no bus traffic).
  void clear_waiting() {
    arena_.device().launch("trace.segment_waiting_clear", blocks_for(waiting_.size, FillKernel<std::uint32_t>::block_threads),
                           FillKernel<std::uint32_t>{waiting_.data, waiting_.size, 0u});
  }

  DeviceArena<Device>& arena_;
  const Hlbvh& h_;
  ServeOrder order_;
  std::uint64_t slots_;
  std::uint64_t stride_words_;
  PageTable<Device> table_;
  DeviceSpan<TreeletSegment> segments_{};
  DeviceSpan<std::uint32_t> pool_{};
  DeviceSpan<std::uint32_t> waiting_{};
  std::vector<std::uint32_t> waiting_host_;
  std::uint64_t hand_ = 0;
};

}  // namespace ooc
