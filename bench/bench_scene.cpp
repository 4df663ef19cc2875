// The scene layer's figures: OBJ ingest (MB/s, triangles/s) beside tinyobjloader's own
// LoadObj on the same file; cache write and cache open (with and without verification)
// beside a plain read of the same file; procedural generation (triangles/s); and the setup
// stage (bounds, boxes, centroids, Morton codes) with the arena holding everything and
// 1/16 of it, beside the same work as a plain serial loop. Peak host bytes per triangle
// are measured by counting operator new (the parse buffers) plus the scene storage.
#include <benchmark/benchmark.h>

#include <malloc.h>
#include <unistd.h>

#include <atomic>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <new>
#include <string>
#include <vector>

#include <ooc/device.hpp>
#include <ooc/memory.hpp>
#include <ooc/scene.hpp>

// Counting allocator: live and peak bytes of operator new in this process.
namespace {
std::atomic<std::uint64_t> g_live{0}, g_peak{0};
void note_alloc(std::size_t n) {
  std::uint64_t now = g_live.fetch_add(n) + n;
  std::uint64_t peak = g_peak.load();
  while (now > peak && !g_peak.compare_exchange_weak(peak, now)) {
  }
}
}  // namespace

// (GCC sees these inlined into new-expressions and warns about the pairing; the pairing is
// malloc/free underneath, which is right.)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t n) {
  void* p = std::malloc(n > 0 ? n : 1);
  if (p == nullptr) throw std::bad_alloc();
  note_alloc(malloc_usable_size(p));
  return p;
}
void operator delete(void* p) noexcept {
  if (p == nullptr) return;
  g_live.fetch_sub(malloc_usable_size(p));
  std::free(p);
}
void operator delete(void* p, std::size_t) noexcept { operator delete(p); }
#pragma GCC diagnostic pop

namespace {

// Files the benchmarks write, removed at exit.
struct TempFiles {
  std::vector<std::string> paths;
  ~TempFiles() {
    std::error_code ec;
    for (const std::string& p : paths) std::filesystem::remove(p, ec);
  }
};
TempFiles g_temp_files;

std::string temp_path(const std::string& name) {
  std::string path =
      (std::filesystem::temp_directory_path() / ("ooc_bench_scene_" + std::to_string(::getpid()) + "_" + name)).string();
  g_temp_files.paths.push_back(path);
  return path;
}

// A scene written as OBJ text once per size: a soup of n triangles, or a real model.
const std::string& obj_file(std::int64_t which) {
  static std::vector<std::pair<std::int64_t, std::string>> files;
  for (auto& f : files)
    if (f.first == which) return f.second;
  std::string path;
  if (which == 0) {
    path = std::string(OOC_DATA_DIR) + "/stanford-bunny.obj";
  } else {
    path = temp_path("soup" + std::to_string(which) + ".obj");
    ooc::Scene s = ooc::make_procedural_scene("builtin:soup:triangles=" + std::to_string(which));
    std::FILE* f = std::fopen(path.c_str(), "wb");
    const float* p = s.positions();
    for (std::uint64_t v = 0; v < s.vertex_count(); ++v) std::fprintf(f, "v %.9g %.9g %.9g\n", p[3 * v], p[3 * v + 1], p[3 * v + 2]);
    for (std::uint64_t t = 0; t < s.triangle_count(); ++t)
      std::fprintf(f, "f %llu %llu %llu\n", (unsigned long long)(3 * t + 1), (unsigned long long)(3 * t + 2),
                   (unsigned long long)(3 * t + 3));
    std::fclose(f);
  }
  files.emplace_back(which, path);
  return files.back().second;
}

void rates(benchmark::State& state, double bytes, double triangles) {
  if (bytes > 0) state.counters["bytes"] = benchmark::Counter(bytes, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["triangles"] = benchmark::Counter(triangles, benchmark::Counter::kIsIterationInvariantRate);
}

// Axis: 0 = the bunny, otherwise a soup of that many triangles.
void BM_obj_ingest(benchmark::State& state) {
  const std::string& path = obj_file(state.range(0));
  const double bytes = double(std::filesystem::file_size(path));
  std::uint64_t triangles = 0;
  std::uint64_t peak = 0;
  for (auto _ : state) {
    g_peak = g_live.load();
    const std::uint64_t base = g_live.load();
    ooc::ObjScene s = ooc::load_obj(path);
    triangles = s.scene.triangle_count();
    peak = std::max(peak, g_peak.load() - base + s.scene.bytes());
    benchmark::DoNotOptimize(s.scene.positions());
  }
  rates(state, bytes, double(triangles));
  state.counters["peak_host_bytes_per_tri"] = double(peak) / double(triangles);
}
BENCHMARK(BM_obj_ingest)->Arg(0)->Arg(100000)->Arg(1000000)->Unit(benchmark::kMillisecond);

// Baseline: tinyobjloader's LoadObj (triangulated shapes, no checks).
void BM_obj_tinyobj_loadobj(benchmark::State& state) {
  const std::string& path = obj_file(state.range(0));
  const double bytes = double(std::filesystem::file_size(path));
  std::uint64_t triangles = 0;
  std::uint64_t peak = 0;
  for (auto _ : state) {
    g_peak = g_live.load();
    const std::uint64_t base = g_live.load();
    tinyobj::attrib_t attrib;
    std::vector<tinyobj::shape_t> shapes;
    std::vector<tinyobj::material_t> materials;
    std::string warn, err;
    tinyobj::LoadObj(&attrib, &shapes, &materials, &warn, &err, path.c_str(), nullptr, true);
    triangles = 0;
    for (auto& sh : shapes) triangles += sh.mesh.indices.size() / 3;
    peak = std::max(peak, g_peak.load() - base);
    benchmark::DoNotOptimize(attrib.vertices.data());
  }
  rates(state, bytes, double(triangles));
  state.counters["peak_host_bytes_per_tri"] = double(peak) / double(triangles);
}
BENCHMARK(BM_obj_tinyobj_loadobj)->Arg(0)->Arg(100000)->Arg(1000000)->Unit(benchmark::kMillisecond);

// A cache file of the shelves scene with `copies` bunnies, written once.
const std::string& cache_file(std::int64_t copies) {
  static std::vector<std::pair<std::int64_t, std::string>> files;
  for (auto& f : files)
    if (f.first == copies) return f.second;
  std::string path = temp_path("shelves" + std::to_string(copies) + ".oocscene");
  ooc::SceneLoadOptions options;
  options.write_cache = path;
  ooc::load_scene("builtin:shelves:copies=" + std::to_string(copies), options);
  files.emplace_back(copies, path);
  return files.back().second;
}

void BM_cache_write(benchmark::State& state) {
  ooc::Scene scene = ooc::make_procedural_scene("builtin:shelves:copies=" + std::to_string(state.range(0)));
  const std::string path = temp_path("write.oocscene");
  for (auto _ : state) ooc::write_scene_cache(scene, path);
  std::filesystem::remove(path);
  rates(state, double(scene.bytes()), double(scene.triangle_count()));
}
BENCHMARK(BM_cache_write)->Arg(15)->Unit(benchmark::kMillisecond);

// Open and touch every triangle once (a sum of the indices), verify on (1) or off (0).
void BM_cache_open(benchmark::State& state) {
  const std::string& path = cache_file(state.range(0));
  std::uint64_t triangles = 0, bytes = 0;
  for (auto _ : state) {
    ooc::Scene s = ooc::open_scene_cache(path, ooc::SceneCacheOptions{state.range(1) != 0});
    triangles = s.triangle_count();
    bytes = s.bytes();
    benchmark::DoNotOptimize(s.positions());
  }
  rates(state, double(bytes), double(triangles));
}
BENCHMARK(BM_cache_open)->Args({15, 1})->Args({15, 0})->Unit(benchmark::kMillisecond);

// Baseline: read the same file into memory with plain read calls.
void BM_cache_plain_read(benchmark::State& state) {
  const std::string& path = cache_file(state.range(0));
  const std::uint64_t size = std::filesystem::file_size(path);
  std::vector<char> buffer(size);
  for (auto _ : state) {
    std::ifstream in(path, std::ios::binary);
    in.read(buffer.data(), std::streamsize(size));
    benchmark::DoNotOptimize(buffer.data());
  }
  rates(state, double(size), double(ooc::open_scene_cache(path, {false}).triangle_count()));
}
BENCHMARK(BM_cache_plain_read)->Arg(15)->Unit(benchmark::kMillisecond);

// Procedural generation in memory: shelves with `copies` bunnies (the model parse is
// outside the timed loop), and a soup.
void BM_procedural_shelves(benchmark::State& state) {
  ooc::ProceduralPlan plan = ooc::plan_procedural("builtin:shelves:copies=" + std::to_string(state.range(0)));
  for (auto _ : state) {
    ooc::Scene s = ooc::Scene::allocate(ooc::SceneLayout::make(plan.vertices, plan.triangles));
    ooc::generate_procedural(plan, s);
    benchmark::DoNotOptimize(s.positions());
  }
  rates(state, 0, double(plan.triangles));
  state.counters["host_bytes_per_tri"] =
      double(ooc::SceneLayout::make(plan.vertices, plan.triangles).total_bytes) / double(plan.triangles);
}
BENCHMARK(BM_procedural_shelves)->Arg(15)->Arg(60)->Unit(benchmark::kMillisecond);

void BM_procedural_soup(benchmark::State& state) {
  ooc::ProceduralPlan plan = ooc::plan_procedural("builtin:soup:triangles=" + std::to_string(state.range(0)));
  for (auto _ : state) {
    ooc::Scene s = ooc::Scene::allocate(ooc::SceneLayout::make(plan.vertices, plan.triangles));
    ooc::generate_procedural(plan, s);
    benchmark::DoNotOptimize(s.positions());
  }
  rates(state, 0, double(plan.triangles));
}
BENCHMARK(BM_procedural_soup)->Arg(1000000)->Unit(benchmark::kMillisecond);

// The setup stage on the CPU SIMT device; first axis: arena = everything / that; second:
// how the geometry goes up (SetupGeometryMode: 0 automatic, 3 corners, the plain design as
// the baseline in the same run).
void BM_setup(benchmark::State& state) {
  static ooc::Scene scene = ooc::make_procedural_scene(ooc::default_scene_spec);
  const std::uint64_t n = scene.triangle_count();
  ooc::CpuSimtDevice device;
  const std::uint64_t everything = ooc::setup_bucket_bytes<ooc::CpuSimtDevice>(n) + 4096;
  ooc::DeviceArena<ooc::CpuSimtDevice> arena(device, everything / std::uint64_t(state.range(0)));
  std::vector<ooc::Aabb> boxes(n);
  std::vector<ooc::Vec3f> centroids(n);
  std::vector<std::uint64_t> codes(n);
  ooc::SetupConfig config;
  config.geometry = ooc::SetupGeometryMode(state.range(1));
  ooc::SetupResult r;
  for (auto _ : state) {
    arena.traffic().reset();
    r = ooc::compute_scene_setup(arena, scene, ooc::SetupOutputs{boxes.data(), centroids.data(), codes.data()}, config);
    benchmark::DoNotOptimize(codes.data());
  }
  rates(state, 0, double(n));
  state.counters["buckets"] = double(r.buckets);
  state.counters["resident"] = r.resident ? 1 : 0;
  state.counters["traffic_bytes_per_tri"] = double(arena.traffic().total().bytes()) / double(n);
  state.counters["h2d_bytes_per_tri"] = double(arena.traffic().total().to_device.bytes) / double(n);
  state.counters["scene_bytes_per_tri"] = double(scene.bytes()) / double(n);
}
BENCHMARK(BM_setup)->Args({1, 0})->Args({1, 3})->Args({16, 0})->Args({16, 3})->Unit(benchmark::kMillisecond);

// Baseline: the same results by a plain serial host loop.
void BM_setup_serial_loop(benchmark::State& state) {
  static ooc::Scene scene = ooc::make_procedural_scene(ooc::default_scene_spec);
  const std::uint64_t n = scene.triangle_count();
  std::vector<ooc::Aabb> boxes(n);
  std::vector<ooc::Vec3f> centroids(n);
  std::vector<std::uint64_t> codes(n);
  const ooc::TriangleView view = scene.view();
  // The grid of the scene's bounds (the setup's default): one loop.
  const ooc::MortonQuantizer q = ooc::MortonQuantizer::of(scene.bounds());
  for (auto _ : state) {
    for (std::uint64_t t = 0; t < n; ++t) {
      boxes[t] = view.triangle_bounds(t);
      centroids[t] = boxes[t].center();
      codes[t] = ooc::morton60(centroids[t], q);
    }
    benchmark::DoNotOptimize(codes.data());
  }
  rates(state, 0, double(n));
}
BENCHMARK(BM_setup_serial_loop)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
