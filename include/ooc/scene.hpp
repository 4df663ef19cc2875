/// \file
/// The scene layer (§7): the triangle scene data model and its host storage, strict OBJ
/// ingest, the scene cache, and the procedural scenes.
#pragma once

#include "ooc/scene/aabb.hpp"
#include "ooc/scene/host_storage.hpp"
#include "ooc/scene/load_scene.hpp"
#include "ooc/scene/obj_loader.hpp"
#include "ooc/scene/procedural.hpp"
#include "ooc/scene/scene.hpp"
#include "ooc/scene/scene_cache.hpp"
#include "ooc/scene/scene_spec.hpp"
#include "ooc/scene/triangulate.hpp"
