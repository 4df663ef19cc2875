/// \file
/// Umbrella header: the whole public API of ooc, one include per layer (DESIGN.md).
#pragma once

#include "ooc/config.hpp"
#include "ooc/device.hpp"
#include "ooc/memory.hpp"
#include "ooc/sort.hpp"
#include "ooc/scene.hpp"
#include "ooc/bvh.hpp"
#include "ooc/trace.hpp"
