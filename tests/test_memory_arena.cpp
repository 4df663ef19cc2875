// The bounded device arena (ooc/memory/arena.hpp), the page table's bit layout and
// host/device sync (ooc/memory/page_table.hpp), and the large-page blocks under the device
// memory and the host arrays (ooc/device/large_pages.hpp, ooc/memory/host_allocator.hpp).
#include <doctest/doctest.h>

#include "backends.hpp"

#include <ooc/memory/arena.hpp>
#include <ooc/memory/host_allocator.hpp>
#include <ooc/memory/page_table.hpp>
#include <ooc/memory/paged_array.hpp>

#include <algorithm>
#include <cstdint>
#include <random>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <omp.h>
#if defined(__linux__)
#include <sys/mman.h>
#endif

TEST_CASE("page table entries have the bit layout of Figure 1") {
  namespace pe = ooc::page_entry;
  static_assert(pe::in_core_bit == 0x80000000u);
  static_assert(pe::requested_bit == 0x40000000u);
  static_assert(pe::modified_bit == 0x20000000u);
  static_assert(pe::slot_mask == 0x1FFFFFFFu);
  static_assert(pe::max_slots == (1ull << 29));
  static_assert(pe::resident(5) == 0x80000005u);
  static_assert(pe::in_core(pe::resident(0)) && !pe::requested(pe::resident(0)) && !pe::modified(pe::resident(0)));
  static_assert(!pe::in_core(pe::absent));
  for (std::uint32_t slot : {0u, 1u, 12345u, pe::slot_mask}) {
    const std::uint32_t e = pe::resident(slot) | pe::requested_bit | pe::modified_bit;
    CHECK(e == (0xE0000000u | slot));
    CHECK(pe::slot(e) == slot);
    CHECK(pe::in_core(e));
    CHECK(pe::requested(e));
    CHECK(pe::modified(e));
    CHECK(!pe::in_core(pe::requested_bit | slot));
    CHECK(!pe::modified(pe::requested_bit | pe::in_core_bit | slot));
  }
}

TEST_CASE("device spans and paged views are plain data, passed to kernels by value") {
  static_assert(std::is_trivial_v<ooc::DeviceSpan<float>> && std::is_standard_layout_v<ooc::DeviceSpan<float>>);
  static_assert(std::is_trivial_v<ooc::PagedView<float>> && std::is_standard_layout_v<ooc::PagedView<float>>);
  ooc::DeviceSpan<int> empty{};
  CHECK(empty.data == nullptr);
  CHECK(empty.empty());
  int storage[8] = {};
  ooc::DeviceSpan<int> s{storage, 8};
  CHECK(s.bytes() == 32);
  CHECK(s.subspan(2, 3).data == storage + 2);
  CHECK(s.subspan(2, 3).size == 3);
}

TEST_CASE("arena: overflow errors say requested, free and capacity bytes") {
  auto device = ooc_test::make_device(1);
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 4096);
  auto a = arena.allocate<std::uint32_t>(256, "a");  // 1024 bytes
  CHECK(arena.used() == 1024);
  try {
    arena.allocate<std::uint8_t>(3500, "too_big");
    FAIL("no overflow");
  } catch (const ooc::ArenaOverflow& e) {
    const std::string m = e.what();
    CHECK(m.find("'too_big'") != std::string::npos);
    CHECK(m.find("requested 3500 bytes") != std::string::npos);
    CHECK(m.find("free 3072 bytes") != std::string::npos);
    CHECK(m.find("capacity 4096 bytes") != std::string::npos);
    CHECK(e.requested() == 3500);
    CHECK(e.free_bytes() == 3072);
    CHECK(e.capacity() == 4096);
  }
  // Sizes that would overflow the rounding fail cleanly too.
  CHECK_THROWS_AS(arena.allocate_bytes(~std::uint64_t(0)), ooc::ArenaOverflow);
  CHECK_THROWS_AS(arena.allocate<std::uint64_t>(~std::uint64_t(0) / 4), ooc::ArenaOverflow);
  arena.free(a);
  CHECK(arena.used() == 0);
  CHECK(arena.peak() == 1024);
  auto all = arena.allocate<std::uint8_t>(4096, "all");
  CHECK(arena.free_bytes() == 0);
  CHECK_THROWS_AS(arena.allocate<std::uint8_t>(1), ooc::ArenaOverflow);
  arena.free(all);
  ooc::DeviceArena<ooc::CpuSimtDevice> empty(device, 0);
  CHECK_THROWS_AS(empty.allocate<std::uint8_t>(1), ooc::ArenaOverflow);
}

TEST_CASE("large pages: blocks from 2 MiB up are 2 MiB-aligned, smaller ones 256-byte aligned; all hold their bytes") {
  for (std::size_t bytes : {std::size_t(1), std::size_t(4095), ooc::large_page_bytes - 1, ooc::large_page_bytes,
                            ooc::large_page_bytes + 1, 3 * ooc::large_page_bytes + 12345}) {
    CAPTURE(bytes);
    auto* p = static_cast<unsigned char*>(ooc::allocate_large_pages(bytes));
    const std::uintptr_t at = reinterpret_cast<std::uintptr_t>(p);
    CHECK(at % (bytes >= ooc::large_page_bytes ? ooc::large_page_bytes : ooc::small_block_alignment) == 0);
    CHECK(ooc::large_pages_footprint(bytes) >= bytes);
    CHECK(ooc::large_pages_footprint(bytes) % (bytes >= ooc::large_page_bytes ? ooc::large_page_bytes : 1) == 0);
    for (std::size_t i = 0; i < bytes; ++i) p[i] = static_cast<unsigned char>(i * 131 + 7);
    bool intact = true;
    for (std::size_t i = 0; i < bytes; ++i) intact = intact && p[i] == static_cast<unsigned char>(i * 131 + 7);
    CHECK(intact);
    ooc::free_large_pages(p, bytes);
  }
  // The device's memory: an arena of 2 MiB and more starts on a 2 MiB boundary.
  auto device = ooc_test::make_device(1);
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 5 * ooc::large_page_bytes / 2);
  const auto span = arena.allocate<std::uint8_t>(1);
  CHECK(reinterpret_cast<std::uintptr_t>(span.data) % ooc::large_page_bytes == 0);
  arena.free(span);
}

TEST_CASE("host vectors keep their elements through growth across the large-page size") {
  ooc::HostVector<std::uint32_t> v;
  std::vector<std::uint32_t> oracle;
  for (std::uint32_t i = 0; i < (3u << 20); ++i) {  // 12 MiB: small blocks, then large ones
    v.push_back(i * 2654435761u);
    oracle.push_back(i * 2654435761u);
  }
  CHECK(std::equal(v.begin(), v.end(), oracle.begin(), oracle.end()));
  CHECK(reinterpret_cast<std::uintptr_t>(v.data()) % ooc::large_page_bytes == 0);
  ooc::HostVector<std::uint32_t> copy = v;
  v.clear();
  v.shrink_to_fit();
  CHECK(std::equal(copy.begin(), copy.end(), oracle.begin(), oracle.end()));
}

#if defined(__linux__)
TEST_CASE("touch_host_pages maps every page of a fresh block's range and no other, from an unaligned start") {
  // mincore reports which pages of a mapping are resident: none of a fresh block, every
  // page of the touched range after (and no page past the range of a 4 KiB-page block).
  // With 1 and 2 OpenMP threads (the parallel path itself is not observed here).
  const std::size_t page = 4096;
  auto resident = [&](const unsigned char* block, std::size_t pages) {
    std::vector<unsigned char> in(pages);
    REQUIRE(::mincore(const_cast<unsigned char*>(block), pages * page, in.data()) == 0);
    std::vector<bool> out(pages);
    for (std::size_t i = 0; i < pages; ++i) out[i] = (in[i] & 1) != 0;
    return out;
  };
  struct Threads {  // the OpenMP default back however the test ends
    int saved = omp_get_max_threads();
    ~Threads() { omp_set_num_threads(saved); }
  } restore;
  for (int threads : {1, 2}) {
    CAPTURE(threads);
    const std::size_t pages = 3 * ooc::large_page_bytes / page;  // 6 MiB: the parallel path
    auto* block = static_cast<unsigned char*>(ooc::allocate_large_pages(pages * page));
    struct Unmap {
      unsigned char* block;
      std::size_t bytes;
      ~Unmap() { ooc::free_large_pages(block, bytes); }
    } unmap{block, pages * page};
    ::madvise(block, pages * page, MADV_NOHUGEPAGE);  // one fault a 4 KiB page, so a page's state is its own
    CHECK(resident(block, pages) == std::vector<bool>(pages, false));
    // From 100 bytes into page 1 to 100 bytes into the second-to-last page.
    const std::size_t from = page + 100, bytes = (pages - 3) * page;
    omp_set_num_threads(threads);
    ooc::touch_host_pages(block + from, bytes);
    const std::vector<bool> after = resident(block, pages);
    for (std::size_t i = 0; i < pages; ++i) {
      CAPTURE(i);
      CHECK(after[i] == (i >= 1 && i <= pages - 2));
    }
  }
}
#endif

TEST_CASE("arena: random allocations never overlap nor exceed the capacity; frees coalesce") {
  auto device = ooc_test::make_device(1);
  const std::uint64_t capacity = 64 * 1024;
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, capacity);
  std::mt19937_64 rng(7);
  std::vector<ooc::DeviceSpan<std::uint8_t>> live;
  std::uint64_t oracle_used = 0, oracle_peak = 0;
  const auto* base = arena.allocate<std::uint8_t>(1).data;  // the arena's start
  arena.free_bytes(const_cast<std::uint8_t*>(base));
  for (int step = 0; step < 3000; ++step) {
    if (!live.empty() && rng() % 2 == 0) {
      const std::size_t k = rng() % live.size();
      oracle_used -= (live[k].size + 255) / 256 * 256;
      arena.free(live[k]);
      live.erase(live.begin() + std::ptrdiff_t(k));
    } else {
      const std::uint64_t bytes = 1 + rng() % 6000;
      try {
        live.push_back(arena.allocate<std::uint8_t>(bytes));
        oracle_used += (bytes + 255) / 256 * 256;
        oracle_peak = std::max(oracle_peak, oracle_used);
      } catch (const ooc::ArenaOverflow& e) {
        CHECK(e.requested() == bytes);
        CHECK(arena.largest_free_block() < (bytes + 255) / 256 * 256);  // first fit found nothing
      }
    }
    REQUIRE(arena.used() == oracle_used);
    REQUIRE(arena.used() <= capacity);
    // Intervals are inside the capacity, aligned and disjoint.
    std::vector<std::pair<std::uint64_t, std::uint64_t>> spans;
    for (auto s : live) spans.push_back({std::uint64_t(s.data - base), s.size});
    std::sort(spans.begin(), spans.end());
    for (std::size_t i = 0; i < spans.size(); ++i) {
      REQUIRE(spans[i].first % 256 == 0);
      REQUIRE(spans[i].first + spans[i].second <= capacity);
      if (i > 0) REQUIRE(spans[i - 1].first + spans[i - 1].second <= spans[i].first);
    }
  }
  CHECK(arena.peak() == oracle_peak);
  for (auto s : live) arena.free(s);
  CHECK(arena.used() == 0);
  CHECK(arena.largest_free_block() == capacity);  // every free coalesced
  CHECK(arena.allocations() == 0);
}

TEST_CASE("arena: uploads and downloads copy and count every byte and transfer") {
  auto device = ooc_test::make_device(1);
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 1 << 16);
  std::vector<std::uint64_t> host(1000), back(1000, 0);
  for (std::size_t i = 0; i < host.size(); ++i) host[i] = i * 0x9E3779B97F4A7C15ull;
  auto span = arena.allocate<std::uint64_t>(1000, "data");
  arena.upload(span, host.data(), "up");
  arena.download(back.data() + 10, span, 10, 90, "down");
  arena.download(back.data(), span, 0, 10, "down");
  arena.upload(span, 0, host.data(), 0, "up");  // empty copies are not transfers
  CHECK(std::equal(back.begin(), back.begin() + 100, host.begin()));
  CHECK(arena.traffic().total().to_device.bytes == 8000);
  CHECK(arena.traffic().total().to_device.transfers == 1);
  CHECK(arena.traffic().total().to_host.bytes == 800);
  CHECK(arena.traffic().total().to_host.transfers == 2);
  CHECK(arena.traffic().label("down").to_host.bytes == 800);
  arena.free(span);
}

TEST_CASE("arena: a batch of uploads copies every region and counts each as a transfer, on 1 and 2 workers") {
  for (int threads : {1, 2}) {
    CAPTURE(threads);
    auto device = ooc_test::make_device(threads);
    ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 1 << 20);
    std::vector<std::uint32_t> host(20000);
    for (std::size_t i = 0; i < host.size(); ++i) host[i] = std::uint32_t(i * 2654435761u);
    auto span = arena.allocate<std::uint32_t>(host.size(), "data");
    // Regions of unequal sizes, to scattered places, one empty (no transfer).
    std::vector<ooc::HostToDeviceCopy> copies;
    std::uint64_t at = 0, bytes = 0, transfers = 0;
    for (std::uint64_t n : {7000u, 1u, 0u, 5000u, 333u, 7666u}) {
      copies.push_back(ooc::HostToDeviceCopy{span.data + (host.size() - at - n), host.data() + at, 4 * n});
      at += n;
      bytes += 4 * n;
      transfers += n > 0 ? 1 : 0;
    }
    arena.upload_batch(copies.data(), copies.size(), "batch");
    std::vector<std::uint32_t> back(host.size());
    arena.download(back.data(), span, "down");
    bool same = true;
    at = 0;
    for (const ooc::HostToDeviceCopy& c : copies) {
      const std::uint64_t n = c.bytes / 4;
      same = same && std::equal(host.begin() + at, host.begin() + at + n, back.begin() + (host.size() - at - n));
      at += n;
    }
    CHECK(same);
    CHECK(arena.traffic().label("batch").to_device.bytes == bytes);
    CHECK(arena.traffic().label("batch").to_device.transfers == transfers);
    CHECK(device.copy_counts().to_device_bytes == bytes);
    CHECK(device.copy_counts().to_device_transfers == transfers);
    arena.free(span);
  }
}

TEST_CASE("arena: host memory the kernels read or write in place counts as the copy it replaces") {
  for (const bool host_access : {true, false}) {
    CAPTURE(host_access);
    ooc::CpuSimtOptions options = ooc_test::make_device().options();
    options.host_access = host_access;
    ooc::CpuSimtDevice device(options);
    ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 1 << 20);
    std::vector<std::uint32_t> host(1000);
    for (std::size_t i = 0; i < host.size(); ++i) host[i] = std::uint32_t(i * 2654435761u);
    auto buffer = arena.allocate<std::uint32_t>(host.size() + 10, "buffer");
    // Mapped, the kernels read the host array itself; else the buffer from the offset,
    // holding the array.
    const std::uint32_t* read = arena.upload_or_map(buffer, 10, host.data(), host.size(), "in");
    CHECK(read == (host_access ? host.data() : buffer.data + 10));
    CHECK(std::equal(host.begin(), host.end(), read));
    const ooc::DeviceSpan<std::uint32_t> both = arena.host_in_place(host.data(), host.size(), "both");
    const ooc::DeviceSpan<std::uint32_t> out = arena.host_output(host.data(), 7, "out");
    CHECK(both.data == (host_access ? host.data() : nullptr));
    CHECK(out.data == (host_access ? host.data() : nullptr));
    // Counted by the arena as by the device, only where mapped (else the caller copies).
    const std::uint64_t mapped = host_access ? 1 : 0;
    CHECK(arena.traffic().label("in").to_device.bytes == 4000);
    CHECK(arena.traffic().label("both").to_device.bytes == 4000 * mapped);
    CHECK(arena.traffic().label("both").to_host.bytes == 4000 * mapped);
    CHECK(arena.traffic().label("out").to_host.bytes == 28 * mapped);
    const ooc::TrafficCounts total = arena.traffic().total();
    CHECK(device.copy_counts().to_device_bytes == total.to_device.bytes);
    CHECK(device.copy_counts().to_device_transfers == total.to_device.transfers);
    CHECK(device.copy_counts().to_host_bytes == total.to_host.bytes);
    CHECK(device.copy_counts().to_host_transfers == total.to_host.transfers);
    CHECK(total.to_device.transfers == 1 + mapped);
    arena.free(buffer);
  }
}

TEST_CASE("page table: host and device copies sync through the arena, counted") {
  auto device = ooc_test::make_device(1);
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, 1 << 16);
  ooc::PageTable<ooc::CpuSimtDevice> table(arena, 100, 7, "t");
  CHECK(table.pages() == 100);
  CHECK(table.slots() == 7);
  for (auto p : table.slot_pages()) CHECK(p == -1);
  for (std::uint32_t i = 0; i < 100; ++i) table.entries()[i] = i % 3 == 0 ? ooc::page_entry::resident(i % 7) : 0;
  table.upload("t.up");
  auto expected = table.entries();
  table.clear();
  CHECK(table.entries()[0] == ooc::page_entry::absent);
  table.download("t.down");
  CHECK(table.entries() == expected);
  CHECK(arena.traffic().total().to_device.bytes == 400);
  CHECK(arena.traffic().total().to_host.bytes == 400);
  CHECK(arena.used() == 512);  // 400 bytes rounded to the alignment
}
