/// \file
/// Procedural scenes, deterministic by seed, so tests and benchmarks need no downloads:
///
/// - `builtin:shelves` — a closed box with shelves of copies of a model (the paper's
///   Armadillos layout, §7: copies on shelves inside a box, no instancing — every copy's
///   triangles are really stored). Keys: copies, shelves, model, seed.
/// - `builtin:soup` — a uniform random triangle soup in the unit cube. Keys: triangles, seed, size.
/// - `builtin:identical` — every triangle the same one. Keys: triangles.
/// - `builtin:coplanar` — random triangles all in the plane z = 0. Keys: triangles, seed, size.
/// - `builtin:far` — tiny triangles far from the origin. Keys: triangles, seed, offset, size.
///
/// Generation is planned first (counts, so the caller can place the arrays in memory or
/// in a mapped cache file), then runs in parallel; every value depends only on the seed and
/// its own index (counter-based), so the result is bit-identical for any thread count.
#pragma once

#include <omp.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "ooc/scene/aabb.hpp"
#include "ooc/scene/obj_loader.hpp"
#include "ooc/scene/scene.hpp"
#include "ooc/scene/scene_spec.hpp"

namespace ooc {

/// The built-in scene `ooc_trace` renders when given none: 15 bunnies on 3 shelves in a
/// box, 1,041,813 triangles.
inline constexpr const char* default_scene_spec = "builtin:shelves";

/// Where procedural scenes find their models.
struct ProceduralOptions {
  /// Folder of the shipped models (stanford-bunny.obj). Empty: the OOC_DATA_DIR environment
  /// variable, else the folder compiled in by CMake (the source tree's data/ in a build,
  /// share/ooc after install).
  std::string data_dir;
};

/// A planned procedural scene: what to generate and how many vertices and triangles it has.
struct ProceduralPlan {
  std::string spec;               ///< The spec as written.
  std::string name;               ///< The scene ("shelves", "soup", ...).
  std::uint64_t vertices = 0;     ///< Vertices it will have.
  std::uint64_t triangles = 0;    ///< Triangles it will have.
  std::uint64_t count = 0;        ///< copies (shelves) or triangles (others).
  std::uint64_t shelves = 0;      ///< Shelves (shelves only).
  std::uint64_t seed = 1;         ///< Seed of every random value.
  double size = 0;                ///< Triangle size (soup, coplanar, far).
  double offset = 0;              ///< Distance from the origin (far).
  std::shared_ptr<const Scene> model;  ///< The copied model (shelves only).
  /// A camera position that sees the whole scene (for shelves: inside the closed room, in
  /// front of the shelf wall, which fills a 60-degree 4:3 view; for the open scenes:
  /// outside their bounds on +z).
  Vec3f eye{0, 0, 0};
  Vec3f target{0, 0, 0};  ///< Where that camera looks.
};

namespace detail {

inline std::uint64_t procedural_hash(std::uint64_t seed, std::uint64_t index, std::uint64_t stream) {
  std::uint64_t x = seed * 0x9E3779B97F4A7C15ull ^ index * 0xD1B54A32D192ED03ull ^ stream * 0xABC98388FB8FAC03ull;
  x ^= x >> 31;
  x *= 0xBF58476D1CE4E5B9ull;
  x ^= x >> 27;
  x *= 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
// Uniform in [0, 1) with 24 bits, exact in float.
inline float procedural_u01(std::uint64_t seed, std::uint64_t index, std::uint64_t stream) {
  return float(procedural_hash(seed, index, stream) >> 40) * (1.0f / 16777216.0f);
}

// Geometry of the shelves scene, in units of one copy (a unit cell).
struct Shelves {
  static constexpr double cell = 1.5;     // width per copy, more than a turned copy's footprint (sqrt 2)
  static constexpr double rise = 1.4;     // height per shelf
  static constexpr double board = 0.05;   // board thickness
  static constexpr double margin = 0.5;   // room margin around the shelves
  static double width(std::uint64_t per_shelf) { return 2 * margin + cell * double(per_shelf); }
  static double height(std::uint64_t shelves) { return rise * double(shelves) + margin; }
};

struct BuiltinInfo {
  const char* name;
  const char* keys;  // space separated
};
inline const BuiltinInfo* builtin_scenes() {
  static const BuiltinInfo all[] = {{"shelves", "copies shelves model seed"},
                                    {"soup", "triangles seed size"},
                                    {"identical", "triangles"},
                                    {"coplanar", "triangles seed size"},
                                    {"far", "triangles seed offset size"},
                                    {nullptr, nullptr}};
  return all;
}

inline std::string resolve_data_dir(const ProceduralOptions& options) {
  if (!options.data_dir.empty()) return options.data_dir;
  if (const char* env = std::getenv("OOC_DATA_DIR"); env != nullptr && *env != '\0') return env;
#ifdef OOC_DATA_DIR
  return OOC_DATA_DIR;
#else
  throw std::runtime_error("ooc: no data folder for built-in models: set OOC_DATA_DIR or ProceduralOptions::data_dir");
#endif
}

// Box of 8 corners and 12 triangles facing inward (a closed room) or outward (a board).
inline void write_box(float* pos, void* idx, std::uint32_t index_bytes, std::uint64_t first_vertex,
                      std::uint64_t first_triangle, Vec3f lo, Vec3f hi, bool inward) {
  for (int c = 0; c < 8; ++c) {
    float* p = pos + 3 * (first_vertex + std::uint64_t(c));
    p[0] = (c & 1) ? hi.x : lo.x;
    p[1] = (c & 2) ? hi.y : lo.y;
    p[2] = (c & 4) ? hi.z : lo.z;
  }
  // Outward counter-clockwise quads of the unit cube corners (bit 0 x, bit 1 y, bit 2 z).
  static const int quads[6][4] = {{0, 4, 6, 2}, {1, 3, 7, 5}, {0, 1, 5, 4}, {2, 6, 7, 3}, {0, 2, 3, 1}, {4, 5, 7, 6}};
  for (int f = 0; f < 6; ++f) {
    int tri[2][3] = {{quads[f][0], quads[f][1], quads[f][2]}, {quads[f][0], quads[f][2], quads[f][3]}};
    for (int k = 0; k < 2; ++k) {
      if (inward) std::swap(tri[k][1], tri[k][2]);
      for (int c = 0; c < 3; ++c) {
        std::uint64_t at = 3 * (first_triangle + std::uint64_t(2 * f + k)) + std::uint64_t(c);
        std::uint64_t v = first_vertex + std::uint64_t(tri[k][c]);
        if (index_bytes == 4)
          static_cast<std::uint32_t*>(idx)[at] = std::uint32_t(v);
        else
          static_cast<std::uint64_t*>(idx)[at] = v;
      }
    }
  }
}

inline void check_keys(const SceneSpec& spec, const BuiltinInfo& info) {
  const std::string keys = std::string(" ") + info.keys + " ";
  for (const auto& kv : spec.params)
    if (keys.find(" " + kv.first + " ") == std::string::npos)
      throw std::invalid_argument("ooc: built-in scene '" + spec.name + "' has no parameter '" + kv.first +
                                  "' (parameters: " + info.keys + ")");
}

}  // namespace detail

/// Names of the built-in scenes, comma separated (for help texts and error messages).
inline std::string builtin_scene_names() {
  std::string all;
  for (const detail::BuiltinInfo* b = detail::builtin_scenes(); b->name != nullptr; ++b)
    all += std::string(all.empty() ? "" : ", ") + b->name;
  return all;
}

/// Checks a built-in spec and works out its counts; loads the copied model of `shelves`.
/// Throws std::invalid_argument with the list of scenes or keys that exist.
inline ProceduralPlan plan_procedural(const std::string& text, const ProceduralOptions& options = {}) {
  SceneSpec spec = parse_scene_spec(text);
  const detail::BuiltinInfo* info = detail::builtin_scenes();
  while (info->name != nullptr && spec.name != info->name) ++info;
  if (info->name == nullptr)
    throw std::invalid_argument("ooc: unknown built-in scene '" + spec.name + "' (built-in scenes: " +
                                builtin_scene_names() + ")");
  detail::check_keys(spec, *info);
  ProceduralPlan plan;
  plan.spec = text;
  plan.name = spec.name;
  auto count = [&](const char* key, std::uint64_t fallback) {
    const std::string* v = spec.find(key);
    std::uint64_t n = v != nullptr ? parse_count(*v, key) : fallback;
    if (n == 0) throw std::invalid_argument("ooc: " + text + ": " + key + " must be at least 1");
    return n;
  };
  auto number = [&](const char* key, double fallback) {
    const std::string* v = spec.find(key);
    return v != nullptr ? parse_number(*v, key) : fallback;
  };
  if (const std::string* s = spec.find("seed")) plan.seed = parse_count(*s, "seed");
  if (plan.name == "shelves") {
    plan.count = count("copies", 15);
    plan.shelves = count("shelves", 3);
    if (plan.shelves > plan.count) plan.shelves = plan.count;
    std::string model = spec.find("model") != nullptr ? *spec.find("model") : "bunny";
    std::string path;
    if (model == "bunny") {
      path = detail::resolve_data_dir(options) + "/stanford-bunny.obj";
    } else if (model.size() > 4 && model.compare(model.size() - 4, 4, ".obj") == 0) {
      path = model;
    } else {
      throw std::invalid_argument("ooc: " + text + ": unknown model '" + model +
                                  "' (built-in models: bunny; or a path ending in .obj)");
    }
    plan.model = std::make_shared<const Scene>(load_obj(path).scene);
    // A room, one board per shelf, and the copies.
    {
      const std::uint64_t per_shelf = (plan.count + plan.shelves - 1) / plan.shelves;
      const float w = float(detail::Shelves::width(per_shelf)), h = float(detail::Shelves::height(plan.shelves));
      const float depth = 2.0f + std::fmax(w, h);
      // Near enough that the shelf wall (w x h at z = 1) just fills a 60-degree vertical,
      // 4:3 view, so the copies are large in the picture; never behind the front wall.
      const float tan_half = 0.57735027f;  // tan(30 degrees)
      const float distance = 1.05f * std::fmax(0.5f * h / tan_half, 0.5f * w / (tan_half * 4.0f / 3.0f));
      plan.eye = {0.5f * w, 0.5f * h, std::fmin(depth - 0.05f, 1.0f + distance)};
      plan.target = {0.5f * w, 0.5f * h, 1.0f};
    }
    plan.vertices = 8 + 8 * plan.shelves + plan.count * plan.model->vertex_count();
    plan.triangles = 12 + 12 * plan.shelves + plan.count * plan.model->triangle_count();
  } else {
    plan.count = count("triangles", plan.name == "soup" ? 1000000 : 1000);
    plan.size = number("size", plan.name == "far" ? 1e-3 : 0.01);
    plan.offset = number("offset", 1e7);
    if (!(plan.size > 0)) throw std::invalid_argument("ooc: " + text + ": size must be positive");
    plan.triangles = plan.count;
    plan.vertices = plan.name == "identical" ? 3 : 3 * plan.count;
    const float base = plan.name == "far" ? float(plan.offset) : 0.0f;
    plan.target = {base + 0.5f, base + 0.5f, plan.name == "coplanar" ? 0.0f : base + 0.5f};
    plan.eye = {plan.target.x, plan.target.y, plan.target.z + 2.5f};
  }
  return plan;
}

/// Fills `out` (laid out for `plan.vertices` and `plan.triangles`) with the planned scene
/// and sets its bounds. Parallel, and bit-identical for any thread count.
inline void generate_procedural(const ProceduralPlan& plan, Scene& out) {
  if (out.vertex_count() != plan.vertices || out.triangle_count() != plan.triangles)
    throw std::invalid_argument("ooc: generate_procedural: the scene's layout does not match the plan");
  float* pos = out.mutable_positions();
  void* idx = out.mutable_indices();
  const std::uint32_t ib = out.index_bytes();
  auto put = [&](std::uint64_t at, std::uint64_t v) {
    if (ib == 4)
      static_cast<std::uint32_t*>(idx)[at] = std::uint32_t(v);
    else
      static_cast<std::uint64_t*>(idx)[at] = v;
  };
  const std::uint64_t seed = plan.seed;
  if (plan.name == "shelves") {
    // Each copy fits a unit cell: the model scaled to unit size, standing on its shelf,
    // turned by a random angle about y and scaled by 0.8..1.0 (so no two copies coincide).
    const Scene& model = *plan.model;
    const Aabb mb = model.bounds();
    const double extent = std::fmax(double(mb.hi.x) - mb.lo.x, std::fmax(double(mb.hi.y) - mb.lo.y, double(mb.hi.z) - mb.lo.z));
    const double unit = extent > 0 ? 1.0 / extent : 1.0;
    const double cx = 0.5 * (double(mb.lo.x) + mb.hi.x), cz = 0.5 * (double(mb.lo.z) + mb.hi.z), by = mb.lo.y;
    const std::uint64_t per_shelf = (plan.count + plan.shelves - 1) / plan.shelves;
    using G = detail::Shelves;
    const double cell = G::cell, rise = G::rise, board = G::board, margin = G::margin;
    const Vec3f room_lo{0.0f, 0.0f, 0.0f};
    // The room extends in +z in front of the shelves, so that a camera inside it sees the
    // whole shelf wall (`ProceduralPlan::eye`).
    const float room_w = float(G::width(per_shelf)), room_h = float(G::height(plan.shelves));
    const Vec3f room_hi{room_w, room_h, 2.0f + std::fmax(room_w, room_h)};
    detail::write_box(pos, idx, ib, 0, 0, room_lo, room_hi, true);
    for (std::uint64_t s = 0; s < plan.shelves; ++s) {
      float y = float(rise * double(s) + 0.2);
      detail::write_box(pos, idx, ib, 8 + 8 * s, 12 + 12 * s, {float(margin * 0.5), y - float(board), 0.25f},
                        {room_hi.x - float(margin * 0.5), y, 1.75f}, false);
    }
    const std::uint64_t mv = model.vertex_count(), mt = model.triangle_count();
    const std::uint64_t v0 = 8 + 8 * plan.shelves, t0 = 12 + 12 * plan.shelves;
    const float* mpos = model.positions();
    const TriangleView mview = model.view();
    const std::int64_t copies = std::int64_t(plan.count);
#pragma omp parallel for schedule(dynamic, 1)
    for (std::int64_t c = 0; c < copies; ++c) {
      const std::uint64_t copy = std::uint64_t(c);
      const double angle = 6.283185307179586 * double(detail::procedural_u01(seed, copy, 0));
      const double scale = unit * (0.8 + 0.2 * double(detail::procedural_u01(seed, copy, 1)));
      const double ca = std::cos(angle), sa = std::sin(angle);
      const double ox = margin + cell * (double(copy % per_shelf) + 0.5);
      const double oy = rise * double(copy / per_shelf) + 0.2;
      const double oz = 1.0;
      float* dst = pos + 3 * (v0 + copy * mv);
      for (std::uint64_t v = 0; v < mv; ++v) {
        double x = (double(mpos[3 * v]) - cx) * scale, y = (double(mpos[3 * v + 1]) - by) * scale,
               z = (double(mpos[3 * v + 2]) - cz) * scale;
        dst[3 * v] = float(ox + ca * x + sa * z);
        dst[3 * v + 1] = float(oy + y);
        dst[3 * v + 2] = float(oz - sa * x + ca * z);
      }
      const std::uint64_t base_vertex = v0 + copy * mv, base_index = 3 * (t0 + copy * mt);
      for (std::uint64_t t = 0; t < mt; ++t)
        for (std::uint32_t k = 0; k < 3; ++k) put(base_index + 3 * t + k, base_vertex + mview.vertex_index(t, k));
    }
  } else if (plan.name == "identical") {
    const float tri[9] = {0, 0, 0, 1, 0, 0, 0, 1, 0};
    for (int k = 0; k < 9; ++k) pos[k] = tri[k];
    const std::int64_t n = std::int64_t(plan.triangles);
#pragma omp parallel for schedule(static)
    for (std::int64_t t = 0; t < n; ++t)
      for (std::uint32_t k = 0; k < 3; ++k) put(3 * std::uint64_t(t) + k, k);
  } else {
    // soup, coplanar, far: a centre per triangle, three corners around it.
    const bool flat = plan.name == "coplanar";
    const double base = plan.name == "far" ? plan.offset : 0.0;
    const double size = plan.size;
    const std::int64_t n = std::int64_t(plan.triangles);
#pragma omp parallel for schedule(static)
    for (std::int64_t ti = 0; ti < n; ++ti) {
      const std::uint64_t t = std::uint64_t(ti);
      double centre[3];
      for (int a = 0; a < 3; ++a) centre[a] = base + double(detail::procedural_u01(seed, t, std::uint64_t(a)));
      if (flat) centre[2] = 0.0;
      for (std::uint32_t k = 0; k < 3; ++k) {
        for (int a = 0; a < 3; ++a) {
          double d = (double(detail::procedural_u01(seed, t, 3 + 3 * k + std::uint64_t(a))) - 0.5) * size;
          pos[3 * (3 * t + k) + std::uint64_t(a)] = (flat && a == 2) ? 0.0f : float(centre[a] + d);
        }
        put(3 * t + k, 3 * t + k);
      }
    }
  }
  out.set_bounds(out.compute_bounds());
}

/// Generates a built-in scene in host memory.
inline Scene make_procedural_scene(const std::string& spec, const ProceduralOptions& options = {}) {
  ProceduralPlan plan = plan_procedural(spec, options);
  Scene scene = Scene::allocate(SceneLayout::make(plan.vertices, plan.triangles));
  generate_procedural(plan, scene);
  return scene;
}

}  // namespace ooc
