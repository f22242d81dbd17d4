// Time step (SPEC §1): fixed, or adaptive
//   dt = CFL min_i min( sqrt(h / |a_i - g|), h / (c0 + max_j |h v_ij . x_ij / (r_ij^2 + 0.01 h^2)|) )
// from the per-particle bounds the first sweep writes (wcsph_pair.h: particle_time_step),
// and with a viscosity nu at most CFL 0.5 h^2 / nu.
#pragma once

#include <cmath>

#include "vesph/core/hd.h"
#include "vesph/physics/sph_params.h"

namespace vesph {

struct TimeStepRule {
  double dt_fixed;  // > 0: fixed step (s)
  double cfl;       // CFL number of the adaptive step
};

// The viscous diffusion bound of an adaptive step `dt` (a fixed step is the user's):
// dt <= CFL 0.5 h^2 / nu, 0.1 h^2 / nu at the default CFL 0.2. The explicit velocity update
// of this kernel's viscous term is unstable above about 0.115 h^2 / nu at h = 1.5 dp (the
// largest eigenvalue of the lattice operator; measured: a viscous shear layer at 0.125,
// Morris et al.'s 1997 bound, grows instead of decaying), so the bound takes the CFL number
// like the others and a smaller CFL is the remedy for all of them. (Python reads the factor
// from the core: simulation.adaptive_step_bound.)
constexpr double kViscousStepFactor = 0.5;
VESPH_HD inline double viscous_limit(const SphParams& p, const TimeStepRule& r, double dt) {
  if (!(p.nu > 0.0f)) return dt;
  const double dt_nu = r.cfl * kViscousStepFactor * double(p.h) * p.h / p.nu;
  return dt_nu < dt ? dt_nu : dt;
}

// The first step, before any force is known: the acoustic and gravity bounds.
VESPH_HD inline double initial_time_step(const SphParams& p, const TimeStepRule& r) {
  if (r.dt_fixed > 0.0) return r.dt_fixed;
  const double g = sqrt(double(p.gravity.x) * p.gravity.x + double(p.gravity.y) * p.gravity.y +
                        double(p.gravity.z) * p.gravity.z);
  double dt = double(p.h) / p.c0;
  if (g > 0.0) {
    const double dt_g = sqrt(p.h / g);
    dt = dt_g < dt ? dt_g : dt;
  }
  return viscous_limit(p, r, r.cfl * dt);
}

// The next step from the smallest particle bound; with no fluid left, the acoustic bound.
VESPH_HD inline double next_time_step(const SphParams& p, const TimeStepRule& r,
                                      float min_bound) {
  if (r.dt_fixed > 0.0) return r.dt_fixed;
  const double acoustic = double(p.h) / p.c0;
  const double b = double(min_bound);
  return viscous_limit(p, r, r.cfl * (b < acoustic ? b : acoustic));
}

}  // namespace vesph
