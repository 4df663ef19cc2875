// ooc_trace: the ooc example program. It loads a scene (an OBJ file, a scene cache or a
// built-in procedural scene) and runs the front of the out-of-core build through a
// bounded device arena: the setup stage (scene and centroid bounds, each triangle's box
// and 60-bit Morton code, Table 3's "AABBs & Morton codes setup") and the out-of-core sort
// of the codes (§5.1). It prints what each stage took and moved, and writes the figures as
// JSON with --stats. The hierarchy emission (§5.2) and the path tracer (§6-§7) come next.
#include <ooc/ooc.hpp>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <fstream>
#include <memory>
#include <numeric>
#include <string>
#include <vector>

namespace {

using Device = ooc::CpuSimtDevice;

/// One stage's figures, as the paper's Table 3 breaks the build down.
struct StageFigures {
  std::string name;
  double seconds = 0.0;
  ooc::TrafficCounts traffic;
  std::uint64_t rounds = 0;
};

/// Peak resident host memory of this process, in bytes.
std::uint64_t peak_host_bytes() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return std::uint64_t(usage.ru_maxrss) * 1024;  // Linux reports KiB
}

std::string thousands(std::uint64_t v) {
  std::string digits = std::to_string(v), out;
  for (std::size_t i = 0; i < digits.size(); ++i) {
    if (i > 0 && (digits.size() - i) % 3 == 0) out += ',';
    out += digits[i];
  }
  return out;
}

nlohmann::json stage_json(const StageFigures& s) {
  return {{"name", s.name},
          {"seconds", s.seconds},
          {"h2d_bytes", s.traffic.to_device.bytes},
          {"d2h_bytes", s.traffic.to_host.bytes},
          {"transfers", s.traffic.transfers()},
          {"rounds", s.rounds}};
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ooc_trace: out-of-core HLBVH construction and path tracing"};
  std::string scene_spec = ooc::default_scene_spec;
  std::string arena_text = "16MiB", stats_path, cache_path;
  int threads = 0;
  std::uint32_t page = ooc::default_page_elements;
  app.add_option("scene", scene_spec, "an .obj file, a scene cache, or builtin:NAME[:key=value...]")
      ->capture_default_str();
  app.add_option("--arena", arena_text, "device arena capacity, e.g. 64MiB, 1.5GiB, 4096")->capture_default_str();
  app.add_option("--page", page, "page size in elements, a power of two (§7: 16K); the sort samples every page-th key")
      ->capture_default_str();
  app.add_option("--threads", threads, "OpenMP threads (0 = default)")->check(CLI::NonNegativeNumber);
  app.add_option("--stats", stats_path, "write the run's figures as JSON to this file");
  app.add_option("--write-cache", cache_path, "write the scene to this cache file and run from it");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 2;
  }

  std::uint64_t arena_bytes = 0;
  try {
    arena_bytes = ooc::parse_size(arena_text);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ooc_trace: --arena: %s\n", e.what());
    return 2;
  }
  if (page == 0 || (page & (page - 1)) != 0) {
    std::fprintf(stderr, "ooc_trace: --page %u is not a power of two\n", page);
    return 2;
  }

  // Load the scene; what ingest skipped goes to stderr and to the statistics.
  ooc::LoadedScene loaded;
  auto start = std::chrono::steady_clock::now();
  try {
    ooc::SceneLoadOptions options;
    options.write_cache = cache_path;
    loaded = ooc::load_scene(scene_spec, options);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 2;
  }
  const double load_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const std::string skips = ooc::describe_skips(loaded.counts);
  if (!skips.empty()) std::fprintf(stderr, "%s\n", skips.c_str());
  const ooc::Scene& scene = loaded.scene;
  const std::uint64_t n = scene.triangle_count();

  Device device(ooc::CpuSimtOptions{threads, false, ooc::CpuSimtOptions{}.seed});
  std::printf("ooc_trace: %s (%s): %s triangles, %s vertices, %s in %.2f s\n", scene_spec.c_str(),
              loaded.kind.c_str(), thousands(n).c_str(), thousands(scene.vertex_count()).c_str(),
              ooc::format_bytes(scene.bytes()).c_str(), load_seconds);
  std::printf("  device %s, arena %s, pages (sort samples) of %u elements\n", device.name().c_str(),
              ooc::format_bytes(arena_bytes).c_str(), page);

  if (n > 0xFFFFFFFFull) {
    std::fprintf(stderr, "ooc_trace: %s has %s triangles; the build numbers triangles with 32 bits (at most %s)\n",
                 scene_spec.c_str(), thousands(n).c_str(), thousands(0xFFFFFFFFull).c_str());
    return 2;
  }
  std::vector<StageFigures> stages;
  std::vector<std::uint64_t> codes(n), scratch_codes(n);
  std::vector<std::uint32_t> order(n), scratch_order(n);
  ooc::SetupResult setup;
  ooc::OutOfCoreSortStats sorted;
  std::unique_ptr<ooc::DeviceArena<Device>> arena_owner;
  try {
    arena_owner = std::make_unique<ooc::DeviceArena<Device>>(device, arena_bytes);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ooc_trace: cannot allocate a device arena of %s: %s\n",
                 ooc::format_bytes(arena_bytes).c_str(), e.what());
    return 1;
  }
  ooc::DeviceArena<Device>& arena = *arena_owner;
  try {
    // Setup: bounds, then each triangle's Morton code (boxes are refit later from the
    // geometry, so the front of the build keeps only the codes).
    StageFigures s;
    s.name = "setup";
    auto before = arena.traffic().total();
    start = std::chrono::steady_clock::now();
    ooc::SetupConfig setup_config;
    setup_config.boxes = false;
    setup_config.centroids = false;
    setup = ooc::compute_scene_setup(arena, scene, ooc::SetupOutputs{nullptr, nullptr, codes.data()}, setup_config);
    s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    s.traffic = arena.traffic().total() - before;
    s.rounds = setup.resident ? 1 + setup.buckets : 2 * setup.buckets;  // resident: one bounds pass, then output buckets
    stages.push_back(s);

    // Sort: the codes with their triangle indices, out-of-core (§5.1).
    s = StageFigures();
    s.name = "sort";
    std::iota(order.begin(), order.end(), 0u);
    ooc::OutOfCoreSortConfig sort_config;
    sort_config.sample_stride = page;
    start = std::chrono::steady_clock::now();
    sorted = ooc::out_of_core_sort(arena, codes.data(), order.data(), n, scratch_codes.data(), scratch_order.data(),
                                   sort_config);
    s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    s.traffic = sorted.traffic;
    s.rounds = sorted.buckets + sorted.in_core_merges + sorted.sampled_rounds;
    stages.push_back(s);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 1;
  }
  const bool codes_sorted = std::is_sorted(codes.begin(), codes.end());

  // The breakdown, as Table 3.
  std::printf("  %-8s %9s %12s %12s %10s %8s\n", "stage", "seconds", "to device", "to host", "transfers", "rounds");
  ooc::TrafficCounts total;
  double total_seconds = 0.0;
  for (const StageFigures& s : stages) {
    std::printf("  %-8s %9.3f %12s %12s %10llu %8llu\n", s.name.c_str(), s.seconds,
                ooc::format_bytes(s.traffic.to_device.bytes).c_str(), ooc::format_bytes(s.traffic.to_host.bytes).c_str(),
                (unsigned long long)s.traffic.transfers(), (unsigned long long)s.rounds);
    total += s.traffic;
    total_seconds += s.seconds;
  }
  const ooc::TransferModel model;
  std::printf("  sort: %llu buckets of %s pairs, %u merge levels (%llu in-core merges, %llu sampled in %llu rounds)\n",
              (unsigned long long)sorted.buckets, thousands(sorted.bucket_pairs).c_str(), sorted.merge_levels,
              (unsigned long long)sorted.in_core_merges, (unsigned long long)sorted.sampled_merges,
              (unsigned long long)sorted.sampled_rounds);
  std::printf("  traffic: %.2fx the scene's bytes to the device; modeled PCIe 3.0 x16 time %.3f s\n",
              scene.bytes() > 0 ? double(total.to_device.bytes) / double(scene.bytes()) : 0.0, model.seconds(total));
  std::printf("  peak arena %s of %s, peak host %s\n", ooc::format_bytes(arena.peak()).c_str(),
              ooc::format_bytes(arena.capacity()).c_str(), ooc::format_bytes(peak_host_bytes()).c_str());
  std::printf("  Morton codes %s\n", codes_sorted ? "sorted (checked)" : "NOT SORTED");

  if (!stats_path.empty()) {
    nlohmann::json stats;
    stats["scene"] = {{"spec", scene_spec},
                      {"kind", loaded.kind},
                      {"triangles", n},
                      {"vertices", scene.vertex_count()},
                      {"bytes", scene.bytes()},
                      {"index_bytes", scene.index_bytes()},
                      {"skipped_vertices", loaded.counts.skipped_vertices},
                      {"skipped_faces", loaded.counts.skipped_faces},
                      {"load_seconds", load_seconds}};
    stats["device"] = {{"name", device.name()}, {"threads", device.worker_threads()}};
    nlohmann::json stage_list = nlohmann::json::array();
    for (const StageFigures& s : stages) stage_list.push_back(stage_json(s));
    stats["build"] = {{"seconds", total_seconds},
                      {"stages", stage_list},
                      {"h2d_bytes", total.to_device.bytes},
                      {"d2h_bytes", total.to_host.bytes},
                      {"transfers", total.transfers()},
                      {"modeled_transfer_seconds", model.seconds(total)},
                      {"arena_bytes", arena.capacity()},
                      {"peak_arena_bytes", arena.peak()},
                      {"peak_host_bytes", peak_host_bytes()},
                      {"page_elements", page},
                      {"sort",
                       {{"buckets", sorted.buckets},
                        {"bucket_pairs", sorted.bucket_pairs},
                        {"sample_stride", sorted.sample_stride},
                        {"merge_levels", sorted.merge_levels},
                        {"in_core_merges", sorted.in_core_merges},
                        {"sampled_merges", sorted.sampled_merges},
                        {"sampled_rounds", sorted.sampled_rounds},
                        {"codes_sorted", codes_sorted}}}};
    std::ofstream out(stats_path);
    out << stats.dump(2) << "\n";
    if (!out) {
      std::fprintf(stderr, "ooc_trace: cannot write %s\n", stats_path.c_str());
      return 1;
    }
  }
  return codes_sorted ? 0 : 1;
}
