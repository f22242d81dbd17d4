// Host-side construction of a run's initial state: grid geometry over the box and the
// fluid-fluid connections of every particle within the connection radius of its initial
// position (Takahashi et al. 2016), shared by both backends.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "vesph/sim/backend.h"

namespace vesph {

// Row clipping of the neighbour query (GridGeometry::clip): VESPH_GRID_CLIP=0/1 if set, else
// the backend's default, off on both (measured: a loss on the CPU, whose candidate test is a
// vector loop over whole rows, and on the H100 too, whose gap arrays are local memory:
// cuda_backend.cu). The neighbours and results are the same either way.
int grid_clip_setting(int backend_default);

// An executor switch that is on unless the environment variable `name` starts with '0'
// (VESPH_PRED_BY_ID, VESPH_CPU_SOA, VESPH_CPU_AVX512, VESPH_CPU_HUGE_PAGES: the A/Bs).
bool env_switch_on(const char* name);

// The CUDA sweeps' default occupancy variant (resident 128-thread blocks per SM the
// register bound is built for): 10 for the two-sweep step from 300k fluid particles up,
// else 8 (measured on the H100: cuda_backend.cu, docs/PERFORMANCE.md). Host code, so it is
// tested without a GPU.
constexpr uint32_t kMinBlocks10Fluid = 300000;
inline int sweep_min_blocks_rule(uint32_t n_fluid, int verlet) {
  return !verlet && n_fluid >= kMinBlocks10Fluid ? 10 : 8;
}

// Whether a backend keeps StepViews::pred_by_id (16 bytes a fluid particle): only with
// fluid connections, and unless VESPH_PRED_BY_ID=0 (the A/B switch; same results).
bool pred_by_id_setting(const InitialState& init);

// Row capacity of the first sweep's fluid neighbour lists (NeighborListView), 0 for none:
// the environment variable `env` if set (0: off, 1: on at the default capacity, N > 1: N
// slots), else the default capacity when `default_on`. The default is `default_cap` when
// given, else 1.5 times the neighbours of a particle at rest, 4/3 pi (2h / dp)^3, plus 16
// (an index per neighbour). The backend turns lists off when they do not fit its memory.
// 0 under the Verlet integrator (no second sweep).
uint32_t neighbor_list_cap_setting(const SphParams& p, const char* env, bool default_on,
                                   uint32_t default_cap = 0);

// That default row length: 1.5 times the neighbours at rest, 4/3 pi (2h / dp)^3, plus 16.
uint32_t neighbor_row_length(const SphParams& p);

// Bytes of those lists at row capacity `cap` (0 for none): per fluid particle, cap indices
// of 4 B and a 2 B count.
std::size_t neighbor_list_bytes(const SphParams& p, uint32_t cap);

// Grid covering [box_min, box_max] for queries of `radius`: cells radius / reach wide.
GridGeometry make_grid(const Vec3& box_min, const Vec3& box_max, float radius, int reach = 1);

// Fills init.conn_*: for every fluid particle, the fluid particles within `radius` (those
// at it too, to 1e-5 of it: a lattice shell at the radius is taken whole), rest length =
// initial distance, sorted by partner id; skipped when every material has c = 0.
void build_connections(InitialState& init, float radius);

// The boundary's place in every step's index layout: boundary particles first, sorted by
// cell once (every step again when a body moves), then the fluid.
struct BoundaryLayout {
  std::vector<uint32_t> order;       // boundary particle ids in sorted order
  std::vector<uint32_t> cell_start;  // n_cells + 2 offsets into [0, n_boundary)
  std::vector<uint8_t> near;         // n_cells: 1 where a boundary particle is in the stencil
  std::vector<uint8_t> static_near;  // the same for the static walls (moving bodies only)
};
BoundaryLayout sort_boundary(const InitialState& init);

// Throws InputError unless init's moving bodies fit its boundary particles (body indices
// in range, a start position per boundary particle, at most kMaxBodies).
void check_bodies(const InitialState& init);

// The fixed tables of the moving boundary's sort (sim/moving_sort.h), from a state's order
// (state_ids: the id at each index, the boundary first): the static particles' cell keys
// and boundary ids (id - n_fluid) in their order, which is sorted by cell (throws
// InputError otherwise), their cell starts (n_cells + 2: sstart[c] = static particles in
// cells before c), and the moving particles' boundary ids in their order.
// Also each body's box at t = 0 (body k >= 1 at [k - 1]: the bounding box of its
// particles' start positions; sim/moving_sort.h: body_cell_box).
struct MovingSortTables {
  std::vector<uint32_t> skey, sid, sstart, mid;
  std::vector<Vec3> box_lo, box_hi;
};
MovingSortTables moving_sort_tables(const InitialState& init,
                                    const std::vector<uint32_t>& state_ids);

// Puts every moving body's boundary particles where its motion has them at time t, with
// that velocity (a run starts with place_bodies(init, init.first_time)).
void place_bodies(InitialState& init, double t);

// Initial state in the step layout: ids[i] is the id at index i (sorted boundary, then the
// fluid by id), pos/velrho (and, when given, the Verlet state `prev`) follow it.
void initial_layout(const InitialState& init, const BoundaryLayout& layout,
                    std::vector<uint32_t>& ids, std::vector<Vec4>& pos, std::vector<Vec4>& velrho,
                    std::vector<Vec4>* prev = nullptr);

}  // namespace vesph
