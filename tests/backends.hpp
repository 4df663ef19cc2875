// The back ends every test runs on. A test takes its devices from here, never builds its
// own, so that one test source covers every back end and every emulation mode.
#pragma once

#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include <ooc/device.hpp>

namespace ooc_test {

/// True when the suite runs in the debug mode of the CPU SIMT back end (OOC_TEST_SHUFFLE=1).
inline bool shuffled_run() {
  const char* v = std::getenv("OOC_TEST_SHUFFLE");
  return v != nullptr && std::strcmp(v, "0") != 0;
}

/// The default device of this run: the CPU SIMT back end, shuffled in the debug run.
inline ooc::CpuSimtDevice make_device(int threads = 0, std::uint64_t seed = 0x243F6A8885A308D3ull) {
  ooc::CpuSimtOptions options;
  options.threads = threads;
  options.shuffle = shuffled_run();
  options.seed = seed;
  return ooc::CpuSimtDevice(options);
}

/// The default device of this run with a fixed cache of `cache_bytes` (what the radix
/// sort's choice of path depends on), for tests that check which path a sort takes: the
/// machine's own cache (16 MiB on one VM, 32 MiB on another) must not decide them.
inline ooc::CpuSimtDevice make_device_with_cache(std::size_t cache_bytes) {
  ooc::CpuSimtOptions options;
  options.shuffle = shuffled_run();
  options.cache_bytes = cache_bytes;
  return ooc::CpuSimtDevice(options);
}

/// Devices whose results must be bit-identical: 1 and 2 worker threads, in order and
/// shuffled (two seeds), and one whose kernels never read or write host memory (inputs
/// and results through device buffers, uploads and downloads, as on a discrete GPU).
inline std::vector<ooc::CpuSimtOptions> equivalent_device_options() {
  std::vector<ooc::CpuSimtOptions> all;
  for (int threads : {1, 2}) {
    for (int mode = 0; mode < 3; ++mode) {
      ooc::CpuSimtOptions o;
      o.threads = threads;
      o.shuffle = mode > 0;
      o.seed = 0x1234u + std::uint64_t(mode) * 977u;
      all.push_back(o);
    }
  }
  ooc::CpuSimtOptions buffers;
  buffers.threads = 2;
  buffers.host_access = false;
  all.push_back(buffers);
  return all;
}

}  // namespace ooc_test
