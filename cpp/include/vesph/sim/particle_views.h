// Plain views (pointers + counts) of the particle arrays one step reads and writes. The
// backends own the memory; every stage gets these by value. Arrays named *_sorted are in
// this step's cell order (index i); connection tables are indexed by particle id.
#pragma once

#include <cstdint>

#include "vesph/core/vec.h"
#include "vesph/physics/body_motion.h"

namespace vesph {

// pos.w holds the particle's material index (>= 0) for fluid, -1 for boundary, so the
// neighbour loop learns a neighbour's kind from the position it loads anyway.
// velrho packs (v, rho) as DualSPHysics does: one 16-byte load per neighbour.
VESPH_HD VESPH_INLINE bool is_fluid(const Vec4& pos) { return pos.w >= 0.0f; }
VESPH_HD VESPH_INLINE int material_of(const Vec4& pos) { return static_cast<int>(pos.w); }
// StepViews::pred_by_id's w for a fluid particle out of the run.
constexpr float kOutOfRun = -1.0f;

// Fluid-fluid connections of Takahashi et al. 2016: at most `stride` per particle, by id.
// A particle's row is written only by that particle (breaking, plasticity, merging).
struct ConnectionView {
  uint32_t* partner;  // [id * stride + k]: partner particle id
  float* rest;        // [id * stride + k]: rest length r0 (m); < 0: broken (a free slot)
  uint8_t* count;     // [id]: slots used (broken ones included)
  uint32_t stride;
};

// Merging scratch, by sorted index: free slots after this step's breaking, how many of the
// particle's live connections reach a partner within the connection radius, how many fluid
// neighbours lie within it (counted in the first sweep; by fluid index i - n_boundary) —
// when the two agree, every near neighbour is connected and there is nobody new to connect
// to — and the partner each particle asks for (mutual requests become connections).
struct MergeView {
  uint8_t* free_slots;
  int32_t* wanted;
  uint8_t* near_connected;
  uint16_t* near;
};

// Fluid-boundary connections (seed Eq. 10), rebuilt in the first sweep when stick is on.
struct BoundaryConnectionView {
  uint32_t* partner;  // [id * kMaxBoundaryConnections + k]: boundary particle id
  float* rest;        // rest length at the rebuild (m)
  uint8_t* count;     // [id]: connections in use
  uint16_t* best;     // [id]: boundary neighbours counted at the last rebuild
};

// An executor's option: the fluid neighbours the first sweep found for each fluid particle
// (sorted indices, in visiting order), reused by the second sweep's XSPH / continuity sum
// and by merging — positions do not change in between, so the list is exactly what a
// second search finds. Entry k of sorted index i's row is index[(i - n_boundary) *
// row_stride + k * slot_stride]: rows contiguous on the CPU (row_stride = cap, slot_stride
// = 1), interleaved on the GPU (row_stride = 1, slot_stride = fluid count), so a warp's
// lanes touch adjacent words. count > cap: the row overflowed and the second sweep searches
// the grid again.
struct NeighborListView {
  uint32_t* index;
  uint16_t* count;
  uint32_t cap;
  uint32_t row_stride;
  uint32_t slot_stride;
  // The CPU's compact form: each row holds the hit masks of the first sweep's search
  // (GridView::HitRecord: a word per chunk of 32 candidates, ~4x fewer bytes than an
  // index per neighbour) instead of the neighbours' indices; replayed over the same rows
  // of the grid with the search's radius^2, radius2.
  bool hit_masks = false;
  float radius2 = 0.0f;
};

// Index layout of a step: [0, n_boundary) boundary particles, sorted by cell once (every
// step again when a body moves); [n_boundary, n_active) fluid sorted by cell this step;
// [n_active, n_total) fluid removed from the run.
struct StepViews {
  uint32_t n_total;
  uint32_t n_boundary;
  uint32_t n_active;
  // This step's sorted state.
  const Vec4* pos;     // x, material
  const Vec4* velrho;  // v, rho
  const uint32_t* id;
  const float* p_over_rho2;    // P / rho^2 of each particle (the pressure term of Eq. 4)
  const int32_t* index_of_id;  // id -> sorted index
  // First sweep's outputs.
  Vec4* vstar;          // v*, and rho after sweep 1 (symplectic: without continuity yet)
  float* vstar_volume;  // m / rho of v*'s density: a neighbour's XSPH weight, once per particle
  float* dt_bound;      // per-particle time step bound (fluid), 1e30 otherwise
  // By fluid id: the predicted position x + dt v* and material (pos.w), w = kOutOfRun for
  // particles removed from the run; the second sweep's connection loop reads a partner
  // here with one load instead of index_of_id -> pos, v*. Null: it takes that path.
  Vec4* pred_by_id = nullptr;
  // Second sweep's outputs: the next step's state (still in this step's order).
  Vec4* pos_out;
  Vec4* velrho_out;
  // Verlet (p.verlet): the previous step's v, rho (this step's order) and where this
  // step's go (the next state's order); the first sweep then writes the whole next state.
  const Vec4* prev = nullptr;
  Vec4* prev_out = nullptr;
  int verlet_euler = 1;  // this step is the scheme's Euler step (from v^n, rho^n)
  // Moving bodies (InitialState::bodies, body_ref; null: none) and the time this step ends
  // at, where the wall stages put them.
  const BodyMotion* bodies = nullptr;
  const Vec4* body_ref = nullptr;
  double time_next = 0.0;
  // p.wall_extrapolated with a viscosity (stages.h, update_wall): by sorted index, the
  // velocity each wall particle's fluid neighbours' viscous term sees (w unused); null
  // otherwise (the viscosity sees the wall's own velocity).
  Vec4* wall_v = nullptr;
  ConnectionView conn;
  BoundaryConnectionView bconn;
  MergeView merge;
  NeighborListView nlist{nullptr, nullptr, 0, 0, 1};  // set only by executors that keep lists
};

}  // namespace vesph
