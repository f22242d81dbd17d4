// Tait equation of state (seed Eq. 3): P = B ((rho / rho0)^gamma - 1), gamma = 7,
// B = c0^2 rho0 / gamma. Dynamic boundary particles clamp rho >= rho0 so walls only push.
#pragma once

#include <cmath>

#include "vesph/core/hd.h"
#include "vesph/physics/sph_params.h"

namespace vesph {

// P(rho) for gamma = 7 (three multiplications instead of powf).
VESPH_HD VESPH_INLINE float tait_pressure(const SphParams& p, float rho) {
  const float x = rho / p.rho0;
  const float x2 = x * x;
  const float x3 = x2 * x;
  return p.B * (x3 * x3 * x - 1.0f);
}

// rho(P) for gamma = 7, the inverse of tait_pressure (P > -B).
VESPH_HD VESPH_INLINE float tait_density(const SphParams& p, float pressure) {
  return p.rho0 * powf(1.0f + pressure / p.B, 1.0f / 7.0f);
}

// rho of a boundary particle after its update: never below rho0.
VESPH_HD VESPH_INLINE float clamp_boundary_density(const SphParams& p, float rho) {
  return rho < p.rho0 ? p.rho0 : rho;
}

}  // namespace vesph
