/// \file
/// The memory layer (§4): the bounded device arena, page tables, paged arrays and the
/// round driver.
#pragma once

#include "ooc/memory/arena.hpp"
#include "ooc/memory/fill_kernels.hpp"
#include "ooc/memory/host_allocator.hpp"
#include "ooc/memory/page_table.hpp"
#include "ooc/memory/paged_array.hpp"
#include "ooc/memory/round_driver.hpp"
#include "ooc/memory/size.hpp"
#include "ooc/memory/traffic.hpp"
