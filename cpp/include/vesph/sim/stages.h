// The stages of one step (SPEC §2), each a function of one particle i that writes only
// particle i's outputs. Backends are executors: they call these for every i (an OpenMP
// loop, a CUDA kernel) and do the sorting; the physics lives here and in physics/, once.
#pragma once

#include <cstdint>

#include "vesph/core/vec.h"
#include "vesph/neighbors/cell_grid.h"
#include "vesph/physics/connections_takahashi2016.h"
#include "vesph/physics/eos_tait.h"
#include "vesph/physics/kernel_wendland.h"
#include "vesph/physics/sph_params.h"
#include "vesph/physics/wcsph_pair.h"
#include "vesph/physics/xsph.h"
#include "vesph/sim/particle_views.h"

namespace vesph {

// Stage 1 key of a fluid particle: its cell, or n_cells when it left the box (or is not
// finite), which sorts it behind every cell and out of the run.
VESPH_HD VESPH_INLINE uint32_t cell_key(const SphParams& p, const GridGeometry& geo,
                                        const Vec4& pos) {
  const Vec3 x = xyz(pos);
  if (!inside_box(x, p.box_min, p.box_max)) return geo.n_cells();
  int cx, cy, cz;
  geo.cell_of(x, &cx, &cy, &cz);
  return geo.index(cx, cy, cz);
}

// Verlet (p.verlet): whether the step that starts after `step` steps is the scheme's Euler
// step (the first, then every verlet_steps).
VESPH_HD VESPH_INLINE int verlet_euler_step(const SphParams& p, int64_t step) {
  return step % p.verlet_steps == 0 ? 1 : 0;
}

// The two grids of a step: fluid (rebuilt every step) and boundary (built once, or every
// step when a body moves).
struct StepGrids {
  GridView fluid;
  GridView boundary;
};

// Replays fluid particle i's row of s.nlist: fn(j, pos_j, r2) for each listed neighbour,
// in the order the first sweep found them, r2 computed as the grid query does. False (and
// no call) when the row overflowed: the caller searches the grid instead.
template <class Fn>
VESPH_HD VESPH_INLINE bool replay_neighbor_list(uint32_t i, const Vec3& x_i, const GridView& fluid,
                                                const StepViews& s, Fn&& fn) {
  const uint32_t n_listed = s.nlist.count[i - s.n_boundary];
  if (n_listed > s.nlist.cap) return false;
  const uint32_t* list = s.nlist.index + size_t(i - s.n_boundary) * s.nlist.row_stride;
#if !defined(__CUDA_ARCH__)
  if (s.nlist.hit_masks) {
    fluid.replay_hits(x_i, s.pos, s.nlist.radius2, list,
                      [&](uint32_t j, const Vec4& pos_j, const Vec3&, float r2)
                          VESPH_LAMBDA_INLINE { fn(j, pos_j, r2); });
    return true;
  }
#else
  (void)fluid;
#endif
  for (uint32_t c = 0; c < n_listed; ++c) {
    const uint32_t j = list[size_t(c) * s.nlist.slot_stride];
    const Vec4 pos_j = s.pos[j];
    fn(j, pos_j, pair_r2(pair_offset(x_i, pos_j)));
  }
  return true;
}

// Stage 1 (with the reorder): P_i / rho_i^2, read by every neighbour in stage 2.
VESPH_HD VESPH_INLINE float pressure_over_rho2(const SphParams& p, float rho) {
  return tait_pressure(p, rho) / (rho * rho);
}

// A wall particle's density after the step: continuity from its fluid neighbours'
// velocities `vel` (v in the paper's step, v* in the symplectic one) relative to its own
// v_i (0 on a static wall), clamped to rho >= rho0.
VESPH_HD VESPH_INLINE float wall_density(uint32_t i, const Vec3& x_i, const Vec3& v_i, float rho_i,
                                         const SphParams& p, const WendlandC2& k,
                                         const GridView& fluid, const StepViews& s, const Vec4* vel,
                                         float dt) {
  float drho_dt = 0.0f;
  fluid.for_each_neighbor(i, x_i, s.pos, k.support2,
                          [&](uint32_t j, const Vec4&, const Vec3& x_ij, float r2) {
                            const Vec3 v_ij = v_i - xyz(vel[j]);
                            drho_dt += continuity_term(p, make_pair(k, x_ij, r2), v_ij);
                          });
  return clamp_boundary_density(p, rho_i + drho_dt * dt);
}

// A wall particle's acceleration at time t: its body's (0 on a static wall).
VESPH_HD VESPH_INLINE Vec3 wall_acceleration(const Vec4& pos_i, uint32_t i, const SphParams& p,
                                             const StepViews& s, double t) {
  const int body = body_of(pos_i);
  if (body == 0 || !s.bodies) return Vec3{0.0f, 0.0f, 0.0f};
  return body_acceleration(s.bodies[body - 1], xyz(s.body_ref[s.id[i] - p.n_fluid]), t);
}

// Stage 1b (p.wall_extrapolated: simulation.boundary = "adami"; after the reorder,
// before sweep 1): wall particle i from the fluid around it at the step's start (Adami,
// Hu and Adams 2012, J. Comput. Phys. 231, 7057):
//  * its pressure, the fluid's extrapolated to it with the hydrostatic difference (Eq. 27)
//      P_w = (sum_f P_f W_wf + (g - a_w) . sum_f rho_f (x_w - x_f) W_wf) / sum_f W_wf,
//    at least 0 (walls only push), and its density rho(P_w) by the Tait equation (rho0
//    with no fluid within 2h), into velrho[i].w and p_over_rho2[i];
//  * the velocity the physical viscosity sees at it (Eq. 22-23), the fluid's mirrored
//    through the wall's, 2 v_w - sum_f v_f W_wf / sum_f W_wf, into s.wall_v[i]: the wall
//    is no-slip at its surface rather than at its particles.
// Unlike continuity it keeps no memory: a wall that once held a deep column does not hold
// up the thin layer that later flows over it (it floated on the walls' stored
// compression, and slipped: docs/PHYSICS.md). a_w: the wall's acceleration at t (0 on a
// static wall). Reads only fluid particles' state, writes only wall i's.
VESPH_HD VESPH_INLINE void update_wall(uint32_t i, const SphParams& p, const WendlandC2& k,
                                       const GridView& fluid, const StepViews& s, double t,
                                       Vec4* velrho, float* p_over_rho2) {
  const Vec4 pos_i = s.pos[i];
  const Vec3 x_i = xyz(pos_i);
  float sum_w = 0.0f, sum_pw = 0.0f;
  Vec3 sum_rho_x{0.0f, 0.0f, 0.0f}, sum_v{0.0f, 0.0f, 0.0f};
  fluid.for_each_neighbor(i, x_i, s.pos, k.support2,
                          [&](uint32_t j, const Vec4&, const Vec3& x_ij, float r2) {
                            const float w = k.w(sqrtf(r2));
                            const Vec4 vr_j = s.velrho[j];
                            sum_w += w;
                            sum_pw += tait_pressure(p, vr_j.w) * w;
                            sum_rho_x += x_ij * (vr_j.w * w);
                            sum_v += xyz(vr_j) * w;
                          });
  const Vec3 v_i = xyz(velrho[i]);
  float rho = p.rho0;
  Vec3 v_wall = v_i;
  if (sum_w > 0.0f) {
    const Vec3 a_w = wall_acceleration(pos_i, i, p, s, t);
    const float pressure = (sum_pw + dot(p.gravity - a_w, sum_rho_x)) / sum_w;
    if (pressure > 0.0f) rho = tait_density(p, pressure);
    v_wall = 2.0f * v_i - sum_v * (1.0f / sum_w);
  }
  velrho[i].w = rho;
  p_over_rho2[i] = pressure_over_rho2(p, rho);
  if (s.wall_v) s.wall_v[i] = make_vec4(v_wall, 0.0f);
}

// Stage 1c (floating bodies; after the walls' update, before sweep 1): the force on wall
// particle i of a floating body from the step's start state:
//  * the reaction to each fluid neighbour j's pressure and viscous terms from i in stage 2
//    (m a_ji, the pair written from i's side: the same coefficient, x_ij = -x_ji, so the
//    pair's momentum balances), m the particles' mass;
//  * contact with another body's wall particle k (static walls, moving or floating bodies)
//    closer than dp: a normal spring-dashpot N = K (dp - r) - D v_ik . n, n = x_ik / r,
//    pushing only, K = m c0^2 / dp^2 (the fluid's own stiffness: rho0 c0^2 on a face dp^2
//    over a strain (dp - r) / dp), D = 2 sqrt(K m); and Coulomb friction against the
//    tangential slip u = v_ik - (v_ik . n) n, -min(mu N, D |u|) u / |u| (regularised: below
//    the slip speed mu N / D, a drag D u that holds the contact), mu the body's friction
//    (between two floating bodies sqrt(mu_1 mu_2), as the pair sees it from both sides).
//    The friction acts at the contact point x_i - x_ik / 2, not at x_i: *couple gets its
//    moment about x_i, so that a pair's tangential forces keep the angular momentum.
VESPH_HD VESPH_INLINE Vec3 floating_force(uint32_t i, const SphParams& p, const WendlandC2& k,
                                          const StepGrids& grids, const StepViews& s,
                                          Vec3* couple) {
  const Vec4 pos_i = s.pos[i];
  const Vec3 x_i = xyz(pos_i);
  const Vec4 vr_i = s.velrho[i];
  const Vec3 v_i = xyz(vr_i);
  const Vec3 v_nu_i = s.wall_v ? xyz(s.wall_v[i]) : v_i;  // (as stage 2's fluid sees it)
  const float p_over_rho2_i = s.p_over_rho2[i];
  Vec3 acc{0.0f, 0.0f, 0.0f};
  MuMax mu;
  grids.fluid.for_each_neighbor(
      i, x_i, s.pos, k.support2, [&](uint32_t j, const Vec4&, const Vec3& x_ij, float r2) {
        const Vec4 vr_j = s.velrho[j];
        acc += momentum_term(p, make_pair(k, x_ij, r2), v_i - xyz(vr_j), v_nu_i - xyz(vr_j), vr_i.w,
                             p_over_rho2_i, vr_j.w, s.p_over_rho2[j], &mu);
      });
  Vec3 force = acc * p.mass;
  *couple = Vec3{0.0f, 0.0f, 0.0f};
  const int body = body_of(pos_i);
  const float friction = s.bodies[body - 1].friction;
  const float stiffness = p.mass * p.c0 * p.c0 / (p.dp * p.dp);
  const float damping = 2.0f * sqrtf(stiffness * p.mass);
  grids.boundary.for_each_neighbor(
      i, x_i, s.pos, p.dp * p.dp, [&](uint32_t j, const Vec4& pos_j, const Vec3& x_ij, float r2) {
        const int body_j = body_of(pos_j);
        if (body_j == body || !(r2 > 0.0f)) return;
        const float r = sqrtf(r2);
        const Vec3 n = x_ij * (1.0f / r);
        const Vec3 v_ij = v_i - xyz(s.velrho[j]);
        const float push = stiffness * (p.dp - r) - damping * dot(v_ij, n);
        if (!(push > 0.0f)) return;
        force += n * push;
        const float mu_ij = body_j > 0 && s.bodies[body_j - 1].floating
                                ? sqrtf(friction * s.bodies[body_j - 1].friction)
                                : friction;
        if (mu_ij > 0.0f) {
          const Vec3 slip = v_ij - n * dot(v_ij, n);
          const float speed = norm(slip);
          if (speed > 0.0f) {
            const Vec3 drag = slip * (-fminf(mu_ij * push, damping * speed) / speed);
            force += drag;
            *couple += cross(x_ij * -0.5f, drag);
          }
        }
      });
  return force;
}

// A wall particle at the end of the step (s.time_next): a moving body's where its motion
// puts it, with that velocity in *v_next; a static wall where it is, at rest.
VESPH_HD VESPH_INLINE Vec4 wall_next(const Vec4& pos_i, uint32_t i, const SphParams& p,
                                     const StepViews& s, Vec3* v_next) {
  const int body = body_of(pos_i);
  if (body == 0 || !s.bodies) {
    *v_next = Vec3{0.0f, 0.0f, 0.0f};
    return pos_i;
  }
  const BodyPoint b =
      body_point(s.bodies[body - 1], xyz(s.body_ref[s.id[i] - p.n_fluid]), s.time_next);
  *v_next = b.v;
  return make_vec4(b.x, pos_i.w);
}

// Stage 2's terms of neighbour j for particle i (seed Eqs. 2, 4, delta-SPH), added to f in
// this order. F: float, or on the CPU 8 particles' lanes (cpu/fluid_lanes.h).
// v_nu: what the physical viscosity sees (v_ij, or a wall's no-slip velocity's).
template <class F>
VESPH_HD VESPH_INLINE void add_pair_terms(const SphParams& p, const WendlandC2& k,
                                          const Vec3T<F>& x_ij, F r2, const Vec3T<F>& v_ij,
                                          const Vec3T<F>& v_nu, F rho_i, F rho_j, F p_over_rho2_i,
                                          F p_over_rho2_j, bool fluid_j, ForceAccumulatorT<F>* f) {
  const PairGeometryT<F> g = make_pair(k, x_ij, r2);
  if (!p.symplectic_density) f->drho_dt += continuity_term(p, g, v_ij);
  if (fluid_j && p.delta > 0.0f) f->drho_dt += density_diffusion_term(p, g, rho_i, rho_j);
  f->acc += momentum_term(p, g, v_ij, v_nu, rho_i, p_over_rho2_i, rho_j, p_over_rho2_j, &f->mu);
}

template <class F>
VESPH_HD VESPH_INLINE void add_pair_terms(const SphParams& p, const WendlandC2& k,
                                          const Vec3T<F>& x_ij, F r2, const Vec3T<F>& v_ij, F rho_i,
                                          F rho_j, F p_over_rho2_i, F p_over_rho2_j, bool fluid_j,
                                          ForceAccumulatorT<F>* f) {
  add_pair_terms(p, k, x_ij, r2, v_ij, v_ij, rho_i, rho_j, p_over_rho2_i, p_over_rho2_j, fluid_j,
                 f);
}

// Sweep 1's sums over fluid particle i's fluid neighbours, when an executor has them
// already (the CPU's 8-lane pair loop): its list is written, its count not yet.
struct FluidSums {
  ForceAccumulator f;
  uint32_t n_listed;
  uint32_t n_near;
};

// Stage 2 + 3: continuity for every particle, momentum for fluid, then
//   v*_i = v_i + a_i dt (seed Eq. 5), rho_i += drho_i/dt dt, boundary rho >= rho0,
// and the particle's CFL bound. With p.symplectic_density the continuity sum (not the
// density diffusion) moves to stage 4-5, where it uses v*; rho here is then partial.
// Fluid sums visit fluid neighbours first, then boundary ones; walls see only fluid.
// kRecord: also write fluid i's fluid neighbours to s.nlist (an executor's option).
// kCountNear (merging on): count the fluid neighbours within the connection radius
// (<= 2h) into s.merge.near, merging's first question, so it needs no search of its own.
// kVerlet (p.verlet on): this is the whole step: it writes the next state (pos_out, velrho_out,
// prev_out) and the executor runs no stage 4-5.
// pre (CPU): i's fluid sums, already computed (the 8-lane loop, from index lists or scratch
// rows): no fluid search here.
template <bool kRecord = false, bool kCountNear = false, bool kVerlet = false>
VESPH_HD VESPH_INLINE void interact_particle(uint32_t i, const SphParams& p, const WendlandC2& k,
                                             const StepGrids& grids, const StepViews& s, float dt,
                                             const FluidSums* pre = nullptr) {
  if (i >= s.n_active) {  // removed particles keep their last state
    // (dt_bound written in each branch: hoisted, nvcc spills in one sweep variant.)
    if constexpr (kVerlet) {  // the whole next state is written here (there is no second sweep)
      s.pos_out[i] = s.pos[i];
      s.velrho_out[i] = s.velrho[i];
      s.prev_out[i] = s.prev[i];
      s.dt_bound[i] = 1e30f;
    } else {
      s.vstar[i] = s.velrho[i];
      s.vstar_volume[i] = xsph_volume(p, s.velrho[i].w);
      s.dt_bound[i] = 1e30f;
      if (s.pred_by_id) s.pred_by_id[s.id[i]] = Vec4{0.0f, 0.0f, 0.0f, kOutOfRun};
    }
    return;
  }
  const Vec4 pos_i = s.pos[i];
  const Vec4 vr_i = s.velrho[i];
  const Vec3 x_i = xyz(pos_i);
  const Vec3 v_i = xyz(vr_i);
  const float rho_i = vr_i.w;
  // Verlet: v and rho advance from the previous step's values over 2 dt (dt on its Euler
  // steps), from the derivatives at this step's state.
  const Vec4 base_i = kVerlet && !s.verlet_euler ? s.prev[i] : vr_i;
  const float dt_leap = kVerlet && !s.verlet_euler ? 2.0f * dt : dt;

  if (!is_fluid(pos_i)) {
    // A wall particle: its density now, or in stage 4-5 from v* (symplectic), by
    // continuity; extrapolated from the fluid, it is the one update_wall set. Its v* is
    // its velocity (0 unless its body moves).
    const float rho_new =
        p.wall_extrapolated || p.symplectic_density
            ? rho_i
            : wall_density(i, x_i, v_i, base_i.w, p, k, grids.fluid, s, s.velrho, dt_leap);
    if constexpr (kVerlet) {
      Vec3 v_next;
      s.pos_out[i] = wall_next(pos_i, i, p, s, &v_next);
      s.velrho_out[i] = make_vec4(v_next, rho_new);
      s.prev_out[i] = vr_i;
      s.dt_bound[i] = 1e30f;
      return;
    }
    s.vstar[i] = make_vec4(v_i, rho_new);
    s.vstar_volume[i] = xsph_volume(p, rho_new);
    s.dt_bound[i] = 1e30f;
    return;
  }

  const float p_over_rho2_i = s.p_over_rho2[i];
  ForceAccumulator f{0.0f, Vec3{0.0f, 0.0f, 0.0f}, MuMax{}};
  // A wall neighbour on Adami's walls with a viscosity: the viscosity sees its no-slip
  // velocity (update_wall), the other terms its own.
  auto pair = [&](uint32_t j, Vec3 x_ij, float r2, bool fluid_j) {
    const Vec4 vr_j = s.velrho[j];
    const Vec3 v_ij = v_i - xyz(vr_j);
    add_pair_terms(p, k, x_ij, r2, v_ij, !fluid_j && s.wall_v ? v_i - xyz(s.wall_v[j]) : v_ij,
                   rho_i, vr_j.w, p_over_rho2_i, s.p_over_rho2[j], fluid_j, &f);
  };
  uint32_t n_listed = 0, n_near = 0;
  uint32_t* list =
      kRecord ? s.nlist.index + size_t(i - s.n_boundary) * s.nlist.row_stride : nullptr;
  const float conn_r2 = p.connection_radius * p.connection_radius;
  auto fluid_pair = [&](uint32_t j, Vec3 x_ij, float r2) VESPH_LAMBDA_INLINE {
    if constexpr (kCountNear) n_near += r2 < conn_r2 ? 1u : 0u;
    pair(j, x_ij, r2, true);
  };
  auto fluid_neighbor = [&](uint32_t j, const Vec4&, Vec3 x_ij, float r2) VESPH_LAMBDA_INLINE {
    if constexpr (kRecord) {
#if !defined(__CUDA_ARCH__)
      if (list)  // an index per neighbour (null when the hit masks are recorded instead)
#endif
      {
        if (n_listed < s.nlist.cap) list[size_t(n_listed) * s.nlist.slot_stride] = j;
        ++n_listed;
      }
    }
    fluid_pair(j, x_ij, r2);
  };
#if !defined(__CUDA_ARCH__)
  if (pre) {
    f = pre->f;
    n_listed = pre->n_listed;
    n_near = pre->n_near;
  } else
#else
  (void)pre;
#endif
#if defined(VESPH_SIMD8)
      if (kRecord && !s.nlist.hit_masks && s.nlist.slot_stride == 1 && grids.fluid.collects()) {
    // The list first (a branch-free scan), then the pairs in its order: the same
    // neighbours, order and values as the hit loop below.
    n_listed = grids.fluid.collect(i, x_i, k.support2, list, s.nlist.cap);
    if (n_listed <= s.nlist.cap) {
      for (uint32_t c = 0; c < n_listed; ++c) {
        const uint32_t j = list[c];
        const Vec3 x_ij = pair_offset(x_i, s.pos[j]);
        fluid_pair(j, x_ij, pair_r2(x_ij));
      }
    } else {  // the row overflowed: the pairs from a search (sweep 2 searches too)
      grids.fluid.for_each_neighbor(i, x_i, s.pos, k.support2,
                                    [&](uint32_t j, const Vec4&, Vec3 x_ij, float r2)
                                        VESPH_LAMBDA_INLINE { fluid_pair(j, x_ij, r2); });
    }
  } else
#endif
#if !defined(__CUDA_ARCH__)
      if (kRecord && s.nlist.hit_masks) {  // the search's hit masks (CPU)
    GridView::HitRecord rec{list, s.nlist.cap, 0};
    list = nullptr;
    grids.fluid.for_each_neighbor_recorded(i, x_i, s.pos, k.support2, &rec, fluid_neighbor);
    n_listed = rec.n;
  } else
#endif
  {
    grids.fluid.for_each_neighbor(i, x_i, s.pos, k.support2, fluid_neighbor);
  }
  if constexpr (kRecord)
    s.nlist.count[i - s.n_boundary] =
        static_cast<uint16_t>(n_listed <= s.nlist.cap ? n_listed : s.nlist.cap + 1);
  if constexpr (kCountNear)
    s.merge.near[i - s.n_boundary] = static_cast<uint16_t>(n_near > 65535u ? 65535u : n_near);

  grids.boundary.for_each_neighbor(
      i, x_i, s.pos, k.support2,
      [&](uint32_t j, const Vec4&, Vec3 x_ij, float r2) { pair(j, x_ij, r2, false); });

  const uint32_t id_i = s.id[i];
  s.dt_bound[i] = id_i < p.n_owned ? particle_time_step(p, f.acc, f.mu.value(p.h)) : 1e30f;
  if constexpr (kVerlet) {
    // v^{n+1} = v^{n-1} + 2 dt a^n, rho^{n+1} = rho^{n-1} + 2 dt drho^n (Euler steps: from
    // v^n, rho^n over dt), x^{n+1} = x^n + dt v^n + dt^2/2 a^n: the next state, complete.
    const Vec3 a = f.acc + p.gravity;
    s.velrho_out[i] = make_vec4(xyz(base_i) + a * dt_leap, base_i.w + f.drho_dt * dt_leap);
    s.prev_out[i] = vr_i;
    s.pos_out[i] = make_vec4(x_i + dt * v_i + (0.5f * dt * dt) * a, pos_i.w);
    return;
  }
  // v*_i = v_i + (a_i + g) dt                                               (seed Eq. 5)
  const Vec3 vstar = v_i + (f.acc + p.gravity) * dt;
  const float rho_new = rho_i + f.drho_dt * dt;
  s.vstar[i] = make_vec4(vstar, rho_new);
  s.vstar_volume[i] = xsph_volume(p, rho_new);
  // p_i = x_i + dt v*_i, as the connection loop of stage 4-5 computes it     (seed Eq. 9)
  if (s.pred_by_id) s.pred_by_id[id_i] = make_vec4(x_i + dt * vstar, pos_i.w);
}

// Stage 3b, stick on (seed Eq. 10): when more boundary particles are within the
// connection radius of fluid particle i than at its last rebuild, connect it to them (the
// first kMaxBoundaryConnections in neighbour order) at their current distance.
// The paper: "updated to the point where the fluid has the highest number of boundary
// neighbour particles".
VESPH_HD VESPH_INLINE void rebuild_boundary_connections(uint32_t i, const SphParams& p,
                                                        const StepGrids& grids,
                                                        const StepViews& s) {
  if (i < s.n_boundary || i >= s.n_active) return;
  const Vec3 x_i = xyz(s.pos[i]);
  const uint32_t id_i = s.id[i];
  const float conn_r2 = p.connection_radius * p.connection_radius;
  uint32_t n_found = 0;
  grids.boundary.for_each_neighbor(i, x_i, s.pos, conn_r2,
                                   [&](uint32_t, const Vec4&, const Vec3&, float) { ++n_found; });
  if (n_found <= s.bconn.best[id_i]) return;
  uint32_t n = 0;
  grids.boundary.for_each_neighbor(i, x_i, s.pos, conn_r2,
                                   [&](uint32_t j, const Vec4&, const Vec3&, float r2) {
                                     if (n >= kMaxBoundaryConnections) return;
                                     const size_t slot = size_t(id_i) * kMaxBoundaryConnections + n;
                                     s.bconn.partner[slot] = s.id[j];
                                     s.bconn.rest[slot] = sqrtf(r2);
                                     ++n;
                                   });
  s.bconn.count[id_i] = static_cast<uint8_t>(n);
  s.bconn.best[id_i] = static_cast<uint16_t>(n_found > 65535u ? 65535u : n_found);
}

// The floating body (1..) whose particle is a fluid particle's stuck partner, or 0 (a
// static wall, a moving obstacle).
VESPH_HD VESPH_INLINE int floating_body_of(const Vec4& pos_k, const StepViews& s) {
  const int body = body_of(pos_k);
  return body > 0 && s.bodies && s.bodies[body - 1].floating ? body : 0;
}

// The correction C of fluid particle i's stuck connection in `slot` to wall particle k
// (sorted index): seed Eq. 10 between i's predicted position pred_i and the wall's
// x_k + dt v_k (*pred_k), with i's coefficient c_i (c_k = c_i).
VESPH_HD VESPH_INLINE Vec3 stuck_correction(const StepViews& s, size_t slot, uint32_t k,
                                            const Vec3& pred_i, float c_i, float dt, Vec3* pred_k) {
  *pred_k = xyz(s.pos[k]) + dt * xyz(s.vstar[k]);
  return connection_correction(pred_i - *pred_k, s.bconn.rest[slot], c_i, 1.0f / dt);
}

// The share of a stuck connection's correction C that the fluid particle takes from
// floating body m, position-based dynamics' split of a constraint between two masses:
//   dv_i = C / (1 + m N w_k),  w_k = 1/M + (r x n) . I^-1 (r x n)
// with m the fluid particle's mass, M and I^-1 the body's (world frame), r from its centre
// to the wall particle (predicted: pred_k), n the connection's direction p_ik and N the
// body's stuck connections that pull this step (count_floating_pulls); the body takes the
// opposite momentum (stage 3c). One connection alone closes C (both ends' velocities
// change by the pair's share); the body's N connections, in one pass, close at most C
// together where they all pull one way, and never overshoot.
VESPH_HD VESPH_INLINE float floating_share(const SphParams& p, const BodyMotion& m,
                                           const Vec3& pred_k, const Vec3& p_ik) {
  const float d = norm(p_ik);
  float w = float(1.0 / m.mass);
  if (d > 0.0f) {
    const Vec3 u = cross(pred_k - m.pull_center, p_ik * (1.0f / d));
    w += dot(u, symmetric_times(m.inv_inertia, u));
  }
  return 1.0f / (1.0f + p.mass * m.stuck * w);
}

// The velocity change of fluid particle i (predicted position pred_i, coefficient c_i)
// from its stuck connection in `slot` to wall particle k: all of C from a static or moving
// wall (infinite mass: factor 1), its floating_share of C from a floating body.
VESPH_HD VESPH_INLINE Vec3 stuck_pull(const SphParams& p, const StepViews& s, size_t slot,
                                      uint32_t k, const Vec3& pred_i, float c_i, float dt) {
  Vec3 pred_k;
  const Vec3 dv = stuck_correction(s, slot, k, pred_i, c_i, dt, &pred_k);
  const int body = floating_body_of(s.pos[k], s);
  return body == 0 ? dv : dv * floating_share(p, s.bodies[body - 1], pred_k, pred_i - pred_k);
}

// fn(body, slot, k) for each of fluid particle i's stuck connections to a floating body
// (body 1.., k the wall particle's sorted index).
template <class Fn>
VESPH_HD VESPH_INLINE void for_each_floating_stuck(uint32_t i, const StepViews& s, Fn&& fn) {
  if (i < s.n_boundary || i >= s.n_active) return;
  const uint32_t id_i = s.id[i];
  const uint32_t n_b = s.bconn.count[id_i];
  for (uint32_t c = 0; c < n_b; ++c) {
    const size_t slot = size_t(id_i) * kMaxBoundaryConnections + c;
    const uint32_t k = static_cast<uint32_t>(s.index_of_id[s.bconn.partner[slot]]);
    const int body = floating_body_of(s.pos[k], s);
    if (body > 0) fn(body, slot, k);
  }
}

// fn(body, C, pred_k, p_ik) for each of fluid particle i's stuck connections to a floating
// body that pulls this step (C != 0: a slack one's correction is 0, and it takes no share
// of the body), with i's predicted position and coefficient as stage 4-5 computes them.
template <class Fn>
VESPH_HD VESPH_INLINE void for_each_floating_pull(uint32_t i, const SphParams& p,
                                                  const StepViews& s, float dt, Fn&& fn) {
  if (i < s.n_boundary || i >= s.n_active || s.bconn.count[s.id[i]] == 0) return;
  const Vec4 pos_i = s.pos[i];
  const Vec3 pred_i = xyz(pos_i) + dt * xyz(s.vstar[i]);
  const float c_i = effective_correction(p, p.materials[material_of(pos_i)].correction, dt);
  for_each_floating_stuck(i, s, [&](int body, size_t slot, uint32_t k) {
    Vec3 pred_k;
    const Vec3 C = stuck_correction(s, slot, k, pred_i, c_i, dt, &pred_k);
    if (C.x != 0.0f || C.y != 0.0f || C.z != 0.0f) fn(body, C, pred_k, pred_i - pred_k);
  });
}

// Stage 3c's count: fn(body) for each of fluid particle i's stuck connections that pull a
// floating body this step.
template <class Fn>
VESPH_HD VESPH_INLINE void count_floating_pulls(uint32_t i, const SphParams& p, const StepViews& s,
                                                float dt, Fn&& fn) {
  for_each_floating_pull(i, p, s, dt,
                         [&](int body, const Vec3&, const Vec3&, const Vec3&) { fn(body); });
}

// Stage 3c's sums: fn(body, j, h) for each of them, the momentum j = -m dv_i the body takes
// (dv_i: C times floating_share, as stuck_pull gives it to i) and its moment
// h = (x_k - c) x j about the body's centre, x_k the wall particle's predicted position.
template <class Fn>
VESPH_HD VESPH_INLINE void stuck_momenta(uint32_t i, const SphParams& p, const StepViews& s,
                                         float dt, Fn&& fn) {
  for_each_floating_pull(i, p, s, dt,
                         [&](int body, const Vec3& C, const Vec3& pred_k, const Vec3& p_ik) {
                           const BodyMotion& m = s.bodies[body - 1];
                           const Vec3 j = C * floating_share(p, m, pred_k, p_ik) * (-p.mass);
                           fn(body, j, cross(pred_k - m.pull_center, j));
                         });
}

// Stage 4's terms of fluid neighbour j for particle i: XSPH's share and, with
// p.symplectic_density, continuity from v*. F: float, or 8 particles' lanes on the CPU.
template <class F>
VESPH_HD VESPH_INLINE void add_xsph_terms(const SphParams& p, const WendlandC2& k,
                                          const Vec3T<F>& x_ij, F r2, const Vec3T<F>& v_ij,
                                          F volume_j, bool with_xsph, Vec3T<F>* xsph, F* drho_dt) {
  if (with_xsph) *xsph += xsph_term(k, lane_sqrt(r2), v_ij, volume_j);
  if (p.symplectic_density) *drho_dt += continuity_term(p, make_pair(k, x_ij, r2), v_ij);
}

// Stage 4's sums over fluid particle i's listed fluid neighbours, when an executor has them
// already (the CPU's 8-lane loop); xsph is read only where i's material has XSPH.
struct XsphSums {
  Vec3 xsph;
  float drho_dt;
};

// Stage 4 + 5: XSPH from v* (seed Eq. 6), the connection correction from predicted
// positions p = x + dt v* (seed Eqs. 9, 10), then v_i = v_xsph + dv_i and x_i += v_i dt
// (seed Eqs. 7, 8). kList: the XSPH sum replays s.nlist instead of searching the grid
// (same neighbours, same order, same values).
// pre (CPU): i's sums over its listed fluid neighbours, already computed.
template <bool kList = false>
VESPH_HD VESPH_INLINE void correct_particle(uint32_t i, const SphParams& p, const WendlandC2& k,
                                            const StepGrids& grids, const StepViews& s, float dt,
                                            const XsphSums* pre = nullptr) {
  const Vec4 pos_i = s.pos[i];
  const Vec4 vs_i = s.vstar[i];
  if (i >= s.n_active) {  // removed particles frozen
    s.pos_out[i] = pos_i;
    s.velrho_out[i] = vs_i;
    return;
  }
  if (!is_fluid(pos_i)) {  // walls stay put or follow their body's motion
    float rho = vs_i.w;
    if (p.symplectic_density && !p.wall_extrapolated)  // a wall's continuity from fluid v*
      rho = wall_density(i, xyz(pos_i), xyz(vs_i), rho, p, k, grids.fluid, s, s.vstar, dt);
    Vec3 v_next;
    s.pos_out[i] = wall_next(pos_i, i, p, s, &v_next);
    s.velrho_out[i] = make_vec4(v_next, rho);
    return;
  }
  const Vec3 x_i = xyz(pos_i);
  const Vec3 vstar_i = xyz(vs_i);
  const Material mat_i = p.materials[material_of(pos_i)];

  // XSPH (and, with p.symplectic_density, continuity from v*) over the fluid neighbours.
  Vec3 xsph{0.0f, 0.0f, 0.0f};
  float drho_dt = 0.0f;
  const bool with_xsph = mat_i.xsph_eps > 0.0f;
#if !defined(__CUDA_ARCH__)
  if (pre) {
    if (with_xsph) xsph = pre->xsph;
    if (p.symplectic_density) drho_dt = pre->drho_dt;
  } else
#else
  (void)pre;
#endif
      if (with_xsph || p.symplectic_density) {
    auto term = [&](uint32_t j, const Vec4& pos_j, float r2) {
      add_xsph_terms(p, k, pair_offset(x_i, pos_j), r2, vstar_i - xyz(s.vstar[j]),
                     s.vstar_volume[j], with_xsph, &xsph, &drho_dt);
    };
    bool searched = false;
    if constexpr (kList) searched = replay_neighbor_list(i, x_i, grids.fluid, s, term);
    if (!searched)
      grids.fluid.for_each_neighbor(
          i, x_i, s.pos, k.support2,
          [&](uint32_t j, const Vec4& pos_j, const Vec3&, float r2) { term(j, pos_j, r2); });
  }
  if (p.symplectic_density)  // a wall's v* is its velocity
    grids.boundary.for_each_neighbor(
        i, x_i, s.pos, k.support2, [&](uint32_t j, const Vec4&, const Vec3& x_ij, float r2) {
          drho_dt += continuity_term(p, make_pair(k, x_ij, r2), vstar_i - xyz(s.vstar[j]));
        });
  Vec3 v = xsph_apply(mat_i.xsph_eps, vstar_i, xsph);

  // Connection correction.
  const uint32_t id_i = s.id[i];
  const float inv_dt = 1.0f / dt;
  const Vec3 pred_i = x_i + dt * vstar_i;
  const float c_i = effective_correction(p, mat_i.correction, dt);
  const float half_mass = fluid_mass_factor(p.mass, p.mass);
  Vec3 dv{0.0f, 0.0f, 0.0f};
  const uint32_t n_conn = s.conn.count ? s.conn.count[id_i] : 0u;
  uint32_t free_slots = s.conn.stride - n_conn;
  const float conn_r2 = p.connection_radius * p.connection_radius;
  uint32_t near_connected = 0;
  for (uint32_t c = 0; c < n_conn; ++c) {
    // size_t: id * stride passes 2^32 from 143M particles at 30 slots (walls: 268M at 16).
    const size_t slot = size_t(id_i) * s.conn.stride + c;
    float r0 = s.conn.rest[slot];
    if (r0 < 0.0f) {  // broken earlier: a free slot
      ++free_slots;
      continue;
    }
    const uint32_t id_j = s.conn.partner[slot];
    Vec4 pred_j;  // p_j and material
    int32_t j = -1;
    if (s.pred_by_id) {
      pred_j = s.pred_by_id[id_j];
      if (pred_j.w == kOutOfRun) continue;  // partner removed
    } else {
      j = s.index_of_id[id_j];
      if (j < 0 || static_cast<uint32_t>(j) >= s.n_active) continue;  // partner removed
      const Vec4 pos_j = s.pos[j];
      pred_j = make_vec4(xyz(pos_j) + dt * xyz(s.vstar[j]), pos_j.w);
    }
    const int mat_j = material_of(pred_j);
    const float c_j = mat_j == material_of(pos_i)
                          ? c_i
                          : effective_correction(p, p.materials[mat_j].correction, dt);
    const Vec3 p_ij = pred_i - xyz(pred_j);
    if (p.connection_control) {
      const ConnectionControl cc = pair_control(mat_i, p.materials[mat_j]);
      const float length = norm(p_ij);
      if (connection_breaks(cc, length, r0)) {
        s.conn.rest[slot] = -1.0f;
        ++free_slots;
        continue;
      }
      const float r0_new = plastic_rest_length(cc, length, r0, dt);
      if (r0_new != r0) s.conn.rest[slot] = r0_new;  // most steps change no rest length
      r0 = r0_new;
    }
    if (p.merging) {  // the current distance, as merging's neighbour count measures it
      if (j < 0) j = s.index_of_id[id_j];
      near_connected += pair_r2(pair_offset(x_i, s.pos[j])) < conn_r2 ? 1u : 0u;
    }
    dv += connection_correction(p_ij, r0, 0.5f * (c_i + c_j) * half_mass, inv_dt);
  }
  if (p.merging) {
    s.merge.free_slots[i] = static_cast<uint8_t>(free_slots);
    s.merge.near_connected[i] = static_cast<uint8_t>(near_connected);
  }
  if (p.stick) {
    const uint32_t n_b = s.bconn.count[id_i];
    for (uint32_t c = 0; c < n_b; ++c) {
      const size_t slot = size_t(id_i) * kMaxBoundaryConnections + c;
      const uint32_t k_i = static_cast<uint32_t>(s.index_of_id[s.bconn.partner[slot]]);
      dv += stuck_pull(p, s, slot, k_i, pred_i, c_i, dt);
    }
  }
  v += dv;
  s.velrho_out[i] = make_vec4(v, p.symplectic_density ? vs_i.w + drho_dt * dt : vs_i.w);
  s.pos_out[i] = make_vec4(x_i + dt * v, pos_i.w);
}

// Stage 6a, merging on: the partner particle i asks for — its nearest fluid neighbour within
// the connection radius that it is not connected to, both with merging on and a free slot.
// When every fluid neighbour within the radius (counted in stage 2-3) is one of i's live
// connections (counted in stage 4-5: the usual case inside a gel), there is none, and the
// search is skipped. kList: the neighbours come from s.nlist (an executor's
// option; the list holds every fluid neighbour within 2h >= the connection radius).
template <bool kList = false>
VESPH_HD VESPH_INLINE void merge_select(uint32_t i, const SphParams& p, const StepGrids& grids,
                                        const StepViews& s) {
  if (i < s.n_boundary || i >= s.n_active) return;
  s.merge.wanted[i] = -1;
  const Vec4 pos_i = s.pos[i];
  if (!p.materials[material_of(pos_i)].merge || s.merge.free_slots[i] == 0) return;
  const Vec3 x_i = xyz(pos_i);
  const float conn_r2 = p.connection_radius * p.connection_radius;
  // fn(j, pos_j, r2) for each fluid neighbour within the connection radius, in grid order.
  auto for_each_near = [&](auto&& fn) VESPH_LAMBDA_INLINE {
    if constexpr (kList) {
      if (replay_neighbor_list(i, x_i, grids.fluid, s,
                               [&](uint32_t j, const Vec4& pos_j, float r2) {
                                 if (r2 < conn_r2) fn(j, pos_j, r2);
                               }))
        return;
    }
    grids.fluid.for_each_neighbor(i, x_i, s.pos, conn_r2,
                                  [&](uint32_t j, const Vec4& pos_j, const Vec3&, float r2) {
                                    if (r2 < conn_r2) fn(j, pos_j, r2);  // as the list's
                                  });
  };
  // Fluid neighbours within the radius, counted in the first sweep from the same r^2.
  if (s.merge.near[i - s.n_boundary] <= s.merge.near_connected[i]) return;  // all connected
  const uint32_t id_i = s.id[i];
  const uint32_t* row = s.conn.partner + size_t(id_i) * s.conn.stride;
  const float* rest = s.conn.rest + size_t(id_i) * s.conn.stride;
  const uint32_t n_conn = s.conn.count[id_i];
  float best_r2 = conn_r2;
  int32_t best = -1;
  for_each_near([&](uint32_t j, const Vec4& pos_j, float r2) {
    if (r2 >= best_r2 || !p.materials[material_of(pos_j)].merge || s.merge.free_slots[j] == 0)
      return;
    const uint32_t id_j = s.id[j];
    for (uint32_t c = 0; c < n_conn; ++c)
      if (row[c] == id_j && rest[c] >= 0.0f) return;  // already connected
    best_r2 = r2;
    best = static_cast<int32_t>(j);
  });
  s.merge.wanted[i] = best;
}

// Stage 6b: a mutual request becomes a connection at the current distance; both ends add
// it to their own rows, in a broken slot or at the end.
VESPH_HD VESPH_INLINE void merge_apply(uint32_t i, const StepViews& s) {
  if (i < s.n_boundary || i >= s.n_active) return;
  const int32_t j = s.merge.wanted[i];
  if (j < 0 || s.merge.wanted[j] != static_cast<int32_t>(i)) return;
  const uint32_t id_i = s.id[i];
  const size_t base = size_t(id_i) * s.conn.stride;
  uint32_t slot = s.conn.count[id_i];
  for (uint32_t c = 0; c < s.conn.count[id_i]; ++c)
    if (s.conn.rest[base + c] < 0.0f) {
      slot = c;
      break;
    }
  if (slot == s.conn.count[id_i]) s.conn.count[id_i] = static_cast<uint8_t>(slot + 1);
  s.conn.partner[base + slot] = s.id[j];
  s.conn.rest[base + slot] = norm(xyz(s.pos[i]) - xyz(s.pos[j]));
}

}  // namespace vesph
