/// \file
/// The trace layer (§6–§7): rays and hits, the watertight ray/triangle and robust ray/box
/// tests, the out-of-core traversal over the HLBVH layout with its segment table, the
/// counter-based random numbers, the pinhole camera, the wavefront path tracer and its
/// linear image. Image files (PNG, PFM) are in `ooc/trace/image_io.hpp`, included on
/// its own by the programs that write them (it compiles a private stb_image_write).
#pragma once

#include "ooc/trace/camera.hpp"
#include "ooc/trace/hlbvh_tracer.hpp"
#include "ooc/trace/image.hpp"
#include "ooc/trace/intersect.hpp"
#include "ooc/trace/leaf_corners.hpp"
#include "ooc/trace/path_tracer.hpp"
#include "ooc/trace/random.hpp"
#include "ooc/trace/ray.hpp"
#include "ooc/trace/segment_table.hpp"
#include "ooc/trace/traverse.hpp"
#include "ooc/trace/wide_bvh.hpp"
