// Pair terms of weakly compressible SPH (seed Eqs. 2 and 4), one neighbour j of particle i.
// Each function adds to particle i's accumulator only, so a sweep needs no atomics and the
// sum order (the grid's neighbour order) is the same on every backend and thread count.
#pragma once

#include "vesph/core/vec.h"
#include "vesph/physics/kernel_wendland.h"
#include "vesph/physics/sph_params.h"

namespace vesph {

// max_j |mu_ij| = max_j h |v_ij . x_ij| / (r_ij^2 + 0.01 h^2) for the CFL step, without a
// division per pair: the largest fraction so far is kept as (numerator, denominator) and
// compared by cross-multiplying (both positive); one division at the end.
// F: float, or on the CPU 8 lanes of floats (one particle per lane, vec.h): the pair
// functions below are written once for both.
template <class F>
struct MuMaxT {
  F num = 0.0f;  // |v_ij . x_ij| of the largest so far
  F den = 1.0f;  // its r^2 + 0.01 h^2
  VESPH_HD VESPH_INLINE void add(F vx_abs, F d) {
    const auto larger = vx_abs * den > num * d;
    num = select(larger, vx_abs, num);
    den = select(larger, d, den);
  }
  VESPH_HD VESPH_INLINE F value(float h) const { return h * num / den; }
};
using MuMax = MuMaxT<float>;

// What the first sweep gathers for particle i.
template <class F>
struct ForceAccumulatorT {
  F drho_dt;     // continuity (Eq. 2)
  Vec3T<F> acc;  // pressure + artificial viscosity acceleration (Eq. 4), gravity added later
  MuMaxT<F> mu;  // for the CFL step
};
using ForceAccumulator = ForceAccumulatorT<float>;

template <class F>
struct PairGeometryT {
  Vec3T<F> x_ij;  // x_i - x_j
  F r2;           // |x_ij|^2
  F r;            // |x_ij|
  F f;            // kernel factor F(r): grad_i W_ij = x_ij f
};
using PairGeometry = PairGeometryT<float>;

template <class F>
VESPH_HD VESPH_INLINE PairGeometryT<F> make_pair(const WendlandC2& k, const Vec3T<F>& x_ij, F r2) {
  PairGeometryT<F> g;
  g.x_ij = x_ij;
  g.r2 = r2;
  g.r = lane_sqrt(r2);
  g.f = k.grad_factor(g.r);
  return g;
}

// drho_i/dt += m_j v_ij . grad_i W_ij                                    (seed Eq. 2)
template <class F>
VESPH_HD VESPH_INLINE F continuity_term(const SphParams& p, const PairGeometryT<F>& g,
                                        const Vec3T<F>& v_ij) {
  return p.mass * dot(v_ij, g.x_ij) * g.f;
}

// Molteni-Colagrossi delta-SPH diffusion, fluid-fluid pairs only, less the hydrostatic part
// of the density difference (Fourtakas et al. 2019, Comput. Fluids 190, 346: DualSPHysics'
// default density diffusion):
//   drho_i/dt += 2 delta h c0 ((rho_j - rho_i) - rho^H_ji) (x_ji . grad_i W_ij) / (r^2 + 0.01 h^2)
//   m_j / rho_j rho^H_ji = rho_ij g . x_ji / c_ij^2,  c_ij^2 = c0^2 (rho_ij / rho0)^6  (Tait's
//   dP/drho)
// with rho_ij = (rho_i + rho_j) / 2: the density difference a column at rest holds between
// the two (rho g per unit depth, over c^2), antisymmetric in i, j (mass is kept). Without it
// the diffusion of a column's density gradient is one-sided where the kernel is cut (the
// bottom, the free surface), and still water drifted: on Adami's walls its bottom layer sank
// into the floor and leaked through it after 2.5 s (dp = 0.015 m, 0.2 m deep), on dynamic
// walls it blew up (docs/PHYSICS.md).
template <class F>
VESPH_HD VESPH_INLINE F density_diffusion_term(const SphParams& p, const PairGeometryT<F>& g,
                                               F rho_i, F rho_j) {
  const float eta2 = 0.01f * p.h * p.h;
  const F rho_m = 0.5f * (rho_i + rho_j);
  const F ratio = rho_m * (1.0f / p.rho0);
  const F ratio2 = ratio * ratio;
  const F g_x = p.gravity.x * g.x_ij.x + p.gravity.y * g.x_ij.y + p.gravity.z * g.x_ij.z;
  const F hydrostatic = rho_m * g_x / ((p.c0 * p.c0) * (ratio2 * ratio2 * ratio2));  // -rho^H_ji
  return 2.0f * p.delta * p.h * p.c0 * ((rho_j - rho_i) + hydrostatic) * (-g.r2 * g.f) /
         (g.r2 + eta2) * p.mass / rho_j;
}

// a_i += -m_j (P_i / rho_i^2 + P_j / rho_j^2 + Pi_ij + V_ij) grad_i W_ij  (seed Eq. 4)
// with Monaghan's Pi_ij = -alpha c0 mu_ij / rho_ij for approaching pairs (alpha = 0: off),
// mu_ij = h v_ij . x_ij / (r^2 + 0.01 h^2), rho_ij = (rho_i + rho_j) / 2, and a physical
// viscosity V_ij = -2 (d + 2) nu (v_ij . x_ij) / (rho_ij (r^2 + 0.01 h^2)), d = 3, for every
// pair (nu = 0: off): Monaghan's (2005, Rep. Prog. Phys. 68, 1703) physical viscosity, Pi's
// form with alpha c0 h = 2 (d + 2) nu. A central force: it conserves linear and angular
// momentum and leaves a rigid rotation alone; its continuum limit is nu laplacian(v) plus a
// bulk term in div v.
// v_nu: the velocity difference the physical viscosity sees (v_ij, or with a wall's
// no-slip velocity: stages.h, update_wall).
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> momentum_term(const SphParams& p, const PairGeometryT<F>& g,
                                             const Vec3T<F>& v_ij, const Vec3T<F>& v_nu, F rho_i,
                                             F p_over_rho2_i, F rho_j, F p_over_rho2_j,
                                             MuMaxT<F>* mu_max) {
  const float eta2 = 0.01f * p.h * p.h;
  const F vx = dot(v_ij, g.x_ij);
  const F den = g.r2 + eta2;
  mu_max->add(lane_abs(vx), den);
  F coef = p_over_rho2_i + p_over_rho2_j;
  if (p.alpha > 0.0f) {
    auto viscous = [&]() VESPH_LAMBDA_INLINE {
      const F mu = p.h * vx / den;
      return coef + -p.alpha * p.c0 * mu / (0.5f * (rho_i + rho_j));
    };
    if constexpr (sizeof(F) == sizeof(float)) {  // one pair: only approaching pairs divide
      if (vx < 0.0f) coef = viscous();
    } else {
      coef = select(vx < 0.0f, viscous(), coef);
    }
  }
  if (p.nu > 0.0f)
    coef = coef + (-10.0f * p.nu) * dot(v_nu, g.x_ij) / (0.5f * (rho_i + rho_j) * den);
  return (-p.mass * coef * g.f) * g.x_ij;
}

template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> momentum_term(const SphParams& p, const PairGeometryT<F>& g,
                                             const Vec3T<F>& v_ij, F rho_i, F p_over_rho2_i,
                                             F rho_j, F p_over_rho2_j, MuMaxT<F>* mu_max) {
  return momentum_term(p, g, v_ij, v_ij, rho_i, p_over_rho2_i, rho_j, p_over_rho2_j, mu_max);
}

// Time step bound of particle i (the CFL rule of SPEC §1, without the CFL number):
//   min( sqrt(h / |a_i - g|), h / (c0 + mu_max) )
VESPH_HD VESPH_INLINE float particle_time_step(const SphParams& p, const Vec3& acc_no_gravity,
                                               float mu_max) {
  const float a = norm(acc_no_gravity);
  const float dt_force = a > 0.0f ? sqrtf(p.h / a) : 1e30f;
  const float dt_cv = p.h / (p.c0 + mu_max);
  return dt_force < dt_cv ? dt_force : dt_cv;
}

}  // namespace vesph
