/// \file
/// One host-to-device copy of a batch, the record a device policy's
/// `copy_to_device_batch(copies, n)` takes: the copies of a batch are independent, so a
/// back end may run them at once (the CPU back end over its workers; a CUDA one on a
/// stream, waiting once).
#pragma once

#include <cstddef>

namespace ooc {

/// `bytes` from host `host_src` to device `device_dst`.
struct HostToDeviceCopy {
  void* device_dst;      ///< Destination in device memory.
  const void* host_src;  ///< Source in host memory.
  std::size_t bytes;     ///< Bytes.
};

}  // namespace ooc
