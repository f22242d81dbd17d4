// Host-side construction of a run's initial state: grid geometry over the box and the
// fluid-fluid connections of every particle within the connection radius of its initial
// position (Takahashi et al. 2016), shared by both backends.
#pragma once

#include <vector>

#include "vesph/sim/backend.h"

namespace vesph {

// Grid of cells `cell` wide covering [box_min, box_max] (and every boundary particle).
GridGeometry make_grid(const Vec3& box_min, const Vec3& box_max, float cell);

// Fills init.conn_*: for every fluid particle, the fluid particles strictly within
// `radius` (rest length = initial distance), sorted by partner id; skipped when every
// material has c = 0.
void build_connections(InitialState& init, float radius);

}  // namespace vesph
