// ooc_trace: the ooc example program. It loads a scene (an OBJ file, a scene cache or a
// built-in procedural scene), builds its HLBVH out-of-core through a bounded device arena
// (§5: setup, the out-of-core sort, stages 1, 2, 3a, 3b and the top refit), validates it,
// then path traces it (§6-§7) through the same arena, treelets paged in as rays ask for
// them, and writes the image (PNG or PFM by the extension of -o). It prints what each
// stage and frame took and moved (Tables 1-4) and writes the figures as JSON with --stats;
// --check N compares N random rays' closest hits with Embree's.
#include <ooc/ooc.hpp>
#include <ooc/trace/image_io.hpp>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <fstream>
#include <memory>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "embree_tracer.hpp"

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

/// The device's kernels since its statistics were last reset, slowest first (ties by label).
std::vector<std::pair<std::string, ooc::KernelStats>> kernels_by_time(const Device& device) {
  std::vector<std::pair<std::string, ooc::KernelStats>> list(device.kernel_stats().begin(), device.kernel_stats().end());
  std::stable_sort(list.begin(), list.end(),
                   [](const auto& a, const auto& b) { return a.second.seconds > b.second.seconds; });
  return list;
}

/// `kernels` as a JSON list of {name, launches, blocks, seconds}.
nlohmann::json kernels_json(const std::vector<std::pair<std::string, ooc::KernelStats>>& kernels) {
  nlohmann::json list = nlohmann::json::array();
  for (const auto& [name, k] : kernels)
    list.push_back({{"name", name}, {"launches", k.launches}, {"blocks", k.blocks}, {"seconds", k.seconds}});
  return list;
}

/// Prints the `limit` slowest of `kernels` (`what`: "build" or "render") with their share
/// of `seconds`, the phase's wall time.
void print_kernels(const char* what, const std::vector<std::pair<std::string, ooc::KernelStats>>& kernels,
                   std::uint32_t limit, double seconds) {
  if (limit == 0 || kernels.empty()) return;
  std::printf("  %s kernels, slowest first (%zu labels):\n  %-28s %9s %6s %10s %12s\n", what, kernels.size(),
              "kernel", "seconds", "share", "launches", "blocks");
  for (std::size_t i = 0; i < kernels.size() && i < limit; ++i) {
    const ooc::KernelStats& k = kernels[i].second;
    std::printf("  %-28s %9.4f %5.1f%% %10llu %12llu\n", kernels[i].first.c_str(), k.seconds,
                seconds > 0 ? 100.0 * k.seconds / seconds : 0.0, (unsigned long long)k.launches,
                (unsigned long long)k.blocks);
  }
}

/// Scenes below this many triangles are validated unless --no-validate.
constexpr std::uint64_t validate_by_default_below = 10'000'000;

/// A one-line progress bar on stderr (redrawn in place).
void progress(const std::string& what, double fraction, const std::string& detail) {
  constexpr int width = 24;
  const int filled = int(std::lround(fraction * width));
  std::fprintf(stderr, "\r  %-8s [%s%s] %s\x1b[K", what.c_str(), std::string(std::size_t(filled), '#').c_str(),
               std::string(std::size_t(width - filled), '.').c_str(), detail.c_str());
  std::fflush(stderr);
}

/// Parses "WxH" into two positive sizes; false when it is not that.
bool parse_image_size(const std::string& text, std::uint32_t& w, std::uint32_t& h) {
  unsigned long a = 0, b = 0;
  char x = 0, rest = 0;
  if (std::sscanf(text.c_str(), "%lu%c%lu%c", &a, &x, &b, &rest) != 3 || (x != 'x' && x != 'X')) return false;
  if (a == 0 || b == 0 || a > 16384 || b > 16384) return false;
  w = std::uint32_t(a);
  h = std::uint32_t(b);
  return true;
}

/// What --check measured.
struct CheckFigures {
  std::uint64_t rays = 0;
  std::uint64_t agree = 0;           ///< Same hit/miss and triangle id.
  std::uint64_t both_hit = 0;        ///< Both hit (the same or another triangle).
  double max_t_relative_error = 0.0;  ///< Over rays that hit the same triangle.
};

/// N random rays (origins inside the scene bounds, uniform directions, seeded) through
/// `tracer` and Embree; agreement of hit/miss and triangle id.
template <class Tracer>
CheckFigures check_against_embree(const ooc::Scene& scene, Tracer& tracer, std::uint64_t n) {
  CheckFigures f;
  f.rays = n;
  if (n == 0 || scene.triangle_count() == 0) return f;
  const ooc::Aabb b = scene.bounds();
  std::mt19937_64 rng(0xC0FFEEull);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  std::vector<ooc::Ray> rays(n);
  for (ooc::Ray& r : rays) {
    r.origin = {b.lo.x + u01(rng) * (b.hi.x - b.lo.x), b.lo.y + u01(rng) * (b.hi.y - b.lo.y),
                b.lo.z + u01(rng) * (b.hi.z - b.lo.z)};
    const float z = 2.0f * u01(rng) - 1.0f, phi = 6.2831853f * u01(rng), s = std::sqrt(std::max(0.0f, 1.0f - z * z));
    r.direction = {s * std::cos(phi), s * std::sin(phi), z};
    r.tmin = 0.0f;
    r.tmax = __builtin_huge_valf();
  }
  std::vector<ooc::Hit> ours(n), theirs(n);
  tracer.trace(rays.data(), ours.data(), n);
  ooc_test::EmbreeTracer embree(scene);
  embree.trace(rays.data(), theirs.data(), n);
  for (std::uint64_t i = 0; i < n; ++i) {
    const bool same = ours[i].triangle == theirs[i].triangle;
    f.agree += same ? 1 : 0;
    f.both_hit += ours[i].hit() && theirs[i].hit() ? 1 : 0;
    if (same && ours[i].hit() && theirs[i].t > 0)
      f.max_t_relative_error = std::max(f.max_t_relative_error, std::fabs(double(ours[i].t) - theirs[i].t) / theirs[i].t);
  }
  return f;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ooc_trace: out-of-core HLBVH construction and path tracing"};
  std::string scene_spec = ooc::default_scene_spec;
  std::string arena_text = "16MiB", stats_path, cache_path;
  int threads = 0;
  ooc::HlbvhBuildConfig config;
  bool build_only = false, validate = false, no_validate = false;
  std::string size_text = "512x384", camera_text, output_path = "ooc_trace.png";
  std::uint32_t spp = 16, bounces = 5;
  std::uint64_t check_rays = 0;
  std::uint32_t kernel_rows = 0;
  std::string triangle_test_name = "watertight";
  std::uint32_t deferred_treelets = ooc::TracerConfig{}.deferred_treelets;
  std::uint32_t wide_leaf = ooc::WidenConfig{}.leaf_triangles;
  std::string leaf_corners = "auto";
  std::string morton_grid = "scene";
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
  app.add_option("--morton-bits", config.morton_bits_per_axis, "Morton grid bits an axis (§5: 20)")
      ->capture_default_str()
      ->check(CLI::Range(1, 20));
  app.add_option("--morton-grid", morton_grid,
                 "the box the Morton grid spans: the scene's bounds (§5; no setup pass of their own) or the "
                 "triangles' centroids (a second setup pass; a finer grid)")
      ->capture_default_str()
      ->check(CLI::IsMember({"scene", "centroids"}));
  app.add_option("--leaf", config.leaf_size, "most triangles a leaf")->capture_default_str()->check(CLI::Range(1, 16));
  app.add_option("--threshold", config.large_root_threshold,
                 "large-root threshold in triangles (§5.2.2; 0 = the page size): a larger one gives each treelet, "
                 "and --treelet-sah, more of the tree")
      ->capture_default_str()
      ->check(CLI::Range(std::uint64_t(0), std::uint64_t(1) << 24));
  app.add_flag("--top-sah", config.top_sah,
               "rebuild the nodes above the treelets by SAH over the treelets (the Morton top of stages 1-2 "
               "otherwise)");
  CLI::Option* treelet_sah = app.add_option("--treelet-sah", config.treelet_sah_bins,
                 "build each treelet by binned SAH with this many bins an axis (2 to 64; 0 = the paper's radix "
                 "treelets)")
      ->capture_default_str()
      ->check(CLI::Validator(
          [](std::string& text) {
            const unsigned long bins = std::strtoul(text.c_str(), nullptr, 10);
            return bins == 0 || (bins >= 2 && bins <= ooc::treelet_sah_max_bins)
                       ? std::string()
                       : "0 or 2 to " + std::to_string(ooc::treelet_sah_max_bins) + " bins, not " + text;
          },
          "0|2..64"));
  app.add_option("--treelet-radix-below", config.treelet_radix_below,
                 "with --treelet-sah: split treelet nodes of fewer triangles by the radix rule (0 = SAH down to the "
                 "leaves; 1024: most of the SAH for a third of its time)")
      ->capture_default_str()
      ->check(CLI::Range(std::uint32_t(0), std::uint32_t(1) << 30))
      ->needs(treelet_sah);
  app.add_option("--threads", threads, "OpenMP threads (0 = default)")->check(CLI::NonNegativeNumber);
  app.add_option("--stats", stats_path, "write the run's figures as JSON to this file");
  app.add_option("--write-cache", cache_path, "write the scene to this cache file and run from it");
  app.add_flag("--build-only", build_only, "build the hierarchy and stop");
  app.add_option("--spp", spp, "samples per pixel (one frame each)")->capture_default_str()->check(CLI::Range(1, 1 << 20));
  app.add_option("--size", size_text, "image size WxH")->capture_default_str();
  app.add_option("--bounces", bounces, "most diffuse bounces a path (§7: 5)")->capture_default_str()->check(CLI::Range(0, 64));
  app.add_option("--camera", camera_text, "EYE,TARGET,UP,FOV: ten numbers (default: frames the scene)");
  app.add_option("-o,--output", output_path, "image file, .png (sRGB) or .pfm (linear)")->capture_default_str();
  app.add_option("--triangle-test", triangle_test_name,
                 "ray/triangle test: watertight (Woop et al. 2013) or fast (Möller–Trumbore, not watertight)")
      ->capture_default_str()
      ->check(CLI::IsMember({"watertight", "fast"}));
  app.add_option("--defer", deferred_treelets,
                 "missing treelets a ray may pass over a round before it waits (0: wait at the first, as §6 gives it)")
      ->capture_default_str()
      ->check(CLI::Range(0u, ooc::max_deferred_treelets));
  app.add_option("--wide-leaf", wide_leaf,
                 "subtrees of up to N triangles become one leaf of the 8-wide form the render walks "
                 "(larger: fewer bytes, more triangle tests; the same image)")
      ->capture_default_str()
      ->check(CLI::Range(1u, 64u));
  app.add_option("--leaf-corners", leaf_corners,
                 "leaves of the traced form hold their corners in place (faster, 36 bytes a triangle) or index "
                 "shared vertices (about 12); auto: in place when every treelet then fits the arena (the same image)")
      ->capture_default_str()
      ->check(CLI::IsMember({"auto", "in-place", "indexed"}));
  app.add_option("--check", check_rays, "trace this many random rays through Embree too and report the agreement");
  app.add_option("--kernels", kernel_rows,
                 "print the N slowest kernels of the build and of the render, from the device's own clocks "
                 "(the JSON lists them all)")
      ->capture_default_str();
  app.add_flag("--validate", validate, "validate the tree (default below 10M triangles)");
  app.add_flag("--no-validate", no_validate, "skip the validation");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::fprintf(stderr, "ooc_trace: %s\n", e.what());
    return 2;
  }

  config.morton_grid = morton_grid == "centroids" ? ooc::MortonGrid::centroid_bounds : ooc::MortonGrid::scene_bounds;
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
  std::uint32_t width = 0, height = 0;
  if (!parse_image_size(size_text, width, height)) {
    std::fprintf(stderr, "ooc_trace: --size '%s' is not WxH with both from 1 to 16384\n", size_text.c_str());
    return 2;
  }
  ooc::Camera camera;
  if (!camera_text.empty()) {
    try {
      camera = ooc::parse_camera(camera_text);
    } catch (const std::exception& e) {
      std::fprintf(stderr, "ooc_trace: --camera: %s\n", e.what());
      return 2;
    }
  }
  if (!build_only) {
    try {
      (void)ooc::image_format_for(output_path);
    } catch (const std::exception& e) {
      std::fprintf(stderr, "ooc_trace: -o: %s\n", e.what());
      return 2;
    }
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
  std::printf("  device %s, arena %s, pages of %u elements, root bits %u, leaf %u%s\n", device.name().c_str(),
              ooc::format_bytes(arena_bytes).c_str(), page, config.root_bits, config.leaf_size,
              (std::string(config.treelet_sah_bins == 0
                                ? ""
                                : ", SAH treelets of " + std::to_string(config.treelet_sah_bins) + " bins" +
                                      (config.treelet_radix_below == 0
                                           ? std::string()
                                           : ", radix below " + std::to_string(config.treelet_radix_below))) +
               (config.top_sah ? ", SAH top" : ""))
                  .c_str());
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
  device.reset_kernel_stats();
  try {
    std::uint32_t done = 0;
    config.progress = [&](const ooc::BuildStageFigures& s) {
      ++done;
      progress("build", done / 7.0,
               s.name + " " + std::to_string(int(s.seconds * 1e3)) + " ms, " + ooc::format_bytes(s.traffic.to_device.bytes) +
                   " up");
    };
    hlbvh = ooc::build_hlbvh(arena, scene, config, &build);
    std::fprintf(stderr, "\n");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "\nooc_trace: %s\n", e.what());
    return 1;
  }
  const auto build_kernels = kernels_by_time(device);
  device.reset_kernel_stats();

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
  const std::uint64_t structure_bytes = hlbvh.structure_bytes(), id_bytes = hlbvh.id_bytes(),
                      largest_segment_bytes = hlbvh.largest_segment_bytes();
  const double bytes_per_triangle = n > 0 ? double(structure_bytes) / double(n) : 0.0;
  std::printf("  build: %.3f s, %.2f Mtris/s; %s nodes (%s top, %s large roots), stage 1 at %u bits\n", seconds,
              seconds > 0 ? double(n) / seconds * 1e-6 : 0.0, thousands(tree.nodes.size()).c_str(),
              thousands(build.top_nodes).c_str(), thousands(build.large_roots).c_str(), build.root_bits);
  std::printf("  traffic: %.2fx the scene's bytes to the device; modeled PCIe 3.0 x16 time %.3f s\n",
              scene.bytes() > 0 ? double(total.to_device.bytes) / double(scene.bytes()) : 0.0, model.seconds(total));
  std::printf("  structure: %s, %.1f bytes a triangle (+4 for the triangle ids); SAH cost %.2f; checksum %016llx\n",
              ooc::format_bytes(structure_bytes).c_str(), bytes_per_triangle, sah,
              (unsigned long long)checksum);
  std::printf("  peak arena %s of %s, peak host %s\n", ooc::format_bytes(build.peak_arena_bytes).c_str(),
              ooc::format_bytes(arena.capacity()).c_str(), ooc::format_bytes(peak_host_bytes()).c_str());
  if (run_validation) std::printf("  validation: %s\n", report.summary().c_str());
  print_kernels("build", build_kernels, kernel_rows, seconds);

  // The render (§6-§7): the treelets paged through the same arena, now empty.
  nlohmann::json render_json, check_json;
  bool render_ok = true;
  if (!build_only) {
    try {
      const float aspect = float(width) / float(height);
      if (camera_text.empty()) {
        camera = ooc::frame_scene(scene.bounds(), aspect);
        if (loaded.has_view) {  // a built-in scene's own view (inside the room of shelves)
          camera.eye = loaded.eye;
          camera.target = loaded.target;
          camera.up = {0.0f, 1.0f, 0.0f};
          camera.fov_y = 60.0f;
        }
      }
      ooc::TracerConfig tracer_config;
      tracer_config.triangle_test =
          triangle_test_name == "fast" ? ooc::TriangleTest::fast : ooc::TriangleTest::watertight;
      tracer_config.deferred_treelets = deferred_treelets;
      // The tracer walks the top tree and treelets 8-wide (trace/wide_bvh.hpp): the build's
      // binary form is widened once and dropped, so the host holds one form while rendering.
      const auto widen_start = std::chrono::steady_clock::now();
      ooc::WidenConfig widen_config;
      widen_config.leaf_triangles = wide_leaf;
      widen_config.corners_in_place = leaf_corners == "in-place";
      ooc::WideHlbvh wide = ooc::widen_hlbvh(hlbvh, widen_config);
      hlbvh = ooc::Hlbvh{};
      // A pool's room for the treelets: every one of them when that leaves a quarter of
      // the arena for the rays, else three quarters of the arena (they come and go).
      const std::uint64_t free = arena.free_bytes();
      // The corners in place cost no traffic when every treelet stays resident with them
      // (the library's rule, LeafCorners::automatic).
      if (leaf_corners == "auto" && ooc::corners_in_place_fit<Device>(wide, 0, free)) {
        widen_config.corners_in_place = true;
        wide = ooc::lay_corners_in_place(std::move(wide));
      }
      const double widen_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - widen_start).count();
      const char* leaf_form = widen_config.corners_in_place ? "in-place" : "indexed";
      std::printf("  traced %u-wide, leaves of up to %u (%s): %s (%.1f bytes a triangle), widened in %.3f s\n",
                  unsigned(ooc::wide_lanes), unsigned(wide_leaf),
                  widen_config.corners_in_place ? "corners in place" : "indexed corners", ooc::format_bytes(wide.structure_bytes()).c_str(),
                  n > 0 ? double(wide.structure_bytes()) / double(n) : 0.0, widen_seconds);
      const std::uint64_t everything = ooc::HlbvhTracer<Device>::everything_bytes(wide);
      tracer_config.segment_budget_bytes = everything <= free / 4 * 3 ? everything : free / 4 * 3;
      ooc::HlbvhTracer<Device> tracer(arena, wide, tracer_config);
      ooc::PathTracerConfig path_config;
      path_config.width = width;
      path_config.height = height;
      path_config.spp = spp;
      path_config.bounces = bounces;
      ooc::PathTracer<Device> renderer(device, camera, path_config);
      // The path tracer's view of the tracer: trace(), with the figures summed.
      struct CountingTracer {
        ooc::HlbvhTracer<Device>& tracer;
        std::uint64_t rounds = 0, requests = 0, h2d = 0, most_resident = 0;
        void trace(const ooc::Ray* rays, ooc::Hit* hits, std::uint64_t n) {
          ooc::TraceStats st;
          tracer.trace(rays, hits, n, &st);
          rounds += st.rounds;
          requests += st.requests;
          h2d += st.bytes_up;
          most_resident = std::max(most_resident, st.most_resident);
        }
      } traced{tracer};
      const std::uint64_t& rounds = traced.rounds;
      const std::uint64_t& requests = traced.requests;
      const std::uint64_t& h2d = traced.h2d;
      double seconds = 0.0;
      std::uint64_t rays = 0;
      for (std::uint32_t f = 0; f < spp; ++f) {
        const ooc::FrameStats fs = renderer.render_frame(traced);
        seconds += fs.seconds;
        rays += fs.rays();
        progress("render", double(f + 1) / spp,
                 "frame " + std::to_string(f + 1) + "/" + std::to_string(spp) + ", " +
                     std::to_string(seconds > 0 ? double(rays) / seconds * 1e-6 : 0.0).substr(0, 5) + " Mrays/s, " +
                     ooc::format_bytes(h2d) + " up");
      }
      std::fprintf(stderr, "\n");
      const auto render_kernels = kernels_by_time(device);
      const ooc::Image image = renderer.image();
      ooc::write_image(output_path, image);
      const std::uint64_t image_hash = ooc::image_checksum(image);
      const std::uint64_t nonfinite = ooc::nonfinite_pixel_count(image);
      const ooc::TransferModel model;
      ooc::TrafficCounts per_frame;
      per_frame.to_device.bytes = h2d / spp;
      const double spf = seconds / spp;
      std::printf("  render: %ux%u, %u spp, %u bounces: %.3f s a frame, %.2f Mrays/s, %.1f rounds and %.1f treelet "
                  "requests a frame, %s up a frame, %s resident; %s (checksum %016llx, %llu non-finite pixels)\n",
                  width, height, spp, bounces, spf, seconds > 0 ? double(rays) / seconds * 1e-6 : 0.0,
                  double(rounds) / spp, double(requests) / spp, ooc::format_bytes(h2d / spp).c_str(),
                  ooc::format_bytes(tracer.resident_bytes()).c_str(), output_path.c_str(),
                  (unsigned long long)image_hash, (unsigned long long)nonfinite);
      print_kernels("render", render_kernels, kernel_rows, seconds);
      render_json = {{"frames", renderer.frames()},
                     {"spp", spp},
                     {"width", width},
                     {"height", height},
                     {"bounces", bounces},
                     {"triangle_test", triangle_test_name},
                     {"deferred_treelets", deferred_treelets},
                     {"seconds_per_frame", spf},
                     {"rays", rays},
                     {"mrays_per_second", seconds > 0 ? double(rays) / seconds * 1e-6 : 0.0},
                     {"rounds_per_frame", double(rounds) / spp},
                     {"treelet_requests_per_frame", double(requests) / spp},
                     {"h2d_bytes_per_frame", double(h2d) / spp},
                     {"modeled_transfer_seconds_per_frame", model.seconds(per_frame)},
                     {"resident_bytes", tracer.resident_bytes()},
                     {"traced_structure_bytes", wide.structure_bytes()},
                     {"wide_leaf_triangles", wide_leaf},
                     {"leaf_corners", leaf_form},
                     {"widen_seconds", widen_seconds},
                     {"segment_budget_bytes", tracer_config.segment_budget_bytes},
                     {"most_resident_treelets", traced.most_resident},
                     {"image_checksum", image_hash},
                     {"nonfinite_pixels", nonfinite},
                     {"output", output_path},
                     {"kernels", kernels_json(render_kernels)}};
      render_ok = nonfinite == 0;
      if (check_rays > 0) {
        const CheckFigures c = check_against_embree(scene, tracer, check_rays);
        const double agreement = c.rays > 0 ? double(c.agree) / double(c.rays) : 1.0;
        std::printf("  check: %llu random rays, %.4f%% agree with Embree on hit/miss and triangle, max relative t "
                    "error %.2g\n",
                    (unsigned long long)c.rays, 100.0 * agreement, c.max_t_relative_error);
        check_json = {{"rays", c.rays},
                      {"agreement", agreement},
                      {"both_hit", c.both_hit},
                      {"max_t_relative_error", c.max_t_relative_error}};
      }
    } catch (const std::exception& e) {
      std::fprintf(stderr, "\nooc_trace: %s\n", e.what());
      return 1;
    }
  }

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
                        {"morton_bits_per_axis", config.morton_bits_per_axis},
                        {"morton_grid", morton_grid},
                        {"large_root_threshold", build.threshold},
                        {"treelet_sah_bins", config.treelet_sah_bins},
                        {"treelet_radix_below", config.treelet_radix_below},
                        {"top_sah", config.top_sah},
                        {"nodes", tree.nodes.size()},
                        {"top_nodes", build.top_nodes},
                        {"large_roots", build.large_roots},
                        {"stage1_nodes", build.stage1_nodes},
                        {"stage3_rounds", build.stage3_rounds},
                        {"sah_cost", sah},
                        {"tree_checksum", checksum},
                        {"bytes_per_triangle", bytes_per_triangle},
                        {"structure_bytes", structure_bytes},
                        {"triangle_id_bytes", id_bytes},
                        {"largest_segment_bytes", largest_segment_bytes},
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
    b["kernels"] = kernels_json(build_kernels);
    if (run_validation) {
      b["valid"] = report.ok();
      b["validation_failures"] = report.failures;
    } else {
      b["valid"] = nullptr;  // not checked
    }
    stats["build"] = b;
    if (!render_json.is_null()) stats["render"] = render_json;
    if (!check_json.is_null()) stats["check"] = check_json;
    std::ofstream out(stats_path);
    out << stats.dump(2) << "\n";
    if (!out) {
      std::fprintf(stderr, "ooc_trace: cannot write %s\n", stats_path.c_str());
      return 1;
    }
  }
  return (run_validation && !report.ok()) || !render_ok ? 1 : 0;
}
