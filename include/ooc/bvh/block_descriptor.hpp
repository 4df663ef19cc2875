/// \file
/// The large block descriptor of stage 1 (§5.2.1, Figure 5, after [PL10]): over the first
/// n bits of the sorted 60-bit Morton codes, one cell per (bit level l < n, l-bit prefix)
/// that has a split, holding the split index (the first code index whose bit l is 1 inside
/// the prefix's range, i.e. where adjacent sorted codes first differ at level l) and the
/// two Morton codes around it (the paper's modification, so that the treelet emission
/// needs no code array).
///
/// Layout (level-indexed, sparse): level l owns the slots [level_first(l), level_first(l) +
/// min(2^l, N - 1)) of one cell array, and its `count` filled cells are a prefix of them,
/// sorted by split index — "the block descriptor stores the split indices sorted by split
/// level" — so a node binary-searches only its own level's list. At n = 20 that is at most
/// 2^20 - 1 cells of 24 bytes, fewer when N - 1 is smaller than a level's 2^l.
///
/// Filling, bucket by bucket: the sorted codes stay in host memory; each bucket of codes
/// that fits the arena is uploaded with the code before it (so the boundary pair is seen),
/// one scan-compaction kernel pass writes the bucket's splits (pairs whose first differing
/// bit is above level n) to a staging list in index order, and one stable compaction per
/// level moves them to the end of that level's list. Each cell receives at most one split
/// and list positions come from scans, never atomics: the descriptor is the same bits on
/// every device and for every bucket size.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "ooc/config.hpp"
#include "ooc/device/device_compact.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/device/temp_storage.hpp"
#include "ooc/memory/arena.hpp"
#include "ooc/memory/size.hpp"
#include "ooc/memory/traffic.hpp"

namespace ooc {

/// Bits of a Morton code (§5: 60-bit codes, 20 bits an axis).
inline constexpr std::uint32_t morton_code_bits = 60;

/// Options of stage 1 (the block descriptor and the root treelet).
struct BlockDescriptorConfig {
  /// n, the leading code bits stage 1 analyses (§5.2.1: 20); 0 = no stage 1 (the root is
  /// the treelet's only leaf). At most 60.
  std::uint32_t root_bits = 20;
  /// Most codes uploaded in one bucket while filling the descriptor; clamped to what the
  /// arena holds beside the descriptor (§5.2.1: "buckets that fit into available device
  /// memory"; 32M as the sort's buckets, §5.1).
  std::uint64_t bucket_codes = 32ull << 20;
};

/// One cell of the block descriptor: a split and the two codes around it (Figure 5).
struct SplitCell {
  std::uint64_t split;       ///< Index of the first code of the right side.
  std::uint64_t left_code;   ///< codes[split - 1].
  std::uint64_t right_code;  ///< codes[split].
};

/// Where one level's cells are in the cell array.
struct DescriptorLevel {
  std::uint64_t first;  ///< First slot of the level.
  std::uint64_t count;  ///< Filled cells (sorted by split index).
};

/// The level (0 = the code's top bit, bit 59) of the highest bit set in `x` (nonzero):
/// the level at which two codes whose xor is `x` first differ.
OOC_HD inline std::uint32_t morton_split_level(std::uint64_t x) {
  return count_leading_zeros64(x) - (64u - morton_code_bits);
}

/// Slots of level l for N codes: min(2^l, N - 1) (a level has at most one split per
/// prefix, and N codes have N - 1 adjacent pairs).
inline std::uint64_t descriptor_level_slots(std::uint32_t level, std::uint64_t n) {
  const std::uint64_t pairs = n > 0 ? n - 1 : 0;
  return level >= 63 ? pairs : std::min(std::uint64_t(1) << level, pairs);
}

/// Slots of every level below `root_bits` for N codes (at most 2^n - 1).
inline std::uint64_t descriptor_slots(std::uint64_t n, std::uint32_t root_bits) {
  std::uint64_t slots = 0;
  for (std::uint32_t l = 0; l < root_bits; ++l) slots += descriptor_level_slots(l, n);
  return slots;
}

/// The block descriptor in the arena, a POD view passed to kernels by value.
struct BlockDescriptorView {
  const SplitCell* cells;          ///< Every level's slots, level 0 first.
  const DescriptorLevel* levels;   ///< `root_bits` entries.
  std::uint32_t root_bits;         ///< n.

  /// The cell of level `level` whose split lies in (first, last], found by binary search
  /// over the level's sorted splits; `nullptr` when there is none (a malformed query).
  OOC_HD const SplitCell* find(std::uint32_t level, std::uint64_t first, std::uint64_t last) const {
    const DescriptorLevel range = levels[level];
    std::uint64_t lo = range.first, hi = range.first + range.count;  // first split > `first`
    while (lo < hi) {
      const std::uint64_t mid = lo + (hi - lo) / 2;
      if (cells[mid].split <= first)
        lo = mid + 1;
      else
        hi = mid;
    }
    if (lo == range.first + range.count || cells[lo].split > last) return nullptr;
    return &cells[lo];
  }
};

/// The block descriptor's allocations and figures; the memory belongs to the `ArenaScope`
/// it was filled in.
struct BlockDescriptor {
  DeviceSpan<SplitCell> cells;            ///< All levels' slots.
  DeviceSpan<DescriptorLevel> levels;     ///< Per level: first slot and filled count.
  std::vector<DescriptorLevel> host_levels;  ///< The same, on the host.
  std::uint32_t root_bits = 0;            ///< n.
  std::uint64_t cell_count = 0;           ///< Filled cells, all levels (the treelet's inner nodes).
  std::uint64_t buckets = 0;              ///< Buckets the codes were uploaded in.
  std::uint64_t bucket_codes = 0;         ///< Codes a bucket (the last may hold fewer).

  /// The view kernels take.
  BlockDescriptorView view() const { return {cells.data, levels.data, root_bits}; }
};

/// Thrown when the arena cannot hold a stage of the build (stage 1 here, the later stages
/// in their headers); the message and `needed()` give the bytes the stage needs.
class BuildArenaTooSmall : public std::runtime_error {
 public:
  /// The error for a need of `needed` bytes where `available` were free.
  BuildArenaTooSmall(const std::string& what, std::uint64_t needed, std::uint64_t available)
      : std::runtime_error(what), needed_(needed), available_(available) {}
  /// Arena bytes the stage needs.
  std::uint64_t needed() const { return needed_; }
  /// Arena bytes that were free.
  std::uint64_t available() const { return available_; }

 private:
  std::uint64_t needed_, available_;
};

/// Stage 1's name for it.
using Stage1ArenaTooSmall = BuildArenaTooSmall;

namespace detail {

/// Arena bytes of an allocation of `count` values of `T` (an empty one still takes one
/// alignment unit).
template <class Device, class T>
std::uint64_t arena_bytes(std::uint64_t count) {
  return DeviceArena<Device>::template footprint<T>(count > 0 ? count : 1);
}

/// Loads 1 for pair j of a bucket (codes[j], codes[j + 1]) when its codes first differ
/// above level `root_bits`.
struct LoadDescriptorSplit {
  const std::uint64_t* codes;
  std::uint32_t root_bits;
  OOC_HD std::uint64_t operator()(std::uint64_t j) const {
    const std::uint64_t x = codes[j] ^ codes[j + 1];
    return x != 0 && morton_split_level(x) < root_bits ? 1u : 0u;
  }
};

/// Writes a kept pair to its staging slot, in index order.
struct StoreDescriptorSplit {
  const std::uint64_t* codes;
  SplitCell* staging;
  std::uint64_t first_split;  ///< Global index of the right code of pair 0.
  OOC_HD void operator()(std::uint64_t j, std::uint64_t rank, std::uint64_t keep) const {
    if (keep != 0) staging[rank] = SplitCell{first_split + j, codes[j], codes[j + 1]};
  }
};

/// True for the cells of one level.
struct CellAtLevel {
  std::uint32_t level;
  OOC_HD bool operator()(const SplitCell& cell) const {
    return morton_split_level(cell.left_code ^ cell.right_code) == level;
  }
};

/// Arena bytes of the cells and level table of the descriptor.
template <class Device>
std::uint64_t descriptor_bytes(std::uint64_t n, std::uint32_t root_bits) {
  return arena_bytes<Device, SplitCell>(descriptor_slots(n, root_bits)) +
         arena_bytes<Device, DescriptorLevel>(root_bits);
}

/// Bytes of the one temporary buffer the bucket pass and the level compactions share.
inline std::uint64_t descriptor_temp_bytes(std::uint64_t bucket, std::uint64_t staging) {
  const std::uint64_t scan = temp_alignment_slack + temp_array_bytes<std::uint64_t>(1) +
                             tile_scan_levels_bytes<std::uint64_t>(bucket);
  return std::max<std::uint64_t>(scan, device_compact_temp_bytes(staging));
}

/// Arena bytes one bucket of `bucket` codes takes while the descriptor fills: the codes
/// with the one before, the staging list and the shared temporary buffer.
template <class Device>
std::uint64_t descriptor_bucket_bytes(std::uint64_t bucket, std::uint64_t n, std::uint32_t root_bits) {
  const std::uint64_t staging = std::min(bucket, descriptor_slots(n, root_bits));
  return arena_bytes<Device, std::uint64_t>(bucket + 1) + arena_bytes<Device, SplitCell>(staging) +
         arena_bytes<Device, unsigned char>(descriptor_temp_bytes(bucket, staging));
}

}  // namespace detail

/// Arena bytes the filled block descriptor of N codes occupies (cells and level table).
template <class Device>
std::uint64_t block_descriptor_bytes(std::uint64_t n, const BlockDescriptorConfig& config = {}) {
  return detail::descriptor_bytes<Device>(n, config.root_bits);
}

/// The least free arena bytes with which `fill_block_descriptor` of N codes succeeds
/// (the descriptor plus a bucket of one code).
template <class Device>
std::uint64_t block_descriptor_min_arena_bytes(std::uint64_t n, const BlockDescriptorConfig& config = {}) {
  return detail::descriptor_bytes<Device>(n, config.root_bits) +
         detail::descriptor_bucket_bytes<Device>(1, n, config.root_bits);
}

/// Fills the block descriptor of the N sorted 60-bit `codes` (host memory) in `scope`
/// (which keeps it alive), uploading the codes in buckets as large as the arena allows
/// beside the descriptor and `reserve_bytes` more (what the caller needs later while the
/// descriptor lives). Throws std::invalid_argument on unsorted codes or codes of more
/// than 60 bits, Stage1ArenaTooSmall (with the bytes needed) when the arena cannot hold
/// the descriptor, a bucket of one code and the reserve.
template <class Device>
BlockDescriptor fill_block_descriptor(DeviceArena<Device>& arena, ArenaScope<Device>& scope,
                                      const std::uint64_t* codes, std::uint64_t n,
                                      const BlockDescriptorConfig& config = {}, std::uint64_t reserve_bytes = 0) {
  if (config.root_bits > morton_code_bits)
    throw std::invalid_argument("ooc: block descriptor: root_bits " + std::to_string(config.root_bits) +
                                " exceeds the codes' 60 bits");
  if (config.bucket_codes == 0) throw std::invalid_argument("ooc: block descriptor: bucket_codes is 0");
  if (n > 0 && (codes[n - 1] >> morton_code_bits) != 0)
    throw std::invalid_argument("ooc: block descriptor: the last code has more than 60 bits");
  BlockDescriptor d;
  d.root_bits = config.root_bits;
  const std::uint64_t bits = d.root_bits;
  const std::uint64_t desc_bytes = detail::descriptor_bytes<Device>(n, config.root_bits);
  const std::uint64_t free = arena.free_bytes();
  const std::uint64_t need =
      desc_bytes + detail::descriptor_bucket_bytes<Device>(1, n, config.root_bits) + reserve_bytes;
  if (need > free)
    throw Stage1ArenaTooSmall("ooc: stage 1 of " + std::to_string(n) + " codes at root_bits " + std::to_string(bits) +
                                  " needs an arena of at least " + std::to_string(need) + " free bytes (" +
                                  format_bytes(need) + ": block descriptor " + std::to_string(desc_bytes) +
                                  " bytes), given " + std::to_string(free) + " bytes (" + format_bytes(free) + ")",
                              need, free);
  d.cells = scope.template allocate<SplitCell>(descriptor_slots(n, config.root_bits), "stage1.descriptor");
  d.levels = scope.template allocate<DescriptorLevel>(config.root_bits, "stage1.descriptor");
  d.host_levels.resize(config.root_bits);
  for (std::uint64_t l = 0, first = 0; l < config.root_bits; ++l) {
    d.host_levels[l] = {first, 0};
    first += descriptor_level_slots(std::uint32_t(l), n);
  }
  if (n >= 2 && config.root_bits > 0) {
    // The largest bucket that fits beside the descriptor and the reserve.
    const std::uint64_t room = free - desc_bytes - reserve_bytes;
    std::uint64_t lo = 1, hi = std::max<std::uint64_t>(1, std::min(config.bucket_codes, n - 1));
    while (lo < hi) {
      const std::uint64_t mid = lo + (hi - lo + 1) / 2;
      if (detail::descriptor_bucket_bytes<Device>(mid, n, config.root_bits) <= room)
        lo = mid;
      else
        hi = mid - 1;
    }
    d.bucket_codes = lo;
    const std::uint64_t staging_cap = std::min(lo, descriptor_slots(n, config.root_bits));
    const std::uint64_t temp_bytes = detail::descriptor_temp_bytes(lo, staging_cap);
    ArenaScope<Device> bucket_scope(arena);
    auto dev_codes = bucket_scope.template allocate<std::uint64_t>(lo + 1, "stage1.bucket_codes");
    auto staging = bucket_scope.template allocate<SplitCell>(staging_cap, "stage1.bucket_splits");
    auto temp = bucket_scope.template allocate<unsigned char>(temp_bytes, "stage1.temp");
    auto device = arena.counted_device("stage1.descriptor");
    // Pairs (i - 1, i) for i in [1, n): bucket k holds the right codes [b0, b1) and the
    // code before b0.
    for (std::uint64_t b0 = 1; b0 < n; b0 += lo) {
      const std::uint64_t b1 = std::min(n, b0 + lo), pairs = b1 - b0;
      // The first unsorted index, over the host's threads from 64K codes (the 4M shelves'
      // 32 MB of codes: 3.6-4.2 ms on one thread, 2.3-2.8 on two; a small arena's buckets
      // are too short to wake them).
      constexpr std::uint64_t parallel_check_from = std::uint64_t(1) << 16;
      std::uint64_t unsorted = b1;
#pragma omp parallel for schedule(static) reduction(min : unsorted) if (pairs >= parallel_check_from)
      for (std::int64_t i = std::int64_t(b0); i < std::int64_t(b1); ++i)
        if (codes[i] < codes[i - 1]) unsorted = std::min(unsorted, std::uint64_t(i));
      if (unsorted < b1)
        throw std::invalid_argument("ooc: block descriptor: codes are not sorted at index " + std::to_string(unsorted));
      const std::uint64_t* bucket_codes =
          arena.upload_or_map(dev_codes, 0, codes + b0 - 1, pairs + 1, "stage1.bucket_codes");
      ++d.buckets;
      // Step 1: the bucket's splits above level n, in index order, to the staging list.
      TempCarver carver(temp.data);
      std::uint64_t* total = carver.template take<std::uint64_t>(1);
      detail::tile_scan(device, pairs, detail::LoadDescriptorSplit{bucket_codes, config.root_bits},
                        detail::StoreDescriptorSplit{bucket_codes, staging.data, b0}, Plus{}, std::uint64_t(0),
                        carver.rest(), total,
                        detail::ScanLabels{"stage1.splits.reduce", "stage1.splits.scatter", "stage1.splits.single"});
      std::uint64_t kept = 0;
      device.copy_to_host(&kept, total, sizeof(kept));
      OOC_ASSERT(kept <= staging_cap);
      // Step 2: each level's splits appended to its list (stable: index order holds).
      for (std::uint32_t l = 0; l < config.root_bits && kept > 0; ++l) {
        DescriptorLevel& level = d.host_levels[l];
        if (level.count == descriptor_level_slots(l, n)) continue;  // every prefix of the level has its split
        const std::uint64_t moved =
            device_compact_if(device, staging.data, d.cells.data + level.first + level.count, kept,
                              detail::CellAtLevel{l}, temp.data, std::size_t(temp.size));
        level.count += moved;
        OOC_ASSERT(level.count <= descriptor_level_slots(l, n));
      }
    }
  }
  for (const DescriptorLevel& level : d.host_levels) d.cell_count += level.count;
  arena.upload(d.levels, d.host_levels.data(), "stage1.descriptor_levels");
  return d;
}

/// The filled descriptor brought to the host, one list of cells a level (for tests and
/// inspection).
template <class Device>
std::vector<std::vector<SplitCell>> download_block_descriptor(DeviceArena<Device>& arena, const BlockDescriptor& d) {
  std::vector<std::vector<SplitCell>> levels(d.host_levels.size());
  for (std::size_t l = 0; l < levels.size(); ++l) {
    levels[l].resize(d.host_levels[l].count);
    arena.download(levels[l].data(), d.cells, d.host_levels[l].first, d.host_levels[l].count, "stage1.inspect");
  }
  return levels;
}

}  // namespace ooc
