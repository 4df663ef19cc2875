/// \file
/// The memory layer (§4): the bounded device arena, page tables, paged arrays and the
/// round driver.
#pragma once
