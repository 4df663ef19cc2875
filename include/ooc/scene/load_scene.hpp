/// \file
/// One entry point for every way to name a scene: an .obj path, a scene cache path, or a
/// `builtin:` name, optionally writing a cache for the next run.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>

#include "ooc/scene/obj_loader.hpp"
#include "ooc/scene/procedural.hpp"
#include "ooc/scene/scene.hpp"
#include "ooc/scene/scene_cache.hpp"
#include "ooc/scene/scene_spec.hpp"

namespace ooc {

/// How `load_scene` loads.
struct SceneLoadOptions {
  ObjOptions obj;                ///< OBJ ingest (attributes kept).
  SceneCacheOptions cache;       ///< Cache opening (verification).
  ProceduralOptions procedural;  ///< Where built-in scenes find their models.
  /// When not empty, the scene is written to this cache file and returned from it (a
  /// built-in scene is generated straight into the file, never whole in memory).
  std::string write_cache;
};

/// A loaded scene, where it came from, and what ingest skipped.
struct LoadedScene {
  Scene scene;          ///< The triangles.
  IngestCounts counts;  ///< Skipped vertices and faces (zero except for OBJ input).
  std::string kind;     ///< "obj", "cache" or "builtin".
  /// A built-in scene's own view (`ProceduralPlan::eye` and `target`: inside the closed
  /// room of `shelves`); false for files, whose default camera frames their bounds.
  bool has_view = false;
  Vec3f eye{0, 0, 0};     ///< The view's eye, when `has_view`.
  Vec3f target{0, 0, 0};  ///< Where it looks, when `has_view`.
};

/// Loads the scene named by `spec`: `builtin:NAME[:k=v]...`, a scene cache (recognised by
/// its magic), or an OBJ file (by its .obj extension). Throws std::runtime_error or
/// std::invalid_argument with a message naming the spec or file.
inline LoadedScene load_scene(const std::string& spec, const SceneLoadOptions& options = {}) {
  LoadedScene out;
  if (is_builtin_scene(spec)) {
    out.kind = "builtin";
    ProceduralPlan plan = plan_procedural(spec, options.procedural);
    out.has_view = true;
    out.eye = plan.eye;
    out.target = plan.target;
    if (!options.write_cache.empty()) {
      SceneCacheWriter writer(options.write_cache, scene_cache_layout(plan.vertices, plan.triangles));
      generate_procedural(plan, writer.scene());
      out.scene = writer.finish();
    } else {
      out.scene = Scene::allocate(SceneLayout::make(plan.vertices, plan.triangles));
      generate_procedural(plan, out.scene);
    }
    return out;
  }
  if (is_scene_cache(spec)) {
    out.kind = "cache";
    out.scene = open_scene_cache(spec, options.cache);
  } else if (spec.size() > 4 && (spec.compare(spec.size() - 4, 4, ".obj") == 0 || spec.compare(spec.size() - 4, 4, ".OBJ") == 0)) {
    out.kind = "obj";
    ObjScene obj = load_obj(spec, options.obj);
    out.scene = obj.scene;
    out.counts = obj.counts;
  } else {
    throw std::invalid_argument("ooc: '" + spec +
                                "' is neither an .obj file, an ooc scene cache, nor a builtin: scene (built-in scenes: " +
                                builtin_scene_names() + ")");
  }
  if (!options.write_cache.empty()) {
    write_scene_cache(out.scene, options.write_cache);
    out.scene = open_scene_cache(options.write_cache, SceneCacheOptions{false});
  }
  return out;
}

}  // namespace ooc
