// ooc_trace: the ooc example program. It loads a scene (an OBJ file, a scene cache or a
// built-in procedural scene) and builds its HLBVH out-of-core through a bounded device
// arena (§5): setup, the out-of-core sort, stages 1, 2, 3a, 3b and the top refit. It
// prints what each stage took and moved (Tables 1-3), validates the tree against the
// scene, and writes the figures as JSON with --stats.
#include <ooc/ooc.hpp>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <sys/resource.h>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

namespace {

using Device = ooc::CpuSimtDevice;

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

nlohmann::json stage_json(const ooc::BuildStageFigures& s) {
  return {{"name", s.name},
          {"seconds", s.seconds},
          {"h2d_bytes", s.traffic.to_device.bytes},
          {"d2h_bytes", s.traffic.to_host.bytes},
          {"transfers", s.traffic.transfers()},
          {"rounds", s.rounds}};
}

/// Scenes below this many triangles are validated unless --no-validate.
constexpr std::uint64_t validate_by_default_below = 10'000'000;

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ooc_trace: out-of-core HLBVH construction and path tracing"};
  std::string scene_spec = ooc::default_scene_spec;
  std::string arena_text = "16MiB", stats_path, cache_path;
  int threads = 0;
  ooc::HlbvhBuildConfig config;
  bool build_only = false, validate = false, no_validate = false;
  app.add_option("scene", scene_spec, "an .obj file, a scene cache, or builtin:NAME[:key=value...]")
      ->capture_default_str();
  app.add_option("--arena", arena_text, "device arena capacity, e.g. 64MiB, 1.5GiB, 4096")->capture_default_str();
  app.add_option("--page", config.page_elements,
                 "page size in elements, a power of two (§7: 16K); also the large-root threshold and the sort's "
                 "sample stride")
      ->capture_default_str();
  app.add_option("--root-bits", config.root_bits, "stage 1's Morton code bits (§5.2.1: 20); 0 skips stage 1")
      ->capture_default_str()
      ->check(CLI::Range(0, 60));
  app.add_option("--leaf", config.leaf_size, "most triangles a leaf")->capture_default_str()->check(CLI::Range(1, 16));
  app.add_option("--threads", threads, "OpenMP threads (0 = default)")->check(CLI::NonNegativeNumber);
  app.add_option("--stats", stats_path, "write the run's figures as JSON to this file");
  app.add_option("--write-cache", cache_path, "write the scene to this cache file and run from it");
  app.add_flag("--build-only", build_only, "build the hierarchy and stop");
  app.add_flag("--validate", validate, "validate the tree (default below 10M triangles)");
  app.add_flag("--no-validate", no_validate, "skip the validation");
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
  const std::uint32_t page = config.page_elements;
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
  std::printf("  device %s, arena %s, pages of %u elements, root bits %u, leaf %u\n", device.name().c_str(),
              ooc::format_bytes(arena_bytes).c_str(), page, config.root_bits, config.leaf_size);
  if (n > 0xFFFFFFFFull || scene.vertex_count() > 0xFFFFFFFFull) {
    std::fprintf(stderr, "ooc_trace: %s has %s triangles and %s vertices; the build numbers both with 32 bits (at most %s)\n",
                 scene_spec.c_str(), thousands(n).c_str(), thousands(scene.vertex_count()).c_str(),
                 thousands(0xFFFFFFFFull).c_str());
    return 2;
  }

  std::unique_ptr<ooc::DeviceArena<Device>> arena_owner;
  try {
    arena_owner = std::make_unique<ooc::DeviceArena<Device>>(device, arena_bytes);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ooc_trace: cannot allocate a device arena of %s: %s\n",
                 ooc::format_bytes(arena_bytes).c_str(), e.what());
    return 1;
  }
  ooc::DeviceArena<Device>& arena = *arena_owner;
  ooc::Hlbvh hlbvh;
  ooc::HlbvhBuildStats build;
  try {
    hlbvh = ooc::build_hlbvh(arena, scene, config, &build);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 1;
  }

  // The tree in canonical form: its checksum, SAH cost and (by default) the validator.
  const ooc::BvhTree tree = ooc::hlbvh_canonical_tree(hlbvh);
  const std::uint64_t checksum = ooc::tree_checksum(tree);
  const double sah = ooc::sah_cost(tree);
  const bool run_validation = !no_validate && (validate || n < validate_by_default_below);
  ooc::BvhValidation report;
  if (run_validation) {
    const ooc::TriangleView view = scene.view();
    const std::uint32_t* ids = hlbvh.triangle_ids.data();
    ooc::ValidateOptions options;
    options.leaf_size = config.leaf_size;
    options.tight_boxes = true;
    report = ooc::validate_tree(tree, [&](std::uint64_t i) { return view.triangle_bounds(ids[i]); }, options);
  }

  // The breakdown, as Table 3.
  std::printf("  %-8s %9s %12s %12s %10s %8s\n", "stage", "seconds", "to device", "to host", "transfers", "rounds");
  for (const ooc::BuildStageFigures& s : build.stages)
    std::printf("  %-8s %9.3f %12s %12s %10llu %8llu\n", s.name.c_str(), s.seconds,
                ooc::format_bytes(s.traffic.to_device.bytes).c_str(), ooc::format_bytes(s.traffic.to_host.bytes).c_str(),
                (unsigned long long)s.traffic.transfers(), (unsigned long long)s.rounds);
  const ooc::TrafficCounts total = build.traffic();
  const double seconds = build.seconds();
  const ooc::TransferModel model;
  const double bytes_per_triangle = n > 0 ? double(hlbvh.structure_bytes()) / double(n) : 0.0;
  std::printf("  build: %.3f s, %.2f Mtris/s; %s nodes (%s top, %s large roots), stage 1 at %u bits\n", seconds,
              seconds > 0 ? double(n) / seconds * 1e-6 : 0.0, thousands(tree.nodes.size()).c_str(),
              thousands(build.top_nodes).c_str(), thousands(build.large_roots).c_str(), build.root_bits);
  std::printf("  traffic: %.2fx the scene's bytes to the device; modeled PCIe 3.0 x16 time %.3f s\n",
              scene.bytes() > 0 ? double(total.to_device.bytes) / double(scene.bytes()) : 0.0, model.seconds(total));
  std::printf("  structure: %s, %.1f bytes a triangle (+4 for the triangle ids); SAH cost %.2f; checksum %016llx\n",
              ooc::format_bytes(hlbvh.structure_bytes()).c_str(), bytes_per_triangle, sah,
              (unsigned long long)checksum);
  std::printf("  peak arena %s of %s, peak host %s\n", ooc::format_bytes(build.peak_arena_bytes).c_str(),
              ooc::format_bytes(arena.capacity()).c_str(), ooc::format_bytes(peak_host_bytes()).c_str());
  if (run_validation) std::printf("  validation: %s\n", report.summary().c_str());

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
    for (const ooc::BuildStageFigures& s : build.stages) stage_list.push_back(stage_json(s));
    nlohmann::json b = {{"seconds", seconds},
                        {"mtris_per_second", seconds > 0 ? double(n) / seconds * 1e-6 : 0.0},
                        {"stages", stage_list},
                        {"h2d_bytes", total.to_device.bytes},
                        {"d2h_bytes", total.to_host.bytes},
                        {"transfers", total.transfers()},
                        {"modeled_transfer_seconds", model.seconds(total)},
                        {"arena_bytes", arena.capacity()},
                        {"peak_arena_bytes", build.peak_arena_bytes},
                        {"peak_host_bytes", peak_host_bytes()},
                        {"page_elements", page},
                        {"root_bits", build.root_bits},
                        {"requested_root_bits", config.root_bits},
                        {"leaf_size", config.leaf_size},
                        {"large_root_threshold", build.threshold},
                        {"nodes", tree.nodes.size()},
                        {"top_nodes", build.top_nodes},
                        {"large_roots", build.large_roots},
                        {"stage1_nodes", build.stage1_nodes},
                        {"stage3_rounds", build.stage3_rounds},
                        {"sah_cost", sah},
                        {"tree_checksum", checksum},
                        {"bytes_per_triangle", bytes_per_triangle},
                        {"structure_bytes", hlbvh.structure_bytes()},
                        {"triangle_id_bytes", hlbvh.id_bytes()},
                        {"largest_segment_bytes", hlbvh.largest_segment_bytes()},
                        {"sort",
                         {{"buckets", build.sort.buckets},
                          {"bucket_pairs", build.sort.bucket_pairs},
                          {"sample_stride", build.sort.sample_stride},
                          {"merge_levels", build.sort.merge_levels},
                          {"in_core_merges", build.sort.in_core_merges},
                          {"sampled_merges", build.sort.sampled_merges},
                          {"sampled_rounds", build.sort.sampled_rounds}}},
                        {"stage2",
                         {{"levels", build.stage2.levels},
                          {"nodes_split", build.stage2.nodes_split},
                          {"page_searches", build.stage2.page_searches},
                          {"pages_uploaded", build.stage2.pages_uploaded}}},
                        {"stage3a",
                         {{"paging_runs", build.stage3a.paging_runs},
                          {"paging_rounds", build.stage3a.paging_rounds},
                          {"pages_uploaded", build.stage3a.pages_uploaded}}}};
    if (run_validation) {
      b["valid"] = report.ok();
      b["validation_failures"] = report.failures;
    } else {
      b["valid"] = nullptr;  // not checked
    }
    stats["build"] = b;
    std::ofstream out(stats_path);
    out << stats.dump(2) << "\n";
    if (!out) {
      std::fprintf(stderr, "ooc_trace: cannot write %s\n", stats_path.c_str());
      return 1;
    }
  }
  (void)build_only;  // the renderer (§6-§7) runs after the build unless --build-only
  return run_validation && !report.ok() ? 1 : 0;
}
