// The boundary's order when bodies move, without sorting the static walls again: the
// boundary is one range sorted by cell (one grid, the stages unchanged); the static
// particles keep their relative order (sorted once by cell, then id) and only the moving
// particles are sorted each step (stably, from their order in the last state), then the
// two sorted lists are merged, static first within a cell. Both backends run these
// functions, so the order is the same on both.
//
// Per step, with m the moving particles (boundary ids, in the last state's order) and s
// the static ones (their cell keys skey and ids sid, sorted):
//   1. mkey[k] = cell of moving k, sorted stably into mkey_sorted, mperm (a CPU stable
//      sort, CUB's radix sort);
//   2. m <- m[mperm] (the new moving order);
//   3. static a goes to a + #(moving keys < skey[a]), moving j to j + #(static keys <=
//      mkey_sorted[j]): merged_position;
//   4. cell c's start = #(static keys < c) (sstart, once) + #(moving keys < c).
#pragma once

#include <cstdint>

#include "vesph/core/hd.h"
#include "vesph/neighbors/cell_grid.h"
#include "vesph/physics/body_motion.h"

namespace vesph {

// First index in the sorted a[0, n) with a[i] >= key (kStrict false) or a[i] > key (true).
template <bool kStrict = false>
VESPH_HD VESPH_INLINE uint32_t sorted_rank(const uint32_t* a, uint32_t n, uint32_t key) {
  uint32_t lo = 0, hi = n;
  while (lo < hi) {
    const uint32_t mid = (lo + hi) / 2;
    if (kStrict ? a[mid] <= key : a[mid] < key)
      lo = mid + 1;
    else
      hi = mid;
  }
  return lo;
}

// Where static particle a (of ns, keys skey) and moving particle j (of nm, keys
// mkey_sorted) go in the merged boundary order: static first within a cell.
VESPH_HD VESPH_INLINE uint32_t merged_static_position(uint32_t a, const uint32_t* skey,
                                                      const uint32_t* mkey_sorted, uint32_t nm) {
  return a + sorted_rank<false>(mkey_sorted, nm, skey[a]);
}
VESPH_HD VESPH_INLINE uint32_t merged_moving_position(uint32_t j, const uint32_t* mkey_sorted,
                                                      const uint32_t* skey, uint32_t ns) {
  return j + sorted_rank<true>(skey, ns, mkey_sorted[j]);
}

// The boundary grid's start of cell c: static particles in cells before c (sstart, built
// once) plus the moving ones.
VESPH_HD VESPH_INLINE uint32_t merged_cell_start(uint32_t c, const uint32_t* sstart,
                                                 const uint32_t* mkey_sorted, uint32_t nm) {
  return sstart[c] + sorted_rank<false>(mkey_sorted, nm, c);
}

// The boundary grid's near flags of a moving body: the cells whose stencil may hold one of
// its particles at time t, a box of cells (x0, y0, z0, x1, y1, z1, inclusive): its box at
// t = 0 (lo0, hi0, the bounding box of its particles' start positions) moved, as the box of
// the 8 moved corners (a rigid motion of the box contains the body's), widened by a
// thousandth of a cell against rounding, then by the stencil's reach.
struct CellBox {
  int lo[3], hi[3];
};
VESPH_HD VESPH_INLINE CellBox body_cell_box(const BodyMotion& m, const Vec3& lo0, const Vec3& hi0,
                                            double t, const GridGeometry& geo) {
  if (!(lo0.x <= hi0.x)) return CellBox{{0, 0, 0}, {-1, -1, -1}};  // no particle here: none
  Vec3 lo{1e30f, 1e30f, 1e30f}, hi{-1e30f, -1e30f, -1e30f};
  for (int k = 0; k < 8; ++k) {
    const Vec3 c{k & 1 ? hi0.x : lo0.x, k & 2 ? hi0.y : lo0.y, k & 4 ? hi0.z : lo0.z};
    const Vec3 x = body_point(m, c, t).x;
    lo = Vec3{fminf(lo.x, x.x), fminf(lo.y, x.y), fminf(lo.z, x.z)};
    hi = Vec3{fmaxf(hi.x, x.x), fmaxf(hi.y, x.y), fmaxf(hi.z, x.z)};
  }
  const float pad = 1e-3f * geo.cell;
  CellBox b;
  geo.cell_of(lo - Vec3{pad, pad, pad}, &b.lo[0], &b.lo[1], &b.lo[2]);
  geo.cell_of(hi + Vec3{pad, pad, pad}, &b.hi[0], &b.hi[1], &b.hi[2]);
  const int n[3] = {geo.nx, geo.ny, geo.nz};
  for (int a = 0; a < 3; ++a) {
    b.lo[a] = b.lo[a] - geo.reach > 0 ? b.lo[a] - geo.reach : 0;
    b.hi[a] = b.hi[a] + geo.reach < n[a] - 1 ? b.hi[a] + geo.reach : n[a] - 1;
  }
  return b;
}

// Cell c's near flag with moving bodies: the static walls' flag, or c in a body's box.
VESPH_HD VESPH_INLINE uint8_t moving_near(uint32_t c, const uint8_t* static_near,
                                          const CellBox* boxes, int n_boxes,
                                          const GridGeometry& geo) {
  if (static_near[c]) return 1;
  const int cx = static_cast<int>(c % uint32_t(geo.nx));
  const int cy = static_cast<int>((c / uint32_t(geo.nx)) % uint32_t(geo.ny));
  const int cz = static_cast<int>(c / (uint32_t(geo.nx) * uint32_t(geo.ny)));
  for (int k = 0; k < n_boxes; ++k) {
    const CellBox& b = boxes[k];
    if (cx >= b.lo[0] && cx <= b.hi[0] && cy >= b.lo[1] && cy <= b.hi[1] && cz >= b.lo[2] &&
        cz <= b.hi[2])
      return 1;
  }
  return 0;
}

}  // namespace vesph
