/// \file
/// Device-wide exclusive scan of any length, by reduce-then-scan over tiles (Merrill and
/// Grimshaw, "Parallel Scan for Stream Architectures", 2009): one kernel reduces every
/// tile to its sum, the tile sums are scanned (the same algorithm, recursively, inside the
/// caller's temporary buffer), and a second kernel scans every tile again starting from
/// its tile's prefix. Thread order is fixed inside a tile
/// (each thread owns a contiguous run of items, then a `block_exclusive_scan` over
/// threads), so the association and the result are the same on every back end.
///
/// `detail::tile_scan` is the engine shared with the segmented scan and the compaction:
/// it scans values produced by a `Load` functor (`T operator()(std::uint64_t i)`) and
/// hands each exclusive prefix to a `Store` functor (`void operator()(i, prefix, value)`).
#pragma once

#include <cstddef>
#include <cstdint>

#include "ooc/config.hpp"
#include "ooc/device/block_reduce.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/device/temp_storage.hpp"

namespace ooc {

namespace detail {

/// Threads of a scan block.
inline constexpr std::uint32_t scan_block_threads = 128;
/// Items each scan thread owns (a contiguous run, so the CPU back end streams memory).
inline constexpr std::uint32_t scan_items_per_thread = 32;
/// Items of one scan tile (one block).
inline constexpr std::uint64_t scan_tile_items = std::uint64_t(scan_block_threads) * scan_items_per_thread;

/// Launch labels of one tile-scan user ("scan.reduce", ...).
struct ScanLabels {
  const char* reduce;     ///< The tile-sum kernel.
  const char* downsweep;  ///< The tile-scan kernel seeded with the tile prefixes.
  const char* single;     ///< The one-tile scan (n fits one tile, also the top of the recursion).
};

/// Loads `data[i]`.
template <class T>
struct LoadArray {
  const T* data;
  OOC_HD T operator()(std::uint64_t i) const { return data[i]; }
};

/// Stores the exclusive prefix: `data[i] = prefix`.
template <class T>
struct StoreExclusive {
  T* data;
  OOC_HD void operator()(std::uint64_t i, const T& prefix, const T&) const { data[i] = prefix; }
};

/// Reduces every tile of `n` loaded values to one value in `tile_sums[block]`; tiles of
/// `Threads` threads of `Items` items each.
template <class T, class Op, class Load, std::uint32_t Threads = scan_block_threads,
          std::uint32_t Items = scan_items_per_thread>
struct TileReduceKernel {
  static constexpr std::uint32_t block_threads = Threads;
  static constexpr std::uint64_t tile_items = std::uint64_t(Threads) * Items;
  struct Shared {
    BlockReduceStorage<T, Threads> reduce;
  };
  Load load;
  Op op;
  T identity;
  std::uint64_t n;
  T* tile_sums;

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t base = std::uint64_t(block.index()) * tile_items;
    block.phase([&](std::uint32_t t) {
      const std::uint64_t begin = base + std::uint64_t(t) * Items;
      const std::uint64_t end = begin + Items < n ? begin + Items : n;
      T acc = identity;
      for (std::uint64_t i = begin; i < end; ++i) acc = op(acc, load(i));
      shared.reduce.items[t] = acc;
    });
    const T sum = block_reduce(block, shared.reduce, op);
    block.phase([&](std::uint32_t t) {
      if (t == 0) tile_sums[block.index()] = sum;
    });
  }
};

/// Scans every tile of `n` loaded values, seeded with `tile_prefix[block]` (or the
/// identity when null), and hands each item's exclusive prefix to `store`. With
/// `total_out` set (one tile only), also writes the total of everything.
template <class T, class Op, class Load, class Store, std::uint32_t Threads = scan_block_threads,
          std::uint32_t Items = scan_items_per_thread>
struct TileScanKernel {
  static constexpr std::uint32_t block_threads = Threads;
  static constexpr std::uint64_t tile_items = std::uint64_t(Threads) * Items;
  struct Shared {
    BlockScanStorage<T, Threads> scan;
  };
  Load load;
  Store store;
  Op op;
  T identity;
  std::uint64_t n;
  const T* tile_prefix;
  T* total_out;

  template <class Block>
  OOC_HD void operator()(Block& block, Shared& shared) const {
    const std::uint64_t base = std::uint64_t(block.index()) * tile_items;
    // Step 1: each thread reduces its own run.
    block.phase([&](std::uint32_t t) {
      const std::uint64_t begin = base + std::uint64_t(t) * Items;
      const std::uint64_t end = begin + Items < n ? begin + Items : n;
      T acc = identity;
      for (std::uint64_t i = begin; i < end; ++i) acc = op(acc, load(i));
      shared.scan.items[t] = acc;
    });
    // Step 2: scan the run totals across the block.
    const T block_total = block_exclusive_scan(block, shared.scan, op, identity);
    const T prefix = tile_prefix != nullptr ? tile_prefix[block.index()] : identity;
    // Step 3: each thread rescans its run from its prefix (it reads item i before it
    // stores item i, so the scan may run in place).
    block.phase([&](std::uint32_t t) {
      const std::uint64_t begin = base + std::uint64_t(t) * Items;
      const std::uint64_t end = begin + Items < n ? begin + Items : n;
      T running = op(prefix, shared.scan.items[t]);
      for (std::uint64_t i = begin; i < end; ++i) {
        const T x = load(i);
        store(i, running, x);
        running = op(running, x);
      }
      if (t == 0 && total_out != nullptr) *total_out = op(prefix, block_total);
    });
  }
};

/// Temporary bytes of the tile sums of every recursion level of `tile_scan` over `n`
/// (tiles of `tile_items` items).
template <class T>
constexpr std::size_t tile_scan_levels_bytes(std::uint64_t n, std::uint64_t tile_items = scan_tile_items) {
  std::size_t bytes = 0;
  for (std::uint64_t tiles = blocks_for(n, tile_items); tiles > 1; tiles = blocks_for(tiles, tile_items))
    bytes += temp_array_bytes<T>(tiles);
  return bytes;
}

/// Scans `n` values from `load` with `op`/`identity`, handing exclusive prefixes to
/// `store`; writes the total to device memory at `total_out` when it is not null. `temp`
/// is aligned and holds `tile_scan_levels_bytes<T>(n, Threads * Items)`. The tile shape
/// is a parameter only so that tests reach deep recursion with few items.
template <std::uint32_t Threads = scan_block_threads, std::uint32_t Items = scan_items_per_thread, class Device,
          class T, class Op, class Load, class Store>
void tile_scan(Device& device, std::uint64_t n, Load load, Store store, Op op, T identity, void* temp, T* total_out,
               const ScanLabels& labels) {
  if (n == 0) return;
  const std::uint64_t tiles = blocks_for(n, std::uint64_t(Threads) * Items);
  if (tiles == 1) {
    device.launch(labels.single, 1,
                  TileScanKernel<T, Op, Load, Store, Threads, Items>{load, store, op, identity, n, nullptr, total_out});
    return;
  }
  TempCarver carver(temp);
  T* sums = carver.template take<T>(tiles);
  device.launch(labels.reduce, tiles, TileReduceKernel<T, Op, Load, Threads, Items>{load, op, identity, n, sums});
  tile_scan<Threads, Items>(device, tiles, LoadArray<T>{sums}, StoreExclusive<T>{sums}, op, identity, carver.rest(),
                            total_out, labels);
  device.launch(labels.downsweep, tiles,
                TileScanKernel<T, Op, Load, Store, Threads, Items>{load, store, op, identity, n, sums, nullptr});
}

}  // namespace detail

/// Temporary bytes `device_exclusive_scan` needs for `n` values of `T`.
template <class T>
constexpr std::size_t device_scan_temp_bytes(std::uint64_t n) {
  return temp_alignment_slack + temp_array_bytes<T>(1) + detail::tile_scan_levels_bytes<T>(n);
}

/// Exclusive scan of `in[0..n)` into `out[0..n)` (device memory; `out` may be `in`) with
/// the associative `op` and its `identity`; returns the total of all `n` values (the
/// identity when n = 0), read back through `device.copy_to_host`. `temp` holds at least
/// `device_scan_temp_bytes<T>(n)` bytes of device memory, else std::invalid_argument.
template <class Device, class T, class Op>
T device_exclusive_scan(Device& device, const T* in, T* out, std::uint64_t n, Op op, T identity, void* temp,
                        std::size_t temp_bytes) {
  require_temp_bytes("device_exclusive_scan", device_scan_temp_bytes<T>(n), temp, temp_bytes);
  if (n == 0) return identity;
  TempCarver carver(temp);
  T* total = carver.template take<T>(1);
  detail::tile_scan(device, n, detail::LoadArray<T>{in}, detail::StoreExclusive<T>{out}, op, identity, carver.rest(),
                    total, detail::ScanLabels{"scan.reduce", "scan.downsweep", "scan.single"});
  T result = identity;
  device.copy_to_host(&result, total, sizeof(T));
  return result;
}

/// Exclusive sum of `in[0..n)` into `out` (see `device_exclusive_scan`); returns the total.
template <class Device, class T>
T device_exclusive_sum(Device& device, const T* in, T* out, std::uint64_t n, void* temp, std::size_t temp_bytes) {
  return device_exclusive_scan(device, in, out, n, Plus{}, T(0), temp, temp_bytes);
}

}  // namespace ooc
