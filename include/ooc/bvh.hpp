/// \file
/// The bvh layer (§5.2): the canonical tree form and its checksum, the in-core reference
/// binary radix tree builder, the validator and the SAH cost — the oracles the
/// out-of-core HLBVH builder is tested and measured against — and the out-of-core
/// emission's stage 1 (the block descriptor and the root treelet, §5.2.1).
#pragma once

#include "ooc/bvh/block_descriptor.hpp"
#include "ooc/bvh/geometry_split.hpp"
#include "ooc/bvh/hlbvh.hpp"
#include "ooc/bvh/hlbvh_builder.hpp"
#include "ooc/bvh/hlbvh_reference.hpp"
#include "ooc/bvh/mid_levels.hpp"
#include "ooc/bvh/reference_builder.hpp"
#include "ooc/bvh/root_treelet.hpp"
#include "ooc/bvh/sah.hpp"
#include "ooc/bvh/top_refit.hpp"
#include "ooc/bvh/top_sah.hpp"
#include "ooc/bvh/tree.hpp"
#include "ooc/bvh/treelet_emission.hpp"
#include "ooc/bvh/treelet_sah.hpp"
#include "ooc/bvh/treelet_sah_reference.hpp"
#include "ooc/bvh/validate.hpp"
