// Position-based viscoelastic velocity correction over particle connections
// (Takahashi, Dobashi, Fujishiro and Nishita 2016; seed Eqs. 9 and 10, with the partner's
// mass in the mass factor, as SPEC §1 fixes). With predicted positions p = x + dt v*:
//   dv_i = -(1/dt) sum_{j in C_f(i)} (c_i + c_j)/2 m_j/(m_i + m_j) D_ij p_ij/|p_ij|
//          -(1/dt) sum_{k in C_b(i)} (c_i + c_k)/2               D_ik p_ik/|p_ik|
//   D_ij = max(|p_ij| - r0_ij, 0)          (connections only pull)
// c is the fraction of the stretch removed per step, so stiffness depends on dt; with a
// reference step dt_ref > 0 the per-step coefficient is c_eff = 1 - (1 - c)^(dt / dt_ref),
// which removes the same stretch per unit time at any dt.
#pragma once

#include "vesph/core/vec.h"
#include "vesph/physics/sph_params.h"

namespace vesph {

// Per-step coefficient of a material's c at step dt.
VESPH_HD VESPH_INLINE float effective_correction(const SphParams& p, float c, float dt) {
  if (p.dt_ref <= 0.0f || c <= 0.0f) return c;
  if (c >= 1.0f) return 1.0f;
  return 1.0f - powf(1.0f - c, dt / p.dt_ref);
}

// dv contribution of one connection: p_ij predicted separation, r0 rest length,
// coef = (c_i + c_j)/2 times the mass factor (1/2 for equal fluid masses, 1 for a wall).
VESPH_HD VESPH_INLINE Vec3 connection_correction(const Vec3& p_ij, float r0, float coef,
                                                 float inv_dt) {
  const float d = norm(p_ij);
  const float stretch = d - r0;
  if (!(stretch > 0.0f) || d <= 0.0f) return Vec3{0.0f, 0.0f, 0.0f};
  return (-inv_dt * coef * stretch / d) * p_ij;
}

// Connection control (the seed paper's future work), on the predicted length L = |p_ij|:
// - breaking: L > break_stretch r0 ends the connection (break_stretch 0: never);
// - plasticity (Clavet, Beaudoin and Poulin 2005): beyond the yield strain gamma the rest
//   length creeps toward L at rate alpha:
//     L > (1 + gamma) r0:  r0 += dt alpha (L - (1 + gamma) r0)
//     L < (1 - gamma) r0:  r0 -= dt alpha ((1 - gamma) r0 - L)
//   with dt alpha clamped to 1/(1 + gamma) (1/(1 - gamma)): at most one step's full relaxation,
//   r0 = L/(1 + gamma) (L/(1 - gamma)), the length at which L is at the yield strain (an explicit
//   step of dt alpha (1 + gamma) > 1 overshoots it and flips the strain's sign).
// Both ends of a connection see the same L and r0, so both copies stay equal.
struct ConnectionControl {
  float break_stretch, yield_ratio, plasticity_rate;
};

// Coefficients of a connection between two materials: the means; a breaking stretch set on
// one side only applies as set (0 means never, not 0).
VESPH_HD VESPH_INLINE ConnectionControl pair_control(const Material& a, const Material& b) {
  ConnectionControl c;
  c.break_stretch = a.break_stretch > 0.0f && b.break_stretch > 0.0f
                        ? 0.5f * (a.break_stretch + b.break_stretch)
                        : (a.break_stretch > 0.0f ? a.break_stretch : b.break_stretch);
  c.yield_ratio = 0.5f * (a.yield_ratio + b.yield_ratio);
  c.plasticity_rate = 0.5f * (a.plasticity_rate + b.plasticity_rate);
  return c;
}

VESPH_HD VESPH_INLINE bool connection_breaks(const ConnectionControl& m, float length, float r0) {
  return m.break_stretch > 0.0f && length > m.break_stretch * r0;
}

VESPH_HD VESPH_INLINE float plastic_rest_length(const ConnectionControl& m, float length, float r0,
                                                float dt) {
  if (m.yield_ratio <= 0.0f || m.plasticity_rate <= 0.0f) return r0;
  const float hi = (1.0f + m.yield_ratio) * r0, lo = (1.0f - m.yield_ratio) * r0;
  const float k = dt * m.plasticity_rate;
  if (length > hi) return r0 + fminf(k, 1.0f / (1.0f + m.yield_ratio)) * (length - hi);
  if (length < lo) return r0 - fminf(k, 1.0f / (1.0f - m.yield_ratio)) * (lo - length);
  return r0;
}

// m_j / (m_i + m_j): 1/2 for two fluid particles of equal mass.
VESPH_HD VESPH_INLINE float fluid_mass_factor(float m_i, float m_j) { return m_j / (m_i + m_j); }

}  // namespace vesph
