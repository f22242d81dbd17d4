// Constants of one simulation, derived once on the host and passed by value to every
// stage (plain struct: it lives in kernel parameters on the GPU, on the stack on the CPU).
#pragma once

#include <cstdint>

#include "vesph/core/vec.h"

namespace vesph {

// Most distinct (correction, xsph_eps) materials one scene may use.
constexpr int kMaxMaterials = 16;
// Capacity of a fluid particle's boundary ("stick") connection list.
constexpr int kMaxBoundaryConnections = 16;
// Slots beyond the initial connections kept free for merging.
constexpr unsigned kMergeSpareSlots = 12;
// Most connection slots a fluid particle may have (its count is a uint8).
constexpr unsigned kMaxConnectionSlots = 255;
// The initial connections take pairs to this fraction beyond the connection radius: on the
// lattice whole shells of neighbours lie at it (dp, sqrt(2) dp, 2 dp), which float32
// rounding of their positions would otherwise take about half of; far below the gap to the
// next shell. (Python reads it from the core: estimate_connection_slots, lattice_pairs.)
constexpr float kConnectionRadiusSlack = 1.0e-5f;

// A fluid material: the connection stiffness c of Takahashi et al. 2016 (Eq. 9), the XSPH
// coefficient eps (Eq. 6), and connection control (0 = off for each).
struct Material {
  float correction;       // c in [0, 1]: fraction of a connection's stretch removed per step
  float xsph_eps;         // eps in [0, 1]
  float break_stretch;    // a connection breaks beyond this multiple of its rest length
  float yield_ratio;      // plasticity: strain tolerated before the rest length creeps
  float plasticity_rate;  // plasticity: creep rate alpha (1/s)
  int merge;              // 1: new connections form with particles that come within reach
};

struct SphParams {
  // Kernel and lattice.
  float dp;        // particle spacing (m)
  float h;         // smoothing length (m); support radius 2h
  float mass;      // particle mass rho0 dp^3 (kg), same for fluid and boundary
  // Equation of state (Tait, seed Eq. 3).
  float rho0;      // reference density (kg/m^3)
  float c0;        // speed of sound (m/s)
  float B;         // c0^2 rho0 / 7 (Pa); the Tait exponent is fixed at 7
  Vec3 gravity;    // (m/s^2)
  // Optional terms (0 = off).
  float alpha;     // Monaghan artificial viscosity
  float delta;     // Molteni-Colagrossi density diffusion
  // Kinematic viscosity nu (m^2/s) of the fluid, Monaghan's (2005) form of a physical
  // viscosity (wcsph_pair.h: momentum_term); walls see it too (no-slip).
  float nu = 0.0f;
  // 0 (the seed's step): drho/dt from v in the first sweep, with the force — explicit Euler
  // for the pressure-density coupling, which only damping (XSPH, delta-SPH, viscosity)
  // keeps stable. 1: drho/dt from v* in the second sweep (symplectic Euler), stable alone.
  int symplectic_density = 0;
  // 1: DualSPHysics' Verlet scheme (simulation.integrator = "verlet"): v and rho leap over
  // two steps from the derivatives of the middle one, x^{n+1} = x^n + dt v^n + dt^2/2 a^n,
  // with an Euler step every verlet_steps steps (and the first); one neighbour sweep per
  // step. Newtonian fluid only: no XSPH, no connections (the scene checks).
  int verlet = 0;
  int verlet_steps = 40;
  // How walls act on the fluid: 0 (the seed's dynamic boundary, DualSPHysics' DBC): a wall
  // particle's density by continuity with its fluid neighbours, clamped to rho >= rho0 (it
  // keeps the compression it once had), the viscosity seeing the wall's own velocity;
  // 1 (simulation.boundary = "adami"): each step from the fluid around it (Adami, Hu and
  // Adams 2012; stages.h: update_wall), its pressure extrapolated, the viscosity seeing
  // the fluid's velocity mirrored through the wall's.
  int wall_extrapolated = 0;
  // Connections (Takahashi et al. 2016).
  float connection_radius;  // (m), at most 2h
  float dt_ref;             // reference step of c (s); 0 = c applies per step as is
  int stick;                // 1 = fluid-boundary connections rebuilt (seed Eq. 10)
  int connection_control;   // 1 = some material breaks or yields connections
  int merging;              // 1 = some material forms new connections
  int n_materials;
  Material materials[kMaxMaterials];
  // Particles with id < n_fluid are fluid, the rest boundary.
  uint32_t n_fluid;
  // Fluid with id < n_owned bounds the time step: all of it in a single-domain run; a rank
  // of a decomposed run (vesph.distributed) owns ids [0, n_owned) and the rest are ghosts.
  uint32_t n_owned = 0xffffffffu;
  // Fluid outside [box_min, box_max] is removed from the run.
  Vec3 box_min, box_max;
};

// Adami's walls with a viscosity: each wall particle carries the no-slip velocity the
// viscous term sees (StepViews::wall_v, a Vec4 per wall particle).
inline bool walls_carry_noslip_velocity(const SphParams& p) {
  return p.wall_extrapolated && p.nu > 0.0f;
}

// connection_control and merging from p.materials[0, n_materials): whether any material
// breaks or yields connections, whether any forms new ones.
inline void set_material_flags(SphParams& p) {
  p.connection_control = 0;
  p.merging = 0;
  for (int m = 0; m < p.n_materials; ++m) {
    const Material& mat = p.materials[m];
    p.connection_control |= (mat.break_stretch > 0.0f || mat.yield_ratio > 0.0f) ? 1 : 0;
    p.merging |= mat.merge ? 1 : 0;
  }
}

}  // namespace vesph
