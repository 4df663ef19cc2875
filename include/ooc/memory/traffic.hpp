/// \file
/// Counted host<->device traffic: bytes and transfers in each direction, in total and per
/// label, and a transfer-time model that turns the counts into modeled seconds. The arena
/// records every copy here, so traffic is a figure, not a guess (DESIGN.md, "Counted
/// traffic").
#pragma once

#include <cstdint>
#include <map>
#include <string>

namespace ooc {

/// Which way a copy goes over the bus.
enum class Direction {
  host_to_device,  ///< An upload (cudaMemcpyHostToDevice).
  device_to_host,  ///< A download (cudaMemcpyDeviceToHost).
};

/// Bytes and transfers in one direction.
struct TransferCounts {
  std::uint64_t bytes = 0;      ///< Bytes copied.
  std::uint64_t transfers = 0;  ///< Copies made (each pays the bus latency once).

  /// Adds another count to this one.
  TransferCounts& operator+=(const TransferCounts& other) {
    bytes += other.bytes;
    transfers += other.transfers;
    return *this;
  }
  /// Equal when both bytes and transfers agree.
  bool operator==(const TransferCounts& other) const { return bytes == other.bytes && transfers == other.transfers; }
  /// Not equal.
  bool operator!=(const TransferCounts& other) const { return !(*this == other); }
};

/// Traffic in both directions.
struct TrafficCounts {
  TransferCounts to_device;  ///< Host -> device.
  TransferCounts to_host;    ///< Device -> host.

  /// Bytes in both directions.
  std::uint64_t bytes() const { return to_device.bytes + to_host.bytes; }
  /// Transfers in both directions.
  std::uint64_t transfers() const { return to_device.transfers + to_host.transfers; }
  /// The counts of one direction.
  TransferCounts& operator[](Direction d) { return d == Direction::host_to_device ? to_device : to_host; }
  /// The counts of one direction.
  const TransferCounts& operator[](Direction d) const { return d == Direction::host_to_device ? to_device : to_host; }
  /// Adds another count to this one.
  TrafficCounts& operator+=(const TrafficCounts& other) {
    to_device += other.to_device;
    to_host += other.to_host;
    return *this;
  }
  /// The traffic since `earlier` (a snapshot of the same counter).
  TrafficCounts operator-(const TrafficCounts& earlier) const {
    TrafficCounts d;
    d.to_device = {to_device.bytes - earlier.to_device.bytes, to_device.transfers - earlier.to_device.transfers};
    d.to_host = {to_host.bytes - earlier.to_host.bytes, to_host.transfers - earlier.to_host.transfers};
    return d;
  }
  /// Equal in both directions.
  bool operator==(const TrafficCounts& other) const { return to_device == other.to_device && to_host == other.to_host; }
  /// Not equal.
  bool operator!=(const TrafficCounts& other) const { return !(*this == other); }
};

/// The traffic counter of one arena: totals and a breakdown by label. Copies are page
/// sized or larger, so one map lookup per copy is cheap beside the copy itself.
class Traffic {
 public:
  /// Records one copy of `bytes` in direction `d` under `label`.
  void record(Direction d, const char* label, std::uint64_t bytes) {
    TransferCounts one{bytes, 1};
    total_[d] += one;
    by_label_[label != nullptr ? label : ""][d] += one;
  }
  /// Totals over every label.
  const TrafficCounts& total() const { return total_; }
  /// The counts of every label.
  const std::map<std::string, TrafficCounts>& by_label() const { return by_label_; }
  /// The counts of one label (zero when it never copied).
  TrafficCounts label(const std::string& name) const {
    auto it = by_label_.find(name);
    return it == by_label_.end() ? TrafficCounts{} : it->second;
  }
  /// Forgets every count.
  void reset() {
    total_ = {};
    by_label_.clear();
  }

 private:
  TrafficCounts total_;
  std::map<std::string, TrafficCounts> by_label_;
};

/// A transfer-time model: each copy costs a fixed latency plus bytes over bandwidth. The
/// defaults model the paper's bus (§7: a GTX 670, PCIe 3.0 x16). PCIe 3.0 x16 signals
/// 16 lanes x 8 GT/s with 128b/130b coding, 15.75 GB/s raw; what cudaMemcpy reaches from
/// pinned host memory is about 12 GB/s each way (NVIDIA's bandwidthTest on Kepler-era
/// boards), and a small cudaMemcpy costs about 10 us of driver and DMA set-up. These
/// numbers give modeled figures comparable to the paper's, not measurements of this host.
struct TransferModel {
  double latency_seconds = 10e-6;               ///< Fixed cost of one copy (driver + DMA set-up), PCIe 3.0.
  double to_device_bytes_per_second = 12.0e9;   ///< Sustained host -> device bandwidth, PCIe 3.0 x16 pinned.
  double to_host_bytes_per_second = 12.0e9;     ///< Sustained device -> host bandwidth, PCIe 3.0 x16 pinned.

  /// Modeled seconds of the copies in one direction.
  double seconds(const TransferCounts& c, Direction d) const {
    const double bandwidth = d == Direction::host_to_device ? to_device_bytes_per_second : to_host_bytes_per_second;
    return double(c.transfers) * latency_seconds + double(c.bytes) / bandwidth;
  }
  /// Modeled seconds of all the copies, both directions (copies do not overlap).
  double seconds(const TrafficCounts& c) const {
    return seconds(c.to_device, Direction::host_to_device) + seconds(c.to_host, Direction::device_to_host);
  }
};

}  // namespace ooc
