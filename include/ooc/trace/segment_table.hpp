/// \file
/// The segment table of the out-of-core traversal (§6): every treelet of an Hlbvh is one
/// segment (its nodes with its local geometry, one contiguous run of words), paged into a
/// device pool the way §4 pages an array. The table is a `PageTable` (one 32-bit entry a
/// treelet: bit 31 in-core, bit 30 requested, bits 0-28 where it lies), kept on the host
/// and on the device.
///
/// The pool is the caller's byte budget, one allocation, in units of the arena's 256-byte
/// alignment; an entry's slot field is the unit at which its segment starts. Segments
/// take the units they need, not a slot the size of the largest: the treelets §6 pages
/// differ in size (large roots of a few to 16K triangles), and on the 4M-triangle shelves
/// a quarter of the treelet bytes held 61 of 404 in slots of the largest size, and holds
/// 105 at their own sizes. A budget below the largest segment is an error that names the
/// least budget. The segment descriptors (32 bytes a treelet) stay on the device for the
/// whole render.
///
/// Serving policy (`serve`, between rounds; the round's segments go up as one batch of
/// copies, `DeviceArena::upload_batch`): the device table is copied to the host; the
/// requested treelets are served in ascending treelet id (`ServeOrder::ascending_id`, the
/// default) or most waiting rays first (`most_requested`: the kernel also counts the rays
/// suspended on each treelet). Each goes where a hand points in the pool, the hand moving
/// on past it and back to the pool's start when the segment would not fit before the end;
/// the segments it overlaps are evicted, so free units fill first and then the segments
/// uploaded longest ago go (FIFO by place, a clock over units; approximately, since the
/// segments in a tail the hand skipped when it wrapped stay for one more lap). A round never evicts a
/// segment it uploaded itself: serving stops at the first request that would, and a
/// segment that rays did not request stays resident until the hand comes round to it. The
/// round's first request always fits (the budget holds the largest segment), and a served
/// request is usable by the next round (nothing changes during a round), so every round
/// with requests lets the rays waiting on at least one treelet advance: traversal cannot
/// livelock.
#pragma once

#include <algorithm>
#include <cstdint>
#include <iterator>
#include <map>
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
#include "ooc/trace/wide_bvh.hpp"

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

/// The device view of a segment table, passed by value to the traversal kernel; `Segment`
/// is the treelets' descriptor (`TreeletSegment` for the build's layout,
/// `WideTreeletSegment` for the tracer's wide one, trace/wide_bvh.hpp).
template <class Segment>
struct SegmentTableView {
  std::uint32_t* entries;           ///< One entry a treelet (page_entry bits).
  std::uint32_t* waiting;           ///< Rays waiting on each treelet this round (null: not counted).
  const Segment* segments;          ///< One descriptor a treelet.
  const std::uint32_t* pool;        ///< The pool, in units of `stride_words` words.
  std::uint64_t stride_words;       ///< Words of one unit (an entry's slot field counts units).

  /// Fills treelet `k`'s view (`segment_view` of its slot) and first sorted position and
  /// returns true when it is in-core; else raises its request (once: the bit is tested
  /// first) and returns false.
  template <class Block, class View>
  OOC_HD OOC_FORCE_INLINE bool find(const Block& block, std::uint32_t k, View& view, std::uint32_t& first) const {
    const std::uint32_t e = block.atomic_load(entries + k);
    if (!page_entry::in_core(e)) {
      if (!page_entry::requested(e)) block.atomic_or(entries + k, page_entry::requested_bit);
      if (waiting != nullptr) block.atomic_add(waiting + k, 1u);
      return false;
    }
    const Segment s = segments[k];
    view = segment_view(pool + std::uint64_t(page_entry::slot(e)) * stride_words, s);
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

/// The segment table of one hierarchy on one arena: descriptors, table and segment pool.
/// `Hierarchy` is a `WideHlbvh` (the tracer's default) or an `Hlbvh` (its `Segment`
/// descriptors, `treelets`, `segments` words).
template <class Device, class Hierarchy = WideHlbvh>
class SegmentTable {
 public:
  using Segment = typename Hierarchy::Segment;  ///< A treelet's descriptor.
  /// Bytes of a pool unit: the arena's alignment, so every segment starts aligned.
  static constexpr std::uint64_t unit_bytes = DeviceArena<Device>::alignment;
  /// Pool units segment `s` takes.
  static std::uint64_t units(const Segment& s) { return (s.bytes() + unit_bytes - 1) / unit_bytes; }
  /// The least budget for `h`: its largest segment, in whole units (0 when it has no treelet).
  static std::uint64_t min_budget_bytes(const Hierarchy& h) {
    return (h.largest_segment_bytes() + unit_bytes - 1) / unit_bytes * unit_bytes;
  }
  /// The budget that holds every treelet of `h` at once.
  static std::uint64_t everything_bytes(const Hierarchy& h) {
    std::uint64_t total = 0;
    for (const Segment& s : h.treelets) total += units(s);
    return total * unit_bytes;
  }

  /// The table of `h` with a pool of `budget_bytes` (whole units, at most what holds every
  /// treelet), all taken from `arena` (descriptors uploaded now); throws TraceError naming
  /// the least budget when it holds no segment, and ArenaOverflow when the arena cannot
  /// hold the table.
  SegmentTable(DeviceArena<Device>& arena, const Hierarchy& h, std::uint64_t budget_bytes,
               ServeOrder order = ServeOrder::ascending_id)
      : arena_(arena), h_(h), order_(order),
        pool_units_(std::min(budget_bytes, everything_bytes(h)) / unit_bytes),
        table_(arena, h.treelets.size(), 0, "trace.segment_table") {
    if (!h.treelets.empty() && budget_bytes < min_budget_bytes(h))
      throw TraceError("ooc: trace: a segment budget of " + std::to_string(budget_bytes) + " bytes (" +
                       format_bytes(budget_bytes) + ") holds no treelet; the largest treelet segment needs at least " +
                       std::to_string(min_budget_bytes(h)) + " bytes (" + format_bytes(min_budget_bytes(h)) + ")");
    if (pool_units_ > page_entry::max_slots)
      throw TraceError("ooc: trace: a segment pool larger than a table entry addresses");
    // Descriptors and pool stay for the table's life; a failure returns what was taken.
    DeviceSpan<Segment> segments = arena_.template allocate<Segment>(h.treelets.size(), "trace.segments");
    try {
      pool_ = arena_.template allocate<std::uint32_t>(pool_units_ * stride_words, "trace.segment_pool");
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

  /// Bytes of the pool.
  std::uint64_t pool_bytes() const { return pool_units_ * unit_bytes; }
  /// Treelets resident now.
  std::uint64_t resident_count() const { return resident_.size(); }
  /// Device bytes the table holds: descriptors, entries and pool (each rounded as the arena does).
  std::uint64_t device_bytes() const {
    return DeviceArena<Device>::template footprint<Segment>(segments_.size) +
           (waiting_.data != nullptr ? DeviceArena<Device>::template footprint<std::uint32_t>(waiting_.size) : 0) +
           DeviceArena<Device>::template footprint<std::uint32_t>(table_.pages()) +
           DeviceArena<Device>::template footprint<std::uint32_t>(pool_.size);
  }
  /// Bytes of the segments resident now.
  std::uint64_t resident_segment_bytes() const {
    std::uint64_t bytes = 0;
    for (const auto& r : resident_) bytes += h_.treelets[r.second.treelet].bytes();
    return bytes;
  }
  /// The host copy of the entries (tests).
  const std::vector<std::uint32_t>& entries() const { return table_.entries(); }

  /// The view for kernels.
  SegmentTableView<Segment> view() const {
    return SegmentTableView<Segment>{table_.device_entries().data, waiting_.data, segments_.data, pool_.data, stride_words};
  }

  /// When the pool holds every treelet, uploads those not resident yet (ascending id) and
  /// the table, so that traversal needs no request round; returns what it uploaded.
  SegmentServe preload_if_all_fit() {
    SegmentServe out;
    if (pool_bytes() < everything_bytes(h_)) return out;
    ++round_;
    for (std::uint64_t k = 0; k < h_.treelets.size(); ++k)
      if (!page_entry::in_core(table_.entries()[k])) {
        out.bytes += place(k);
        ++out.served;
      }
    upload_placed();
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
    ++round_;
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
      const std::uint64_t bytes = place(k);
      if (bytes == 0) break;  // it would evict a segment of this round
      out.bytes += bytes;
      ++out.served;
    }
    upload_placed();
    if (out.requests > 0) table_.upload("trace.segment_table");
    return out;
  }

 private:
  /// A resident segment: its treelet, its units, the serving round that placed it.
  struct Resident {
    std::uint64_t treelet;  ///< Treelet id.
    std::uint64_t units;    ///< Pool units it takes.
    std::uint64_t round;    ///< `round_` when it was placed.
  };

  /// Places treelet k at the hand (back to the pool's start when it would not fit before
  /// the end), evicting the segments it overlaps, and queues its upload (`upload_placed`);
  /// returns its bytes, or 0 (and changes nothing) when one of those was placed this round.
  std::uint64_t place(std::uint64_t k) {
    const Segment& s = h_.treelets[k];
    const std::uint64_t need = units(s);
    OOC_ASSERT(need > 0);  // a segment holds at least its root node
    const std::uint64_t at = hand_ + need > pool_units_ ? 0 : hand_;
    // The residents [first, last) overlap [at, at + need): the one that starts below `at`
    // and reaches past it, and those that start inside.
    auto first = resident_.lower_bound(at);
    if (first != resident_.begin()) {
      auto before = std::prev(first);
      if (before->first + before->second.units > at) first = before;
    }
    auto last = first;
    for (; last != resident_.end() && last->first < at + need; ++last)
      if (last->second.round == round_) return 0;
    for (auto it = first; it != last; ++it) table_.entries()[it->second.treelet] = page_entry::absent;
    resident_.erase(first, last);
    resident_.emplace(at, Resident{k, need, round_});
    hand_ = at + need;
    OOC_ASSERT((at + need) * stride_words <= pool_.size);
    placed_.push_back(HostToDeviceCopy{pool_.data + at * stride_words, h_.segments.data() + s.offset, s.bytes()});
    table_.entries()[k] = page_entry::resident(std::uint32_t(at));
    return s.bytes();
  }
  /// Uploads the segments placed since the last call, one batch: a round never places two
  /// segments on the same units, so the copies are independent.
  void upload_placed() {
    if (placed_.empty()) return;
    arena_.upload_batch(placed_.data(), placed_.size(), "trace.segment");
    placed_.clear();
  }

  /// Zeroes the device's waiting counts (a fill kernel: no bus traffic).
  void clear_waiting() {
    arena_.device().launch("trace.segment_waiting_clear", blocks_for(waiting_.size, FillKernel<std::uint32_t>::block_threads),
                           FillKernel<std::uint32_t>{waiting_.data, waiting_.size, 0u});
  }

  DeviceArena<Device>& arena_;
  const Hierarchy& h_;
  static constexpr std::uint64_t stride_words = unit_bytes / 4;  ///< Words of a pool unit.
  ServeOrder order_;
  std::uint64_t pool_units_;
  PageTable<Device> table_;
  DeviceSpan<Segment> segments_{};
  DeviceSpan<std::uint32_t> pool_{};
  DeviceSpan<std::uint32_t> waiting_{};
  std::vector<std::uint32_t> waiting_host_;
  std::map<std::uint64_t, Resident> resident_;  ///< By first unit.
  std::vector<HostToDeviceCopy> placed_;         ///< Uploads of this serve's placements.
  std::uint64_t hand_ = 0;                       ///< The unit the next segment goes to.
  std::uint64_t round_ = 0;                      ///< Serving rounds so far.
};

}  // namespace ooc
