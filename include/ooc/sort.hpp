/// \file
/// The sort layer (§5.1): in-core merge by rank and the out-of-core key-value sort.
#pragma once

#include "ooc/sort/merge_by_rank.hpp"
#include "ooc/sort/out_of_core_sort.hpp"
#include "ooc/sort/sort_kernels.hpp"
