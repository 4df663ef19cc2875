/// \file
/// The scene layer (§7): the triangle scene data model and its host storage, strict OBJ
/// ingest, the scene cache, the procedural scenes, and the setup stage (bounds, boxes,
/// centroids and 60-bit Morton codes, bucket by bucket through the arena).
#pragma once

#include "ooc/scene/aabb.hpp"
#include "ooc/scene/host_storage.hpp"
#include "ooc/scene/load_scene.hpp"
#include "ooc/scene/morton.hpp"
#include "ooc/scene/obj_loader.hpp"
#include "ooc/scene/procedural.hpp"
#include "ooc/scene/scene.hpp"
#include "ooc/scene/scene_cache.hpp"
#include "ooc/scene/scene_spec.hpp"
#include "ooc/scene/setup_kernels.hpp"
#include "ooc/scene/triangulate.hpp"
