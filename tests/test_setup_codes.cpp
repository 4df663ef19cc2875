// The setup stage as the build runs it — codes alone, the scene resident. On the centroid
// grid it keeps each centroid on the device in pass 1 when the arena has room and
// quantizes those in pass 2; on the scene's bounds (the default) it has no pass 1. Its
// codes and bounds equal, bit for bit, those of the full setup (boxes and centroids from
// the corners) on the same grid, for every device option, and with the centroids kept
// its traffic equals the run without the room for them (which reads the corners again).
#include <doctest/doctest.h>

#include <cstdint>
#include <cstring>
#include <vector>

#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>

#include "backends.hpp"

namespace {

struct CodesRun {
  ooc::SetupResult result;
  std::vector<std::uint64_t> codes;
  ooc::TrafficCounts traffic;
  std::uint64_t code_launches = 0;    // launches of the pass that quantizes kept centroids
  std::uint64_t bounds_launches = 0;  // launches of pass 1
};

CodesRun run_codes(ooc::CpuSimtDevice& device, const ooc::Scene& scene, std::uint64_t arena_bytes,
                   ooc::MortonGrid grid) {
  device.reset_kernel_stats();
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, arena_bytes);
  CodesRun run;
  run.codes.assign(scene.triangle_count(), ~std::uint64_t(0));
  ooc::SetupConfig config;
  config.boxes = false;
  config.centroids = false;
  config.geometry = ooc::SetupGeometryMode::resident;  // a soup would stream under automatic
  config.grid = grid;
  run.result = ooc::compute_scene_setup(arena, scene, ooc::SetupOutputs{nullptr, nullptr, run.codes.data()}, config);
  run.traffic = arena.traffic().total();
  CHECK(arena.used() == 0);
  CHECK(arena.peak() <= arena_bytes);
  const auto& stats = device.kernel_stats();
  const auto it = stats.find("setup.codes");
  run.code_launches = it == stats.end() ? 0 : it->second.launches;
  const auto bounds = stats.find("setup.bounds");
  run.bounds_launches = bounds == stats.end() ? 0 : bounds->second.launches;
  return run;
}

}  // namespace

TEST_CASE("setup: codes from centroids kept on the device equal codes from the corners") {
  const char* specs[] = {"builtin:soup:triangles=1500:seed=4", "builtin:identical:triangles=600",
                         "builtin:coplanar:triangles=777", "builtin:far:triangles=1000"};
  for (const char* spec : specs) {
    CAPTURE(spec);
    const ooc::Scene scene = ooc::make_procedural_scene(spec);
    const std::uint64_t n = scene.triangle_count();
    // The oracle: the full setup, boxes and centroids from the corners, streamed as corners.
    ooc::CpuSimtDevice reference_device = ooc_test::make_device();
    std::vector<ooc::Aabb> boxes(n);
    std::vector<ooc::Vec3f> centroids(n);
    std::vector<std::uint64_t> codes(n), scene_grid_codes(n);
    ooc::SetupResult reference;
    for (ooc::MortonGrid grid : {ooc::MortonGrid::scene_bounds, ooc::MortonGrid::centroid_bounds}) {
      ooc::DeviceArena<ooc::CpuSimtDevice> arena(reference_device, ooc::setup_bucket_bytes<ooc::CpuSimtDevice>(n) + 4096);
      ooc::SetupConfig config;
      config.geometry = ooc::SetupGeometryMode::corners;
      config.grid = grid;
      const bool centroid_grid = grid == ooc::MortonGrid::centroid_bounds;
      reference = ooc::compute_scene_setup(
          arena, scene, ooc::SetupOutputs{boxes.data(), centroids.data(), (centroid_grid ? codes : scene_grid_codes).data()},
          config);
    }
    // Exactly the resident bytes with codes for all: no room for the centroids.
    const std::uint64_t exact = ooc::setup_resident_bytes<ooc::CpuSimtDevice>(scene, n, false, false);
    const std::uint64_t roomy = exact + ooc::DeviceArena<ooc::CpuSimtDevice>::footprint<ooc::Vec3f>(n);
    for (const ooc::CpuSimtOptions& options : ooc_test::equivalent_device_options()) {
      ooc::CpuSimtDevice device(options);
      const CodesRun kept = run_codes(device, scene, roomy, ooc::MortonGrid::centroid_bounds);
      const CodesRun again = run_codes(device, scene, exact, ooc::MortonGrid::centroid_bounds);
      CHECK(kept.result.resident);
      CHECK(again.result.resident);
      CHECK(kept.code_launches == 1);   // the centroids stayed on the device
      CHECK(again.code_launches == 0);  // no room: the corners were read again
      for (const CodesRun* run : {&kept, &again}) {
        CHECK(std::memcmp(run->codes.data(), codes.data(), n * sizeof(std::uint64_t)) == 0);
        CHECK(std::memcmp(&run->result.centroid_bounds, &reference.centroid_bounds, sizeof(ooc::Aabb)) == 0);
        CHECK(std::memcmp(&run->result.bounds, &reference.bounds, sizeof(ooc::Aabb)) == 0);
      }
      CHECK(kept.traffic.to_device.bytes == again.traffic.to_device.bytes);
      CHECK(kept.traffic.to_host.bytes == again.traffic.to_host.bytes);
      CHECK(kept.traffic.to_device.transfers == again.traffic.to_device.transfers);
      CHECK(kept.traffic.to_host.transfers == again.traffic.to_host.transfers);
      // The scene's bounds: no pass 1, no centroids kept, whatever the room.
      const CodesRun one_pass = run_codes(device, scene, roomy, ooc::MortonGrid::scene_bounds);
      CHECK(one_pass.bounds_launches == 0);
      CHECK(one_pass.code_launches == 0);
      CHECK(kept.bounds_launches == 1);
      CHECK(std::memcmp(one_pass.codes.data(), scene_grid_codes.data(), n * sizeof(std::uint64_t)) == 0);
      CHECK(std::memcmp(&one_pass.result.bounds, &reference.bounds, sizeof(ooc::Aabb)) == 0);
      CHECK(one_pass.traffic.to_device.bytes + 4 * ooc::bounds_slot_count == again.traffic.to_device.bytes);
    }
  }
}
