// ooc_trace: the ooc example program. At this stage its built-in default is a paging
// demo (§4): a gather out[i] = src[idx[i]] over an array larger than the device arena,
// run in rounds by the round driver, checked against a serial loop, with the rounds and
// the traffic printed.
#include <ooc/ooc.hpp>

#include <CLI/CLI.hpp>

#include <cstdint>
#include <cstdio>
#include <exception>
#include <random>
#include <string>
#include <vector>

namespace {
/// out[i] = src[idx[i]] over paged arrays; restartable (reads first, one write, flag last).
struct PagedGather {
  static constexpr std::uint32_t block_threads = 256;
  ooc::PagedView<std::uint32_t> idx, src, out;
  std::uint32_t* status;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      const std::uint64_t i = block.global_thread(t);
      if (i >= n || status[i] == 0) return;
      const std::uint32_t me = std::uint32_t(i);
      std::uint32_t j, v;
      if (!idx.read(block, i, me, j) || !src.read(block, j, me, v) || !out.write(block, i, me, v)) return;
      status[i] = 0;
    });
  }
};
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ooc_trace: out-of-core HLBVH construction and path tracing"};
  int threads = 0;
  std::string arena_text = "4MiB", eviction = "lru";
  std::uint64_t elements = 1u << 22, gathers = 1u << 18;
  std::uint32_t page = ooc::default_page_elements;
  app.add_option("--threads", threads, "OpenMP threads (0 = default)")->check(CLI::NonNegativeNumber);
  app.add_option("--arena", arena_text, "device arena capacity, e.g. 64MiB, 1.5GiB, 4096")->capture_default_str();
  app.add_option("--page", page, "elements per page, a power of two (§7: 16K)")->capture_default_str();
  app.add_option("--elements", elements, "elements of the paged source array")->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_option("--gathers", gathers, "gathers (threads) of the demo")->capture_default_str()
      ->check(CLI::Range(std::uint64_t(1), std::uint64_t(0xFFFFFFFEu)));
  app.add_option("--eviction", eviction,
                 "eviction policy: lru keeps pages resident across rounds; paper reuses the previous "
                 "round's slots (§4), which thrashes on random gathers")
      ->check(CLI::IsMember({"paper", "lru"}))
      ->capture_default_str();
  std::uint64_t arena_bytes = 0;
  try {
    app.parse(argc, argv);
    arena_bytes = ooc::parse_size(arena_text);
    if (page == 0 || (page & (page - 1)) != 0)
      throw CLI::ValidationError("--page", std::to_string(page) + " is not a power of two");
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 2;
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "ooc_trace: --arena: %s\n", e.what());
    return 2;
  }

  try {
    using Device = ooc::CpuSimtDevice;
    using PA = ooc::PagedArray<std::uint32_t, Device>;
    Device device(ooc::CpuSimtOptions{threads, false, 1});
    // Host data: the caller's storage; the device sees it only through the arena.
    std::vector<std::uint32_t> src(elements), idx(gathers), out(gathers, 0);
    std::mt19937_64 rng(1);
    for (std::uint64_t i = 0; i < elements; ++i) src[i] = std::uint32_t(i * 2654435761u);
    for (auto& j : idx) j = std::uint32_t(rng() % elements);

    // Mapping multiple arrays (§4): the status flags first, the rest split 2:1:1.
    ooc::DeviceArena<Device> arena(device, arena_bytes);
    const std::uint64_t driver_bytes = ooc::RoundDriver<Device>::arena_bytes(gathers);
    if (driver_bytes >= arena_bytes)
      throw std::runtime_error("the arena (" + ooc::format_bytes(arena_bytes) + ") cannot even hold the " +
                               ooc::format_bytes(driver_bytes) + " of status flags of " + std::to_string(gathers) +
                               " threads");
    auto share = ooc::split_budget(arena_bytes - driver_bytes, {2.0, 1.0, 1.0});
    PA a_src(arena, src.data(), elements, PA::slots_for_budget(share[0], elements, page), page, "src");
    PA a_idx(arena, idx.data(), gathers, PA::slots_for_budget(share[1], gathers, page), page, "idx");
    PA a_out(arena, out.data(), gathers, PA::slots_for_budget(share[2], gathers, page), page, "out");
    ooc::PagingConfig config;
    config.eviction = eviction == "lru" ? ooc::EvictionPolicy::lru : ooc::EvictionPolicy::paper;
    ooc::RoundDriver<Device> driver(arena, config);
    auto stats = driver.run(
        "demo.gather", gathers,
        [&](const ooc::PagingRound& round) {
          device.launch(round.label, ooc::blocks_for(gathers, PagedGather::block_threads),
                        PagedGather{a_idx.view(), a_src.view(), a_out.view(), round.status.data, gathers});
        },
        a_src, a_idx, a_out);

    std::uint64_t wrong = 0;
    for (std::uint64_t i = 0; i < gathers; ++i) wrong += out[i] != src[idx[i]];
    std::printf("ooc_trace: paging demo on %s\n", device.name().c_str());
    std::printf("  arena %s (peak %s); pages of %u elements; slots src %llu/%llu, idx %llu/%llu, out %llu/%llu\n",
                ooc::format_bytes(arena.capacity()).c_str(), ooc::format_bytes(arena.peak()).c_str(), page,
                (unsigned long long)a_src.slots(), (unsigned long long)a_src.pages(),
                (unsigned long long)a_idx.slots(), (unsigned long long)a_idx.pages(),
                (unsigned long long)a_out.slots(), (unsigned long long)a_out.pages());
    std::printf("  %llu gathers from %llu elements (%s): %llu rounds (%llu focus), %llu pages up, %llu written back\n",
                (unsigned long long)gathers, (unsigned long long)elements,
                ooc::format_bytes(elements * sizeof(std::uint32_t)).c_str(), (unsigned long long)stats.rounds,
                (unsigned long long)stats.focus_rounds, (unsigned long long)stats.pages_uploaded,
                (unsigned long long)stats.pages_written_back);
    std::printf("  traffic: up %s in %llu copies, down %s in %llu copies; modeled PCIe 3.0 x16 time %.3f ms\n",
                ooc::format_bytes(stats.traffic.to_device.bytes).c_str(),
                (unsigned long long)stats.traffic.to_device.transfers,
                ooc::format_bytes(stats.traffic.to_host.bytes).c_str(),
                (unsigned long long)stats.traffic.to_host.transfers, ooc::TransferModel{}.seconds(stats.traffic) * 1e3);
    std::printf("  result: %s\n", wrong == 0 ? "matches the serial gather" : "MISMATCH");
    return wrong == 0 ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 1;
  }
}
