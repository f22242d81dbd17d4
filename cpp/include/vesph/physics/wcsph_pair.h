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
struct MuMax {
  float num = 0.0f;  // |v_ij . x_ij| of the largest so far
  float den = 1.0f;  // its r^2 + 0.01 h^2
  VESPH_HD VESPH_INLINE void add(float vx_abs, float d) {
    if (vx_abs * den > num * d) {
      num = vx_abs;
      den = d;
    }
  }
  VESPH_HD VESPH_INLINE float value(float h) const { return h * num / den; }
};

// What the first sweep gathers for particle i.
struct ForceAccumulator {
  float drho_dt;  // continuity (Eq. 2)
  Vec3 acc;       // pressure + artificial viscosity acceleration (Eq. 4), gravity added later
  MuMax mu;       // for the CFL step
};

struct PairGeometry {
  Vec3 x_ij;   // x_i - x_j
  float r2;    // |x_ij|^2
  float r;     // |x_ij|
  float f;     // kernel factor F(r): grad_i W_ij = x_ij f
};

VESPH_HD VESPH_INLINE PairGeometry make_pair(const WendlandC2& k, const Vec3& x_ij, float r2) {
  PairGeometry g;
  g.x_ij = x_ij;
  g.r2 = r2;
  g.r = sqrtf(r2);
  g.f = k.grad_factor(g.r);
  return g;
}

// drho_i/dt += m_j v_ij . grad_i W_ij                                    (seed Eq. 2)
VESPH_HD VESPH_INLINE float continuity_term(const SphParams& p, const PairGeometry& g,
                                            const Vec3& v_ij) {
  return p.mass * dot(v_ij, g.x_ij) * g.f;
}

// Molteni-Colagrossi delta-SPH diffusion, fluid-fluid pairs only:
// drho_i/dt += 2 delta h c0 (rho_j - rho_i) (x_ji . grad_i W_ij) / (r^2 + 0.01 h^2) m_j / rho_j
VESPH_HD VESPH_INLINE float density_diffusion_term(const SphParams& p, const PairGeometry& g,
                                                   float rho_i, float rho_j) {
  const float eta2 = 0.01f * p.h * p.h;
  return 2.0f * p.delta * p.h * p.c0 * (rho_j - rho_i) * (-g.r2 * g.f) / (g.r2 + eta2) *
         p.mass / rho_j;
}

// a_i += -m_j (P_i / rho_i^2 + P_j / rho_j^2 + Pi_ij) grad_i W_ij        (seed Eq. 4)
// with Monaghan's Pi_ij = -alpha c0 mu_ij / rho_ij for approaching pairs (alpha = 0: off),
// mu_ij = h v_ij . x_ij / (r^2 + 0.01 h^2), rho_ij = (rho_i + rho_j) / 2.
VESPH_HD VESPH_INLINE Vec3 momentum_term(const SphParams& p, const PairGeometry& g,
                                         const Vec3& v_ij, float rho_i, float p_over_rho2_i,
                                         float rho_j, float p_over_rho2_j, MuMax* mu_max) {
  const float eta2 = 0.01f * p.h * p.h;
  const float vx = dot(v_ij, g.x_ij);
  const float den = g.r2 + eta2;
  mu_max->add(fabsf(vx), den);
  float coef = p_over_rho2_i + p_over_rho2_j;
  if (p.alpha > 0.0f && vx < 0.0f) {
    const float mu = p.h * vx / den;
    coef += -p.alpha * p.c0 * mu / (0.5f * (rho_i + rho_j));
  }
  return (-p.mass * coef * g.f) * g.x_ij;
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
