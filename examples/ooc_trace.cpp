// ooc_trace: the ooc example program. At this stage it demonstrates the device policy:
// a kernel with shared storage and barriers runs on the CPU SIMT back end.
#include <ooc/ooc.hpp>

#include <CLI/CLI.hpp>

#include <cstdio>
#include <vector>

namespace {
struct Square {
  static constexpr std::uint32_t block_threads = 256;
  const float* in;
  float* out;
  std::uint64_t n;
  template <class Block>
  void operator()(Block& block, ooc::NoShared&) const {
    block.phase([&](std::uint32_t t) {
      std::uint64_t i = block.global_thread(t);
      if (i < n) out[i] = in[i] * in[i];
    });
  }
};
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ooc_trace: out-of-core HLBVH construction and path tracing"};
  int threads = 0;
  app.add_option("--threads", threads, "OpenMP threads (0 = default)")->check(CLI::NonNegativeNumber);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 2;
  }
  ooc::CpuSimtDevice device(ooc::CpuSimtOptions{threads, false, 1});
  std::vector<float> in(1 << 20), out(in.size());
  for (std::size_t i = 0; i < in.size(); ++i) in[i] = float(i % 1000);
  device.launch("demo.square", ooc::blocks_for(in.size(), Square::block_threads), Square{in.data(), out.data(), in.size()});
  std::printf("ooc_trace: %s ran %llu blocks\n", device.name().c_str(),
              (unsigned long long)device.kernel_stats().at("demo.square").blocks);
  return 0;
}
