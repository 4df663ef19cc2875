/// \file
/// The device layer: kernels, the CPU SIMT back end, block and device primitives.
#pragma once

#include "ooc/device/block_radix_sort.hpp"
#include "ooc/device/block_reduce.hpp"
#include "ooc/device/block_scan.hpp"
#include "ooc/device/block_vote.hpp"
#include "ooc/device/byte_match.hpp"
#include "ooc/device/cpu_simt.hpp"
#include "ooc/device/device_compact.hpp"
#include "ooc/device/device_radix_sort.hpp"
#include "ooc/device/device_scan.hpp"
#include "ooc/device/device_segmented_scan.hpp"
#include "ooc/device/host_copy.hpp"
#include "ooc/device/kernel.hpp"
#include "ooc/device/large_pages.hpp"
#include "ooc/device/operators.hpp"
#include "ooc/device/temp_storage.hpp"
