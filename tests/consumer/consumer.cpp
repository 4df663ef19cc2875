// Uses the installed umbrella header: launches a kernel and checks what it wrote.
#include <ooc/ooc.hpp>

#include <cstdio>
#include <vector>

struct Iota {
  static constexpr std::uint32_t block_threads = 64;
  std::uint32_t* out;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      std::uint64_t i = block.global_thread(t);
      if (i < n) out[i] = std::uint32_t(i);
    });
  }
};

int main() {
  ooc::CpuSimtDevice device;
  std::vector<std::uint32_t> out(1000, 0);
  device.launch("consumer.iota", ooc::blocks_for(out.size(), Iota::block_threads), Iota{out.data(), out.size()});
  for (std::size_t i = 0; i < out.size(); ++i)
    if (out[i] != i) return 1;
  std::printf("ooc %d consumer ok\n", ooc::version);
  return 0;
}
