/// \file
/// The page table of §4 and Figure 1: one 32-bit entry per host page, bit 31 in-core,
/// bit 30 page requested, bit 29 page modified, bits 0-28 the device page slot (the page's
/// offset from the start of the device pool, in pages). Two synchronised copies exist, on
/// the host and on the device: the table is downloaded after each launch and uploaded
/// before the next, both through the arena and counted. Beside it the host page index
/// array records, for each device slot, the host page it holds or -1.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/memory/arena.hpp"

namespace ooc {

/// Bit layout and helpers of a page table entry (§4, Figure 1).
namespace page_entry {
/// Bit 31: the page is in device memory, in the slot of bits 0-28.
inline constexpr std::uint32_t in_core_bit = 1u << 31;
/// Bit 30: a thread asked for the page during the last launch.
inline constexpr std::uint32_t requested_bit = 1u << 30;
/// Bit 29: a thread wrote the page during the last launch; it must be written back.
inline constexpr std::uint32_t modified_bit = 1u << 29;
/// Bits 0-28: the device page slot.
inline constexpr std::uint32_t slot_mask = (1u << 29) - 1;
/// Slots one table can address (2^29).
inline constexpr std::uint64_t max_slots = std::uint64_t(slot_mask) + 1;

/// True when the entry's page is in-core.
OOC_HD constexpr bool in_core(std::uint32_t e) { return (e & in_core_bit) != 0; }
/// True when the entry's page was requested.
OOC_HD constexpr bool requested(std::uint32_t e) { return (e & requested_bit) != 0; }
/// True when the entry's page was modified.
OOC_HD constexpr bool modified(std::uint32_t e) { return (e & modified_bit) != 0; }
/// The device slot of the entry (meaningful when in-core).
OOC_HD constexpr std::uint32_t slot(std::uint32_t e) { return e & slot_mask; }
/// The entry of a page resident in `slot`, neither requested nor modified.
OOC_HD constexpr std::uint32_t resident(std::uint32_t slot) { return in_core_bit | (slot & slot_mask); }
/// The entry of a page not in-core, nothing raised.
inline constexpr std::uint32_t absent = 0;
}  // namespace page_entry

/// The host and device copies of one array's page table, and the host page index array.
/// The host copy is the one the round driver edits; `upload`/`download` sync the device.
template <class Device>
class PageTable {
 public:
  /// Marks the slot of the host page index array that holds no page.
  static constexpr std::int64_t empty_slot = -1;

  /// A table of `pages` entries (all absent) for `slots` device slots; the device copy is
  /// taken from `arena`.
  PageTable(DeviceArena<Device>& arena, std::uint64_t pages, std::uint64_t slots, const char* label)
      : arena_(arena), entries_(pages, page_entry::absent), slot_pages_(slots, empty_slot) {
    OOC_ASSERT(slots <= page_entry::max_slots);
    device_ = arena_.template allocate<std::uint32_t>(pages, label);
  }
  PageTable(const PageTable&) = delete;
  PageTable& operator=(const PageTable&) = delete;
  /// Returns the device copy to the arena.
  ~PageTable() { arena_.free(device_); }

  /// Host pages (entries).
  std::uint64_t pages() const { return entries_.size(); }
  /// Device slots.
  std::uint64_t slots() const { return slot_pages_.size(); }
  /// The host copy of the entries.
  std::vector<std::uint32_t>& entries() { return entries_; }
  /// The host copy of the entries.
  const std::vector<std::uint32_t>& entries() const { return entries_; }
  /// The host page index array: the host page in each device slot, or -1.
  std::vector<std::int64_t>& slot_pages() { return slot_pages_; }
  /// The host page index array.
  const std::vector<std::int64_t>& slot_pages() const { return slot_pages_; }
  /// The device copy, for kernel views.
  DeviceSpan<std::uint32_t> device_entries() const { return device_; }

  /// Marks every page absent and every slot empty (the paper's initial clear).
  void clear() {
    for (auto& e : entries_) e = page_entry::absent;
    for (auto& p : slot_pages_) p = empty_slot;
  }
  /// Copies the host table to the device (counted under `label`).
  void upload(const char* label) { arena_.upload(device_, entries_.data(), label); }
  /// Copies the device table to the host (counted under `label`).
  void download(const char* label) { arena_.download(entries_.data(), device_, label); }

 private:
  DeviceArena<Device>& arena_;
  std::vector<std::uint32_t> entries_;
  std::vector<std::int64_t> slot_pages_;
  DeviceSpan<std::uint32_t> device_{};
};

}  // namespace ooc
