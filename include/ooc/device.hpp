/// \file
/// The device layer: kernels, the CPU SIMT back end, block and device primitives.
#pragma once

#include "ooc/device/cpu_simt.hpp"
#include "ooc/device/kernel.hpp"
