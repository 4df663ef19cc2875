// study_tradeoffs: the speed/accuracy study of issue 8 (point 2). In one run it sweeps the
// build and trace knobs, one at a time from the paper's defaults plus a few combined
// presets, on procedural scenes and the shared models, beside Embree 3.13's LOW, MEDIUM
// and HIGH builders, and writes
//
//   OUT/tradeoffs.csv   one row per (scene, setting): every figure below
//   OUT/tradeoffs.md    the same as markdown tables, one per scene, and the target
//   OUT/*.gp, *.dat     gnuplot scripts and their data; OUT/tradeoffs_*.png when gnuplot runs
//
// Per setting: build seconds (wall time of build_hlbvh from the scene's triangles, the
// median of --reps runs taken in rounds over every setting, after each setting's untimed
// first build; the least of them beside it) and Mtris/s; the SAH cost of
// the canonical tree (bvh/sah.hpp: inner nodes 1, triangles 1, areas over the root's);
// the structure's bytes a triangle; closest-hit Mrays/s of diffuse-bounce rays (made as
// bench_trace makes them, from Embree's primary hits) through the in-core HlbvhTracer (a
// slot for every treelet), the median of --reps frames, and the share of those rays whose
// hit triangle equals Embree's; the path tracer's seconds a frame (the median frame) and
// the RMSE of its linear image against a high-sample reference after 1, 2, 4, ... samples per pixel.
//
// The reference image is the same path tracer through Embree (HIGH) at --ref-spp samples
// with another seed, so its samples are independent of the measured ones (a reference
// that shared the first k samples would make the error at k spp look smaller than it is).
// Its own noise is a floor under every RMSE: about RMSE(1 spp) / sqrt(ref spp).
//
// Embree rows: rtcCommitScene time of an Embree scene at that quality (its own BVH, not
// exposed), and the SAH of the binary tree rtcBuildBVH builds over the same triangle boxes
// at the same quality (tests/embree_trees.hpp), costed by the same formula, at leaf 1 and
// at most 4 triangles a leaf. Every setting's SAH is also given relative to Embree
// MEDIUM's at the setting's own leaf size (`sah_x_medium`), and its build rate relative to
// MEDIUM's commit (`rate_x_medium`, from ratios of runs next to each other: see Baseline):
// the target is a setting with sah_x_medium <= 1.05 and rate_x_medium > 1.
//
// Everything runs on --threads threads (default 2: the project's machine). A plain
// program, not Google Benchmark: it writes tables and plots.
#include <embree3/rtcore.h>

#include <omp.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <dirent.h>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <ooc/bvh.hpp>
#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>
#include <ooc/trace/camera.hpp>
#include <ooc/trace/hlbvh_tracer.hpp>
#include <ooc/trace/image.hpp>
#include <ooc/trace/path_tracer.hpp>
#include <ooc/trace/random.hpp>

#include "bounce_rays.hpp"
#include "embree_tracer.hpp"

namespace {

using Device = ooc::CpuSimtDevice;
using clock_type = std::chrono::steady_clock;

double seconds_since(clock_type::time_point start) {
  return std::chrono::duration<double>(clock_type::now() - start).count();
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t m = v.size() / 2;
  return v.size() % 2 == 1 ? v[m] : 0.5 * (v[m - 1] + v[m]);
}

/// The run's options (see usage()).
struct Options {
  std::string out = "tradeoffs";
  bool quick = false;
#ifdef OOC_MODELS_DIR
  std::string models_dir = OOC_MODELS_DIR;
#else
  std::string models_dir;
#endif
  std::vector<std::string> scenes;  // replaces the procedural scenes when given
  int threads = 2;
  int reps = 0;            // 0: 3, or 1 with --quick
  std::uint32_t width = 0, height = 0;            // render size (0: by mode)
  std::uint32_t ray_width = 0, ray_height = 0;    // bounce-ray camera (0: by mode)
  std::uint32_t spp = 0;       // most samples a measured render (0: by mode), rounded down to a power of two
  std::uint32_t ref_spp = 0;   // reference samples (0: by mode)
  bool plots = true;
};

void usage(std::FILE* to) {
  std::fprintf(to,
               "usage: study_tradeoffs [--out DIR] [--quick] [--models DIR | --no-models] [--scene SPEC]...\n"
               "                       [--threads N] [--reps N] [--size WxH] [--rays WxH] [--spp N]\n"
               "                       [--ref-spp N] [--no-plots]\n"
               "  --out DIR      output folder (made if missing; default ./tradeoffs)\n"
               "  --quick        small scenes, few settings, small images: a run of seconds (the ctest)\n"
               "  --models DIR   also every .obj of DIR (default: the shared models CMake found, if any)\n"
               "  --no-models    no models\n"
               "  --scene SPEC   a scene (builtin:..., .obj, cache) instead of the procedural defaults; repeatable\n"
               "  --threads N    threads of the device and of Embree (default 2)\n"
               "  --reps N       timed builds and traversal frames a setting, medians (default 3; quick 1)\n"
               "  --size WxH     render size (default 128x96; quick 40x30)\n"
               "  --rays WxH     camera of the traversal's primary rays (default 512x384; quick 128x96)\n"
               "  --spp N        samples of each measured render, errors at 1, 2, 4, ... (default 16; quick 4)\n"
               "  --ref-spp N    samples of the reference image (default 256; quick 32)\n"
               "  --no-plots     do not run gnuplot (the .gp scripts are still written)\n");
}

bool parse_size(const std::string& text, std::uint32_t& w, std::uint32_t& h) {
  unsigned long a = 0, b = 0;
  char x = 0, rest = 0;
  if (std::sscanf(text.c_str(), "%lu%c%lu%c", &a, &x, &b, &rest) != 3 || (x != 'x' && x != 'X')) return false;
  if (a == 0 || b == 0 || a > 8192 || b > 8192) return false;
  w = std::uint32_t(a);
  h = std::uint32_t(b);
  return true;
}

/// Parses argv; exits with 2 and one line on stderr on bad input.
Options parse_options(int argc, char** argv) {
  Options o;
  auto fail = [](const std::string& what) {
    std::fprintf(stderr, "study_tradeoffs: %s\n", what.c_str());
    std::exit(2);
  };
  auto number = [&](const std::string& flag, const char* text, long lo, long hi) {
    char* end = nullptr;
    const long v = std::strtol(text, &end, 10);
    if (end == text || *end != 0 || v < lo || v > hi)
      fail(flag + " '" + text + "' is not a number from " + std::to_string(lo) + " to " + std::to_string(hi));
    return v;
  };
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> const char* {
      if (i + 1 >= argc) fail(a + " needs a value");
      return argv[++i];
    };
    if (a == "--help" || a == "-h") {
      usage(stdout);
      std::exit(0);
    } else if (a == "--out") {
      o.out = value();
    } else if (a == "--quick") {
      o.quick = true;
    } else if (a == "--models") {
      o.models_dir = value();
    } else if (a == "--no-models") {
      o.models_dir.clear();
    } else if (a == "--scene") {
      o.scenes.push_back(value());
    } else if (a == "--threads") {
      o.threads = int(number(a, value(), 1, 1024));
    } else if (a == "--reps") {
      o.reps = int(number(a, value(), 1, 100));
    } else if (a == "--size") {
      if (!parse_size(value(), o.width, o.height)) fail("--size is not WxH");
    } else if (a == "--rays") {
      if (!parse_size(value(), o.ray_width, o.ray_height)) fail("--rays is not WxH");
    } else if (a == "--spp") {
      o.spp = std::uint32_t(number(a, value(), 1, 1 << 16));
    } else if (a == "--ref-spp") {
      o.ref_spp = std::uint32_t(number(a, value(), 1, 1 << 20));
    } else if (a == "--no-plots") {
      o.plots = false;
    } else {
      fail("unknown option '" + a + "' (--help lists them)");
    }
  }
  if (o.reps == 0) o.reps = o.quick ? 1 : 3;
  if (o.width == 0) {
    o.width = o.quick ? 40 : 128;
    o.height = o.quick ? 30 : 96;
  }
  if (o.ray_width == 0) {
    o.ray_width = o.quick ? 128 : 512;
    o.ray_height = o.quick ? 96 : 384;
  }
  if (o.spp == 0) o.spp = o.quick ? 4 : 16;
  std::uint32_t p = 1;
  while (2 * p <= o.spp) p *= 2;
  o.spp = p;
  if (o.ref_spp == 0) o.ref_spp = o.quick ? 32 : 256;
  return o;
}

// ---------------------------------------------------------------------------------------
// Settings: the knobs of issue 8, one at a time from the paper's defaults, and presets.

/// One point of the sweep.
struct Setting {
  std::string group;  ///< The knob swept ("default", "morton_bits", ..., "preset").
  std::string name;   ///< Short label in tables and plots.
  ooc::HlbvhBuildConfig build;
  ooc::TriangleTest test = ooc::TriangleTest::watertight;
};

std::string elements_label(std::uint64_t v) {
  if (v >= (1u << 20) && v % (1u << 20) == 0) return std::to_string(v >> 20) + "M";
  if (v >= 1024 && v % 1024 == 0) return std::to_string(v >> 10) + "K";
  return std::to_string(v);
}

std::vector<Setting> make_settings(bool quick) {
  std::vector<Setting> out;
  const ooc::HlbvhBuildConfig paper;  // leaf 1, 20 bits, root bits 20, pages of 16K, threshold = page
  auto add = [&](const std::string& group, const std::string& name, auto&& change,
                 ooc::TriangleTest test = ooc::TriangleTest::watertight) {
    Setting s;
    s.group = group;
    s.name = name;
    s.build = paper;
    change(s.build);
    s.test = test;
    out.push_back(s);
  };
  auto none = [](ooc::HlbvhBuildConfig&) {};
  add("default", "default", none);
  const std::vector<std::uint32_t> morton = quick ? std::vector<std::uint32_t>{10} : std::vector<std::uint32_t>{16, 10};
  for (std::uint32_t b : morton)
    add("morton_bits", "morton=" + std::to_string(b), [b](ooc::HlbvhBuildConfig& c) { c.morton_bits_per_axis = b; });
  add("morton_grid", "grid=centroids",
      [](ooc::HlbvhBuildConfig& c) { c.morton_grid = ooc::MortonGrid::centroid_bounds; });
  const std::vector<std::uint32_t> roots = quick ? std::vector<std::uint32_t>{0} : std::vector<std::uint32_t>{8, 0};
  for (std::uint32_t b : roots)
    add("root_bits", "root=" + std::to_string(b), [b](ooc::HlbvhBuildConfig& c) { c.root_bits = b; });
  const std::vector<std::uint32_t> leaves =
      quick ? std::vector<std::uint32_t>{4} : std::vector<std::uint32_t>{2, 4, 8, 16};
  for (std::uint32_t l : leaves)
    add("leaf", "leaf=" + std::to_string(l), [l](ooc::HlbvhBuildConfig& c) { c.leaf_size = l; });
  // The page also sets the large-root threshold (threshold 0 = the page, §5.2.2).
  const std::vector<std::uint32_t> pages =
      quick ? std::vector<std::uint32_t>{1024} : std::vector<std::uint32_t>{1024, 65536};
  for (std::uint32_t p : pages)
    add("page", "page=" + elements_label(p), [p](ooc::HlbvhBuildConfig& c) { c.page_elements = p; });
  const std::vector<std::uint64_t> thresholds =
      quick ? std::vector<std::uint64_t>{65536} : std::vector<std::uint64_t>{65536, 262144};
  for (std::uint64_t t : thresholds)
    add("threshold", "threshold=" + elements_label(t), [t](ooc::HlbvhBuildConfig& c) { c.large_root_threshold = t; });
  // The in-core quality step of stage 3b: binned SAH inside each large root's treelet.
  const std::vector<std::uint32_t> bins =
      quick ? std::vector<std::uint32_t>{16} : std::vector<std::uint32_t>{8, 16, 32};
  for (std::uint32_t b : bins)
    add("sah_bins", "sah_bins=" + std::to_string(b), [b](ooc::HlbvhBuildConfig& c) { c.treelet_sah_bins = b; });
  // The step over more of the tree: treelets of up to 2^20 triangles (below 1M triangles
  // the whole scene is one treelet, a full binned-SAH tree built by one block).
  if (!quick)
    add("sah_bins", "sah_bins=16,threshold=1M", [](ooc::HlbvhBuildConfig& c) {
      c.treelet_sah_bins = 16;
      c.large_root_threshold = 1u << 20;
    });
  // The top's quality step: the nodes above the treelets by SAH over the treelets
  // (top_sah.hpp), alone and over SAH treelets.
  add("top_sah", "top_sah", [](ooc::HlbvhBuildConfig& c) { c.top_sah = true; });
  if (!quick)
    add("top_sah", "top_sah,sah_bins=16", [](ooc::HlbvhBuildConfig& c) {
      c.top_sah = true;
      c.treelet_sah_bins = 16;
    });
  // SAH down to nodes of N triangles, the radix rule below (treelet_radix_below), with
  // the SAH top: most of the SAH's gain for a fraction of its time (the label names only
  // the knob: the quick run's check splits the CSV on commas).
  const std::vector<std::uint32_t> radix_below =
      quick ? std::vector<std::uint32_t>{64} : std::vector<std::uint32_t>{256, 1024, 2048};
  for (std::uint32_t r : radix_below)
    add("radix_below", "radix_below=" + std::to_string(r), [r](ooc::HlbvhBuildConfig& c) {
      c.top_sah = true;
      c.treelet_sah_bins = 8;
      c.treelet_radix_below = r;
    });
  add("test", "test=fast", none, ooc::TriangleTest::fast);
  // Presets: what a user would set together.
  add(
      "preset", "preview",
      [](ooc::HlbvhBuildConfig& c) {
        c.morton_bits_per_axis = 16;
        c.leaf_size = 4;
      },
      ooc::TriangleTest::fast);
  add("preset", "final", [](ooc::HlbvhBuildConfig& c) {
    c.treelet_sah_bins = 16;
    c.large_root_threshold = 262144;
    c.leaf_size = 4;
  });
  // The same with treelets small enough for 16-bit local indices (at most 65,536
  // vertices a treelet; 256K-triangle treelets need 32-bit ones, about 6 bytes a triangle more).
  add("preset", "final-64K", [](ooc::HlbvhBuildConfig& c) {
    c.treelet_sah_bins = 16;
    c.large_root_threshold = 65536;
    c.leaf_size = 4;
  });
  return out;
}

// ---------------------------------------------------------------------------------------
// Scenes.

struct StudyScene {
  std::string spec;
  std::string label;  ///< e.g. "shelves 1.04M"
  ooc::Scene scene;
  ooc::Camera camera;
};

std::string count_label(std::uint64_t n) {
  char buf[32];
  if (n >= 1000000)
    std::snprintf(buf, sizeof buf, "%.2fM", double(n) * 1e-6);
  else if (n >= 1000)
    std::snprintf(buf, sizeof buf, "%.0fK", double(n) * 1e-3);
  else
    std::snprintf(buf, sizeof buf, "%llu", (unsigned long long)n);
  return buf;
}

StudyScene load_study_scene(const std::string& spec, float aspect) {
  StudyScene s;
  s.spec = spec;
  const ooc::LoadedScene loaded = ooc::load_scene(spec);
  s.scene = loaded.scene;
  std::string base;
  if (spec.rfind("builtin:", 0) == 0) {
    base = spec.substr(8);
    base = base.substr(0, base.find(':'));
  } else {
    base = spec.substr(spec.find_last_of('/') == std::string::npos ? 0 : spec.find_last_of('/') + 1);
    base = base.substr(0, base.find_last_of('.'));
  }
  s.label = base + " " + count_label(s.scene.triangle_count());
  // The camera ooc_trace takes: a built-in scene's own view (inside the room of shelves),
  // else one that frames the bounds.
  s.camera = ooc::frame_scene(s.scene.bounds(), aspect);
  if (loaded.has_view) {
    s.camera.eye = loaded.eye;
    s.camera.target = loaded.target;
    s.camera.up = {0.0f, 1.0f, 0.0f};
    s.camera.fov_y = 60.0f;
  }
  return s;
}

std::vector<std::string> obj_files(const std::string& dir) {
  std::vector<std::string> out;
  DIR* d = opendir(dir.c_str());
  if (d == nullptr) return out;
  while (dirent* e = readdir(d)) {
    const std::string name = e->d_name;
    if (name.size() > 4 && name.compare(name.size() - 4, 4, ".obj") == 0) out.push_back(dir + "/" + name);
  }
  closedir(d);
  std::sort(out.begin(), out.end());
  return out;
}

// ---------------------------------------------------------------------------------------
// Rays, images, errors.

/// Primary rays through the pixel centres of a w x h image.
std::vector<ooc::Ray> primary_rays(const ooc::Camera& camera, std::uint32_t w, std::uint32_t h) {
  const ooc::CameraFrame frame = ooc::make_camera_frame(camera, float(w) / float(h));
  std::vector<ooc::Ray> rays;
  rays.reserve(std::size_t(w) * h);
  for (std::uint32_t y = 0; y < h; ++y)
    for (std::uint32_t x = 0; x < w; ++x) rays.push_back(frame.ray((float(x) + 0.5f) / float(w), (float(y) + 0.5f) / float(h)));
  return rays;
}

/// Root mean square difference of two linear images over every channel.
double rmse(const ooc::Image& a, const ooc::Image& b) {
  double sum = 0.0;
  for (std::size_t i = 0; i < a.rgb.size(); ++i) {
    const double d = double(a.rgb[i]) - double(b.rgb[i]);
    sum += d * d;
  }
  return a.rgb.empty() ? 0.0 : std::sqrt(sum / double(a.rgb.size()));
}

// ---------------------------------------------------------------------------------------
// Measurements.

/// One row of the table.
struct Row {
  std::string scene;
  std::uint64_t triangles = 0;
  std::string group, name;
  bool embree = false;
  std::uint32_t morton_bits = 0, root_bits = 0, root_bits_used = 0, leaf = 0, page = 0, sah_bins = 0;
  std::uint64_t threshold = 0, treelets = 0;
  std::string test;
  double build_s = 0, build_s_min = 0, build_mtris = 0, sah = 0, sah_x_medium = 0, rate_x_medium = 0, bytes_per_tri = 0;
  int valid = -1;  // 1 valid, 0 not, -1 not checked (Embree)
  double trace_mrays = 0, agree = 0, render_s = 0;
  // Ratios to the paper's defaults measured alternately with them (see Baseline): build
  // time, traversal rate and frame time over the default's from the same minutes.
  double build_x_default = 1, trace_x_default = 1, frame_x_default = 1;
  std::uint64_t nonfinite = 0;
  std::vector<double> rmse;          // at 1, 2, 4, ... spp
  std::vector<double> render_time;   // cumulative render seconds at those spp
};

/// A closest-hit tracer behind a std::function (the path tracer takes any `trace`).
struct FunctionTracer {
  std::function<void(const ooc::Ray*, ooc::Hit*, std::uint64_t)> fn;
  void trace(const ooc::Ray* rays, ooc::Hit* hits, std::uint64_t n) { fn(rays, hits, n); }
};

/// The paper's defaults, kept alive for a whole scene: every other row times its traversal
/// and its frames alternately with the default's, and reports the ratio of each pair's
/// (median over pairs) beside its own figure. On a shared machine the load changes from
/// minute to minute; a ratio of two runs a few milliseconds apart is what stays.
struct Baseline {
  FunctionTracer tracer;
  std::unique_ptr<ooc::PathTracer<Device>> renderer;
};

/// Renders `spp` frames through `tracer` and records the error against `reference` after
/// 1, 2, 4, ... frames. The time a frame is the median over the frames (every frame does
/// the same work with other random numbers, so the median resists a busy machine's
/// bursts), and the render time at k samples is k of them. With a baseline, each frame
/// follows one of the baseline's.
template <class Tracer>
void measure_render(Device& device, const StudyScene& s, const Options& o, const ooc::Image& reference, Tracer& tracer,
                    Row& row, Baseline* base) {
  ooc::PathTracerConfig config;
  config.width = o.width;
  config.height = o.height;
  ooc::PathTracer<Device> pt(device, s.camera, config);
  std::vector<double> frame_seconds, ratios;
  for (std::uint32_t f = 1; f <= o.spp; ++f) {
    const double before = base != nullptr ? base->renderer->render_frame(base->tracer).seconds : 0.0;
    frame_seconds.push_back(pt.render_frame(tracer).seconds);
    if (base != nullptr) ratios.push_back(frame_seconds.back() / before);
    if ((f & (f - 1)) == 0) {
      const ooc::Image image = pt.image();
      row.rmse.push_back(rmse(image, reference));
      if (f == o.spp) row.nonfinite = ooc::nonfinite_pixel_count(image);
    }
  }
  row.render_s = median(frame_seconds);
  row.frame_x_default = base != nullptr ? median(ratios) : 1.0;
  for (std::uint32_t k = 1; k <= o.spp; k *= 2) row.render_time.push_back(double(k) * row.render_s);
}

/// Median rate (rays/s) of `reps` traces of `rays` after one untimed trace into `row`, and
/// with a baseline the median ratio to the baseline's rate, each trace right after one of
/// the baseline's; hits of the last trace in `hits`.
template <class Trace>
void measure_trace(const std::vector<ooc::Ray>& rays, std::vector<ooc::Hit>& hits, int reps, Trace&& trace,
                   Baseline* base, Row& row) {
  hits.assign(rays.size(), ooc::Hit{});
  std::vector<ooc::Hit> base_hits(base != nullptr ? rays.size() : 0);
  trace(rays.data(), hits.data(), rays.size());
  std::vector<double> rates, ratios;
  for (int r = 0; r < reps; ++r) {
    double before = 0.0;
    if (base != nullptr) {
      const auto start = clock_type::now();
      base->tracer.trace(rays.data(), base_hits.data(), rays.size());
      before = seconds_since(start);
    }
    const auto start = clock_type::now();
    trace(rays.data(), hits.data(), rays.size());
    const double t = seconds_since(start);
    rates.push_back(double(rays.size()) / t);
    if (base != nullptr) ratios.push_back(before / t);
  }
  row.trace_mrays = 1e-6 * median(rates);
  row.trace_x_default = base != nullptr ? median(ratios) : 1.0;
}

double agreement(const std::vector<ooc::Hit>& a, const std::vector<ooc::Hit>& b) {
  if (a.empty()) return 1.0;
  std::uint64_t same = 0;
  for (std::size_t i = 0; i < a.size(); ++i) same += a[i].triangle == b[i].triangle ? 1 : 0;
  return double(same) / double(a.size());
}

const char* quality_name(RTCBuildQuality q) {
  return q == RTC_BUILD_QUALITY_LOW ? "LOW" : q == RTC_BUILD_QUALITY_MEDIUM ? "MEDIUM" : "HIGH";
}

/// Everything measured on one scene.
std::vector<Row> study_scene(const StudyScene& s, const std::vector<Setting>& settings, const Options& o) {
  std::vector<Row> rows;
  const std::uint64_t n = s.scene.triangle_count();
  ooc::CpuSimtOptions device_options;
  device_options.threads = o.threads;
  Device device(device_options);
  ooc_test::EmbreeDevice embree_device("threads=" + std::to_string(o.threads));
  const auto scene_start = clock_type::now();

  // Rays: primary through the pixel centres, traced by Embree; diffuse bounces from the hits.
  std::vector<ooc::Ray> rays;
  std::vector<ooc::Hit> embree_hits;
  ooc::Image reference;
  std::unique_ptr<ooc_test::EmbreeTracer> high = std::make_unique<ooc_test::EmbreeTracer>(s.scene, o.threads);
  {
    const std::vector<ooc::Ray> primary = primary_rays(s.camera, o.ray_width, o.ray_height);
    std::vector<ooc::Hit> hits(primary.size());
    high->trace(primary.data(), hits.data(), primary.size());
    const ooc::Aabb& b = s.scene.bounds();
    const float extent = std::fmax(std::fmax(b.hi.x - b.lo.x, b.hi.y - b.lo.y), b.hi.z - b.lo.z);
    rays = ooc_bench::bounce_rays(primary, hits, 1e-4f * extent);
    embree_hits.resize(rays.size());
    high->trace(rays.data(), embree_hits.data(), rays.size());
    // The reference: Embree HIGH, another seed (independent samples), many of them.
    ooc::PathTracerConfig config;
    config.width = o.width;
    config.height = o.height;
    config.spp = o.ref_spp;
    config.seed = 0x0123456789ABCDEFull;
    ooc::PathTracer<Device> pt(device, s.camera, config);
    const auto start = clock_type::now();
    pt.render(*high);
    reference = pt.image();
    std::printf("  %zu bounce rays; reference %ux%u at %u spp through Embree HIGH in %.1f s\n", rays.size(), o.width,
                o.height, o.ref_spp, seconds_since(start));
  }

  // Embree's SAH at every leaf size a setting uses (MEDIUM: the normaliser), LOW and HIGH at 1 and 4.
  std::vector<ooc::Aabb> boxes(n);
  {
    const ooc::TriangleView view = s.scene.view();
    for (std::uint64_t t = 0; t < n; ++t) boxes[t] = view.triangle_bounds(t);
  }
  std::map<std::pair<int, std::uint32_t>, double> embree_sah;
  auto sah_of = [&](RTCBuildQuality q, std::uint32_t leaf) {
    const auto key = std::make_pair(int(q), leaf);
    auto it = embree_sah.find(key);
    if (it != embree_sah.end()) return it->second;
    ooc_test::EmbreeTree et = ooc_test::build_embree_tree(embree_device.get(), boxes.data(), n, q, leaf);
    ooc::refit_tree_boxes(et.tree, [&](std::uint64_t i) { return boxes[et.order[i]]; });
    return embree_sah[key] = ooc::sah_cost(et.tree);
  };
  // The baseline: the paper's defaults (settings[0]), built through the arena every build
  // of this scene uses (which it also warms), traced in-core, rendered, for the whole scene.
  // One arena for every build: 8x the scene's bytes holds the scene, the sort and stages
  // 1-2 in one piece (bench_build's "everything"), and at least 256 MiB so that stage 1's
  // descriptor at 20 bits fits and the root-bits knob means what it says.
  const std::uint64_t arena_bytes = std::max<std::uint64_t>(8 * s.scene.bytes(), std::uint64_t(256) << 20);
  ooc::DeviceArena<Device> arena(device, arena_bytes);
  // The in-core device tracer: a slot for every treelet, all preloaded; room beside the
  // slots for the top nodes and a batch of the rays (as bench_trace sizes it).
  // (The tracer walks the 8-wide form of h: its bytes size the pool.)
  auto tracer_arena_bytes = [](const ooc::WideHlbvh& h) {
    return ooc::HlbvhTracer<Device>::everything_bytes(h) + h.structure_bytes() / 8 + (std::uint64_t(96) << 20);
  };
  const ooc::WideHlbvh base_h = ooc::widen_hlbvh(ooc::build_hlbvh(arena, s.scene, settings.front().build));
  ooc::DeviceArena<Device> base_arena(device, tracer_arena_bytes(base_h));
  ooc::TracerConfig base_config;
  base_config.triangle_test = settings.front().test;
  ooc::HlbvhTracer<Device> base_tracer(base_arena, base_h, base_config);
  Baseline baseline;
  baseline.tracer.fn = [&](const ooc::Ray* r, ooc::Hit* h, std::uint64_t k) { base_tracer.trace(r, h, k); };
  {
    ooc::PathTracerConfig config;
    config.width = o.width;
    config.height = o.height;
    baseline.renderer = std::make_unique<ooc::PathTracer<Device>>(device, s.camera, config);
    baseline.renderer->render_frame(baseline.tracer);  // warm
  }

  // Build times are taken in rounds over every builder (round r times each once), here
  // and for our settings below: on a shared machine the load drifts, and interleaving
  // spreads it over all of them alike instead of favouring whoever ran in a quiet minute.
  // Each round of Embree's commits also builds the baseline once, so that Embree's times
  // are known in units of the default build from the same seconds (`build_x_default`),
  // and every setting's rate over Embree MEDIUM's is the product of two such paired ratios.
  const RTCBuildQuality qualities[3] = {RTC_BUILD_QUALITY_LOW, RTC_BUILD_QUALITY_MEDIUM, RTC_BUILD_QUALITY_HIGH};
  std::vector<double> commit_times[3], commit_x_default[3];
  for (int r = 0; r < o.reps + 1; ++r) {  // round 0 warms Embree's allocator, untimed
    const auto base_start = clock_type::now();
    { const ooc::Hlbvh h = ooc::build_hlbvh(arena, s.scene, settings.front().build); }
    const double base_seconds = seconds_since(base_start);
    for (int qi = 0; qi < 3; ++qi) {
      ooc_test::EmbreeScene scene(embree_device.get(), s.scene.view(), qualities[qi]);
      const auto start = clock_type::now();
      scene.commit();
      const double t = seconds_since(start);
      if (r > 0) {
        commit_times[qi].push_back(t);
        commit_x_default[qi].push_back(t / base_seconds);
      }
    }
  }
  const double medium_x_default = median(commit_x_default[1]);
  for (int qi = 0; qi < 3; ++qi) {
    const RTCBuildQuality q = qualities[qi];
    Row row;
    row.scene = s.label;
    row.triangles = n;
    row.group = "embree";
    row.name = std::string("embree ") + quality_name(q);
    row.embree = true;
    row.test = "embree";
    row.build_s = median(commit_times[qi]);
    row.build_s_min = *std::min_element(commit_times[qi].begin(), commit_times[qi].end());
    row.build_mtris = double(n) / row.build_s * 1e-6;
    row.build_x_default = median(commit_x_default[qi]);
    // Traversal and render through Embree's own tree of this quality.
    ooc_test::EmbreeTracer tracer(s.scene, o.threads, q);
    std::vector<ooc::Hit> hits;
    measure_trace(
        rays, hits, o.reps, [&](const ooc::Ray* r, ooc::Hit* h, std::uint64_t k) { tracer.trace(r, h, k); }, &baseline,
        row);
    row.agree = agreement(hits, embree_hits);
    measure_render(device, s, o, reference, tracer, row, &baseline);
    for (std::uint32_t leaf : {1u, 4u}) {
      Row r = row;
      r.leaf = leaf;
      r.name = row.name + (leaf == 1 ? "" : " leaf<=4");
      r.sah = sah_of(q, leaf);
      rows.push_back(r);
    }
  }
  for (Row& r : rows) {
    r.sah_x_medium = r.sah / sah_of(RTC_BUILD_QUALITY_MEDIUM, r.leaf);
    r.rate_x_medium = medium_x_default / r.build_x_default;
  }

  // Our settings: first each setting's tree (an untimed build), its figures, traversal and
  // render, against the baseline; then the timed builds, in rounds.
  const std::size_t first_row = rows.size();
  for (std::size_t si = 0; si < settings.size(); ++si) {
    const Setting& setting = settings[si];
    Baseline* base = si == 0 ? nullptr : &baseline;  // the default is the baseline
    Row row;
    row.scene = s.label;
    row.triangles = n;
    row.group = setting.group;
    row.name = setting.name;
    row.morton_bits = setting.build.morton_bits_per_axis;
    row.root_bits = setting.build.root_bits;
    row.leaf = setting.build.leaf_size;
    row.page = setting.build.page_elements;
    row.sah_bins = setting.build.treelet_sah_bins;
    row.test = setting.test == ooc::TriangleTest::watertight ? "watertight" : "fast";
    ooc::HlbvhBuildStats stats;
    const ooc::Hlbvh h = ooc::build_hlbvh(arena, s.scene, setting.build, &stats);
    row.threshold = stats.threshold;
    row.root_bits_used = stats.root_bits;
    row.treelets = h.treelets.size();
    const ooc::BvhTree tree = ooc::hlbvh_canonical_tree(h);
    row.sah = ooc::sah_cost(tree);
    row.sah_x_medium = row.sah / sah_of(RTC_BUILD_QUALITY_MEDIUM, row.leaf);
    row.bytes_per_tri = double(h.structure_bytes()) / double(n);
    {
      const ooc::TriangleView view = s.scene.view();
      const std::uint32_t* ids = h.triangle_ids.data();
      ooc::ValidateOptions vo;
      vo.leaf_size = setting.build.leaf_size;
      vo.tight_boxes = true;
      row.valid = ooc::validate_tree(tree, [&](std::uint64_t i) { return view.triangle_bounds(ids[i]); }, vo).ok() ? 1 : 0;
    }
    const ooc::WideHlbvh wide = ooc::widen_hlbvh(h);
    ooc::DeviceArena<Device> trace_arena(device, tracer_arena_bytes(wide));
    ooc::TracerConfig tc;
    tc.triangle_test = setting.test;
    ooc::HlbvhTracer<Device> tracer(trace_arena, wide, tc);
    std::vector<ooc::Hit> hits;
    measure_trace(
        rays, hits, o.reps, [&](const ooc::Ray* r, ooc::Hit* hh, std::uint64_t k) { tracer.trace(r, hh, k); }, base,
        row);
    row.agree = agreement(hits, embree_hits);
    measure_render(device, s, o, reference, tracer, row, base);
    rows.push_back(row);
  }
  std::vector<std::vector<double>> build_times(settings.size());
  for (int r = 0; r < o.reps; ++r)
    for (std::size_t i = 0; i < settings.size(); ++i) {
      const auto start = clock_type::now();
      const ooc::Hlbvh h = ooc::build_hlbvh(arena, s.scene, settings[i].build);
      build_times[i].push_back(seconds_since(start));
    }
  for (std::size_t i = 0; i < settings.size(); ++i) {
    Row& row = rows[first_row + i];
    row.build_s = median(build_times[i]);
    row.build_s_min = *std::min_element(build_times[i].begin(), build_times[i].end());
    row.build_mtris = double(n) / row.build_s * 1e-6;
    std::vector<double> ratios;  // this setting's time over the default's, round by round
    for (int r = 0; r < o.reps; ++r) ratios.push_back(build_times[i][r] / build_times[0][r]);
    row.build_x_default = median(ratios);
    row.rate_x_medium = medium_x_default / row.build_x_default;
    std::printf("  %-16s build %7.4f s (%.2fx default) %6.2f Mtris/s  SAH %7.3f (%.3fx MEDIUM) %5.1f B/tri  "
                "%6.3f Mrays/s (%.2fx)  %.4f s/frame (%.2fx)  RMSE@%u %.4g%s\n",
                row.name.c_str(), row.build_s, row.build_x_default, row.build_mtris, row.sah, row.sah_x_medium,
                row.bytes_per_tri, row.trace_mrays, row.trace_x_default, row.render_s, row.frame_x_default, o.spp,
                row.rmse.back(), row.valid == 1 ? "" : "  INVALID");
  }
  for (const Row& r : rows)
    if (r.embree)
      std::printf("  %-16s commit %7.4f s %6.2f Mtris/s  SAH %7.3f (leaf<=%u)  %6.3f Mrays/s (%.2fx default)  "
                  "%.4f s/frame (%.2fx)  RMSE@%u %.4g\n",
                  r.name.c_str(), r.build_s, r.build_mtris, r.sah, r.leaf, r.trace_mrays, r.trace_x_default, r.render_s,
                  r.frame_x_default, o.spp, r.rmse.back());
  std::printf("  (scene done in %.1f s)\n", seconds_since(scene_start));
  return rows;
}

// ---------------------------------------------------------------------------------------
// Output.

std::string fmt(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, v);
  return buf;
}

void write_csv(const std::string& path, const std::vector<Row>& rows, const Options& o) {
  std::ofstream out(path);
  out << "scene,triangles,group,setting,morton_bits,root_bits,root_bits_used,leaf,page,threshold,sah_bins,test,"
         "treelets,build_s,build_s_min,build_x_default,build_mtris,rate_x_medium,sah,sah_x_medium,bytes_per_tri,valid,"
         "trace_mrays,trace_x_default,agree_embree,render_s_per_frame,frame_x_default,nonfinite_pixels";
  for (std::uint32_t k = 1; k <= o.spp; k *= 2) out << ",rmse_" << k << "spp";
  for (std::uint32_t k = 1; k <= o.spp; k *= 2) out << ",render_s_" << k << "spp";
  out << "\n";
  for (const Row& r : rows) {
    out << '"' << r.scene << "\"," << r.triangles << ',' << r.group << ",\"" << r.name << "\",";
    if (r.embree)
      out << ",,," << r.leaf << ",,,,embree,,";
    else
      out << r.morton_bits << ',' << r.root_bits << ',' << r.root_bits_used << ',' << r.leaf << ',' << r.page << ','
          << r.threshold << ',' << r.sah_bins << ',' << r.test << ',' << r.treelets << ',';
    out << fmt("%.6g", r.build_s) << ',' << fmt("%.6g", r.build_s_min) << ',' << fmt("%.4g", r.build_x_default) << ','
        << fmt("%.6g", r.build_mtris) << ',' << fmt("%.4g", r.rate_x_medium) << ','
        << fmt("%.6g", r.sah) << ',' << fmt("%.4g", r.sah_x_medium) << ',';
    if (r.embree)
      out << ",,";
    else
      out << fmt("%.4g", r.bytes_per_tri) << ',' << r.valid << ',';
    out << fmt("%.5g", r.trace_mrays) << ',' << fmt("%.4g", r.trace_x_default) << ',' << fmt("%.6f", r.agree) << ','
        << fmt("%.5g", r.render_s) << ',' << fmt("%.4g", r.frame_x_default) << ',' << r.nonfinite;
    for (double e : r.rmse) out << ',' << fmt("%.5g", e);
    for (double t : r.render_time) out << ',' << fmt("%.5g", t);
    out << "\n";
  }
  if (!out) throw std::runtime_error("cannot write " + path);
}

void write_markdown(const std::string& path, const std::vector<Row>& rows, const Options& o,
                    const std::string& machine) {
  std::ofstream out(path);
  out << "<!-- written by study_tradeoffs; " << machine << " -->\n";
  std::vector<std::string> scenes;
  for (const Row& r : rows)
    if (std::find(scenes.begin(), scenes.end(), r.scene) == scenes.end()) scenes.push_back(r.scene);
  // The summary: one line a scene, relative to Embree MEDIUM.
  out << "\n| scene | triangles | default: SAH x MEDIUM | default: rate x MEDIUM | preview: SAH, rate x MEDIUM | "
         "final: SAH, rate x MEDIUM | least SAH above MEDIUM's rate | target |\n"
         "| --- | --- | --- | --- | --- | --- | --- | --- |\n";
  for (const std::string& scene : scenes) {
    const Row *def = nullptr, *preview = nullptr, *final_row = nullptr, *best = nullptr;
    std::uint64_t triangles = 0;
    for (const Row& r : rows) {
      if (r.scene != scene) continue;
      triangles = r.triangles;
      if (r.embree) continue;
      if (r.name == "default") def = &r;
      if (r.name == "preview") preview = &r;
      if (r.name == "final") final_row = &r;
      if (r.rate_x_medium > 1.0 && (best == nullptr || r.sah_x_medium < best->sah_x_medium)) best = &r;
    }
    auto pair = [](const Row* r) {
      return r == nullptr ? std::string("") : fmt("%.3f", r->sah_x_medium) + ", " + fmt("%.2f", r->rate_x_medium);
    };
    out << "| " << scene << " | " << triangles << " | " << (def ? fmt("%.3f", def->sah_x_medium) : "") << " | "
        << (def ? fmt("%.2f", def->rate_x_medium) : "") << " | " << pair(preview) << " | " << pair(final_row) << " | "
        << (best ? best->name + ": " + pair(best) : std::string("none")) << " | "
        << (best && best->sah_x_medium <= 1.05 ? "met" : "not met") << " |\n";
  }
  for (const std::string& scene : scenes) {
    out << "\n### " << scene << "\n\n";
    out << "| setting | build s | build x default | Mtris/s | rate x MEDIUM | SAH | SAH x MEDIUM | B/tri | Mrays/s | "
           "Mrays/s x default | agree | s/frame | frame x default | RMSE 1 spp | RMSE "
        << o.spp << " spp |\n";
    out << "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
    const Row* best = nullptr;
    for (const Row& r : rows) {
      if (r.scene != scene) continue;
      out << "| " << r.name << (r.valid == 0 ? " (INVALID)" : "") << " | " << fmt("%.4f", r.build_s) << " | "
          << fmt("%.2f", r.build_x_default) << " | " << fmt("%.2f", r.build_mtris) << " | "
          << fmt("%.2f", r.rate_x_medium) << " | " << fmt("%.2f", r.sah) << " | " << fmt("%.3f", r.sah_x_medium)
          << " | " << (r.embree ? std::string("") : fmt("%.1f", r.bytes_per_tri)) << " | "
          << fmt("%.2f", r.trace_mrays) << " | " << fmt("%.2f", r.trace_x_default) << " | " << fmt("%.4f", r.agree)
          << " | " << fmt("%.4f", r.render_s) << " | " << fmt("%.2f", r.frame_x_default) << " | "
          << fmt("%.4f", r.rmse.front()) << " | " << fmt("%.4f", r.rmse.back()) << " |\n";
      if (!r.embree && r.rate_x_medium > 1.0 && (best == nullptr || r.sah_x_medium < best->sah_x_medium)) best = &r;
    }
    out << "\n";
    if (best != nullptr)
      out << "Issue 8's target (SAH within 1.05x of Embree MEDIUM's at a build rate above MEDIUM's): best setting "
             "faster than MEDIUM is **"
          << best->name << "**, SAH " << fmt("%.3f", best->sah_x_medium) << "x MEDIUM's at "
          << fmt("%.2f", best->rate_x_medium) << "x its rate: " << (best->sah_x_medium <= 1.05 ? "met" : "not met")
          << ".\n";
    else
      out << "Issue 8's target: no setting builds faster than Embree MEDIUM here: not met.\n";
  }
  if (!out) throw std::runtime_error("cannot write " + path);
}

std::string quoted(const std::string& s) { return "\"" + s + "\""; }

/// The gnuplot data and scripts; runs gnuplot when asked and present. Returns what happened.
std::string write_plots(const std::string& dir, const std::vector<Row>& rows, const Options& o) {
  if (rows.empty()) return "no rows, no plots";
  const std::string main_scene = rows.front().scene;
  // 1. SAH against build rate on the main scene: our settings by leaf size class, Embree apart.
  {
    std::ofstream d(dir + "/sah_main.dat");
    d << "# setting build_mtris sah\n";
    for (int block = 0; block < 4; ++block) {
      // 0: ours at leaf 1, 1: ours at larger leaves, 2: Embree leaf 1, 3: Embree leaf <= 4
      for (const Row& r : rows) {
        if (r.scene != main_scene) continue;
        const int b = r.embree ? (r.leaf == 1 ? 2 : 3) : (r.leaf == 1 ? 0 : 1);
        if (b == block) d << quoted(r.name) << ' ' << r.build_mtris << ' ' << r.sah << "\n";
      }
      d << "\n\n";
    }
    std::ofstream g(dir + "/sah_vs_build.gp");
    g << "set terminal pngcairo noenhanced size 1100,750 font \",11\"\n"
         "set output \"tradeoffs_sah_vs_build.png\"\n"
         "set title \"SAH cost against build rate: "
      << main_scene << ", " << o.threads
      << " threads\\n(ooc: build_hlbvh, triangles to layout; Embree: rtcCommitScene rate, SAH of its rtcBuildBVH "
         "tree)\"\n"
         "set xlabel \"build rate, Mtris/s (log scale)\"\n"
         "set ylabel \"SAH cost (inner node 1, triangle 1, areas over the root's)\"\n"
         "set logscale x\nset grid\nset key outside bottom center horizontal\n"
         "plot \"sah_main.dat\" index 0 using 2:3 with points pt 7 ps 1.3 lc rgb \"#1f77b4\" title \"ooc, leaf 1\", \\\n"
         "     \"\" index 0 using 2:3:1 with labels left offset 0.6,0.4 font \",8\" notitle, \\\n"
         "     \"\" index 1 using 2:3 with points pt 9 ps 1.5 lc rgb \"#2ca02c\" title \"ooc, larger leaves\", \\\n"
         "     \"\" index 1 using 2:3:1 with labels left offset 0.6,-0.4 font \",8\" notitle, \\\n"
         "     \"\" index 2 using 2:3 with points pt 5 ps 2 lc rgb \"#d62728\" title \"Embree LOW/MEDIUM/HIGH, leaf 1\", \\\n"
         "     \"\" index 2 using 2:3:1 with labels right offset -0.8,0.4 font \",9\" tc rgb \"#d62728\" notitle, \\\n"
         "     \"\" index 3 using 2:3 with points pt 4 ps 2 lc rgb \"#d62728\" title \"Embree, leaf <= 4\", \\\n"
         "     \"\" index 3 using 2:3:1 with labels right offset -0.8,-0.4 font \",9\" tc rgb \"#d62728\" notitle\n";
  }
  // 2. Every scene, relative to Embree MEDIUM: the target is the box x > 1, y <= 1.05.
  {
    std::ofstream d(dir + "/sah_all.dat");
    std::vector<std::string> scenes;
    for (const Row& r : rows)
      if (std::find(scenes.begin(), scenes.end(), r.scene) == scenes.end()) scenes.push_back(r.scene);
    for (const std::string& scene : scenes) {
      d << "# " << scene << "\n";
      for (const Row& r : rows)
        if (r.scene == scene && !r.embree) d << quoted(r.name) << ' ' << r.rate_x_medium << ' ' << r.sah_x_medium << "\n";
      d << "\n\n";
    }
    std::ofstream g(dir + "/sah_all.gp");
    g << "set terminal pngcairo noenhanced size 1100,750 font \",11\"\n"
         "set output \"tradeoffs_sah_vs_build_all.png\"\n"
         "set title \"Every scene and setting relative to Embree MEDIUM (SAH at the same leaf size)\\nissue 8's "
         "target: right of x = 1 and below y = 1.05\"\n"
         "set xlabel \"build rate / Embree MEDIUM's rtcCommitScene rate (log scale)\"\n"
         "set ylabel \"SAH / Embree MEDIUM's SAH\"\n"
         "set logscale x\nset grid\nset key outside right\n"
         "set arrow from 1, graph 0 to 1, graph 1 nohead dt 2 lc rgb \"black\"\n"
         "set arrow from graph 0, first 1.05 to graph 1, first 1.05 nohead dt 2 lc rgb \"black\"\n"
         "plot ";
    // gnuplot's own colours repeat after 8: one of 12 a scene, and a point type beside it.
    static const char* colours[12] = {"#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
                                      "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#000000", "#aec7e8"};
    for (std::size_t i = 0; i < scenes.size(); ++i)
      g << (i == 0 ? "" : ", \\\n     ") << "\"sah_all.dat\" index " << i << " using 2:3 with points pt " << (5 + int(i) % 8)
        << " ps 1.3 lc rgb \"" << colours[i % 12] << "\" title " << quoted(scenes[i]);
    g << "\n";
  }
  // 3-4. Error against render time and against samples, main scene, a few settings.
  {
    const std::vector<std::string> shown = {"default", "preview", "final", "test=fast", "leaf=4", "leaf=16",
                                            "morton=10", "sah_bins=16", "embree HIGH"};
    // Render time at k samples: k frames of the default's median frame times the row's
    // paired frame-time ratio to the default, so that every curve is placed by the ratios
    // measured seconds apart rather than by its own minutes of a shared machine's load.
    double default_frame = 0.0;
    for (const Row& r : rows)
      if (r.scene == main_scene && r.name == "default") default_frame = r.render_s;
    std::ofstream d(dir + "/rmse_main.dat");
    std::vector<std::string> titles;
    for (const std::string& name : shown)
      for (const Row& r : rows)
        if (r.scene == main_scene && r.name == name && (!r.embree || r.leaf == 1)) {
          d << "# " << name << "\n# spp render_s rmse\n";
          for (std::size_t k = 0; k < r.rmse.size(); ++k)
            d << (1u << k) << ' ' << double(1u << k) * default_frame * r.frame_x_default << ' ' << r.rmse[k] << "\n";
          d << "\n\n";
          titles.push_back(name);
        }
    const double floor = [&] {
      for (const Row& r : rows)
        if (r.scene == main_scene && r.name == "default") return r.rmse.front() / std::sqrt(double(o.ref_spp));
      return 0.0;
    }();
    for (int which = 0; which < 2; ++which) {
      std::ofstream g(dir + (which == 0 ? "/rmse_vs_time.gp" : "/rmse_vs_spp.gp"));
      g << "set terminal pngcairo noenhanced size 1000,700 font \",11\"\n"
           "set output \""
        << (which == 0 ? "tradeoffs_rmse_vs_time.png" : "tradeoffs_rmse_vs_spp.png")
        << "\"\n"
           "set title \"Image error against "
        << (which == 0 ? "render time" : "samples per pixel") << ": " << main_scene << ", " << o.width << "x"
        << o.height << ", reference " << o.ref_spp
        << " spp through Embree\"\n"
           "set xlabel \""
        << (which == 0 ? "render seconds: spp x the default's median frame x the row's paired frame-time ratio (build not included)" : "samples per pixel")
        << "\"\nset ylabel \"RMSE of the linear image\"\n"
           "set logscale xy\nset grid\nset key outside right\n"
        << (which == 1 ? "set xrange [1:" + std::to_string(o.spp) + "]\n" : std::string())
        << "plot ";
      for (std::size_t i = 0; i < titles.size(); ++i)
        g << (i == 0 ? "" : ", \\\n     ") << "\"rmse_main.dat\" index " << i << " using " << (which == 0 ? 2 : 1)
          << ":3 with linespoints lw 2 pt " << (5 + int(i)) << " title " << quoted(titles[i]);
      if (which == 1 && !titles.empty()) {
        double first = 0;
        for (const Row& r : rows)
          if (r.scene == main_scene && r.name == "default") first = r.rmse.front();
        g << ", \\\n     " << first << "/sqrt(x) with lines dt 2 lc rgb \"gray\" title \"1/sqrt(spp)\"";
      }
      if (floor > 0) g << ", \\\n     " << floor << " with lines dt 3 lc rgb \"black\" title \"reference noise (est.)\"";
      g << "\n";
    }
  }
  if (!o.plots) return "plots skipped (--no-plots); the .gp scripts are in " + dir;
  if (std::system("command -v gnuplot > /dev/null 2>&1") != 0)
    return "gnuplot not found: plots skipped (scripts/install-deps.sh installs gnuplot-nox); the .gp scripts are in " +
           dir;
  std::string failed;
  for (const char* script : {"sah_vs_build.gp", "sah_all.gp", "rmse_vs_time.gp", "rmse_vs_spp.gp"}) {
    const std::string cmd = "cd '" + dir + "' && gnuplot " + script;
    if (std::system(cmd.c_str()) != 0) failed += std::string(" ") + script;
  }
  if (!failed.empty()) throw std::runtime_error("gnuplot failed on" + failed);
  return "plots written: tradeoffs_sah_vs_build.png, tradeoffs_sah_vs_build_all.png, tradeoffs_rmse_vs_time.png, "
         "tradeoffs_rmse_vs_spp.png";
}

std::string machine_line(const Options& o) {
  std::string cpu = "unknown CPU";
  std::ifstream info("/proc/cpuinfo");
  std::string line;
  while (std::getline(info, line))
    if (line.rfind("model name", 0) == 0) {
      cpu = line.substr(line.find(':') + 2);
      break;
    }
  double load = -1;
  std::ifstream la("/proc/loadavg");
  la >> load;
  const std::time_t now = std::time(nullptr);
  char date[64];
  std::strftime(date, sizeof date, "%Y-%m-%d %H:%M UTC", std::gmtime(&now));
  return std::string(date) + ", " + cpu + ", " + std::to_string(omp_get_num_procs()) + " cores, " +
         std::to_string(o.threads) + " threads, OMP_WAIT_POLICY=" +
         (std::getenv("OMP_WAIT_POLICY") ? std::getenv("OMP_WAIT_POLICY") : "unset") + ", load average " + fmt("%.2f", load) + " at the start" +
         (o.quick ? ", --quick" : "");
}

}  // namespace

int main(int argc, char** argv) {
  // OpenMP threads that spin while they wait take the cores from Embree's TBB workers, from
  // each other's next launch and from anything else on a shared machine (on the 2-core
  // machine, measured: builds 2-3x and traversal 2x slower, and far noisier, than with
  // sleeping waits). libgomp reads OMP_WAIT_POLICY when it loads, before main, so when
  // it is unset the program runs itself again with it set to passive. Results do not change.
  if (std::getenv("OMP_WAIT_POLICY") == nullptr) {
    setenv("OMP_WAIT_POLICY", "passive", 1);
    char self[4096];
    const ssize_t len = readlink("/proc/self/exe", self, sizeof self - 1);
    if (len > 0) {
      self[len] = 0;
      execv(self, argv);  // by its own path, so that the process keeps its name
    }
    // execv returned: go on with the default policy.
  }
  const Options o = parse_options(argc, argv);
  try {
    if (mkdir(o.out.c_str(), 0755) != 0 && errno != EEXIST) throw std::runtime_error("cannot make " + o.out);
    std::vector<std::string> specs = o.scenes;
    if (specs.empty()) {
      if (o.quick)
        specs = {std::string(OOC_DATA_DIR) + "/stanford-bunny.obj", "builtin:soup:triangles=20000:size=0.03"};
      else
        specs = {"builtin:shelves", "builtin:shelves:copies=58", "builtin:soup"};
    }
    if (!o.models_dir.empty() && !o.quick)
      for (const std::string& f : obj_files(o.models_dir)) specs.push_back(f);
    const std::vector<Setting> settings = make_settings(o.quick);
    const std::string machine = machine_line(o);
    std::printf("study_tradeoffs: %zu scenes x %zu settings + Embree LOW/MEDIUM/HIGH; %s\n", specs.size(),
                settings.size(), machine.c_str());
    const auto start = clock_type::now();
    std::vector<Row> rows;
    for (const std::string& spec : specs) {
      const StudyScene s = load_study_scene(spec, float(o.width) / float(o.height));
      std::printf("%s (%s): %llu triangles\n", s.label.c_str(), spec.c_str(),
                  (unsigned long long)s.scene.triangle_count());
      std::fflush(stdout);
      const std::vector<Row> r = study_scene(s, settings, o);
      rows.insert(rows.end(), r.begin(), r.end());
    }
    write_csv(o.out + "/tradeoffs.csv", rows, o);
    write_markdown(o.out + "/tradeoffs.md", rows, o, machine);
    const std::string plots = write_plots(o.out, rows, o);
    std::printf("wrote %s/tradeoffs.csv and tradeoffs.md; %s; %.1f s in all\n", o.out.c_str(), plots.c_str(),
                seconds_since(start));
    bool ok = true;
    for (const Row& r : rows)
      if (r.valid == 0 || r.nonfinite != 0) {
        std::fprintf(stderr, "study_tradeoffs: %s / %s: %s\n", r.scene.c_str(), r.name.c_str(),
                     r.valid == 0 ? "tree not valid" : "non-finite pixels");
        ok = false;
      }
    return ok ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "study_tradeoffs: %s\n", e.what());
    return 1;
  }
}
