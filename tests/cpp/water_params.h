// The test suites' water: SphParams at dp (h = 1.5 dp, c0 = 20 m/s, one material with
// c = 0.01 and XSPH eps = 0.5, connections within h).
#pragma once

#include "vesph/physics/sph_params.h"

namespace vesph {

inline SphParams water(float dp = 0.01f) {
  SphParams p{};
  p.dp = dp;
  p.h = 1.5f * dp;
  p.rho0 = 1000.0f;
  p.mass = p.rho0 * dp * dp * dp;
  p.c0 = 20.0f;
  p.B = p.c0 * p.c0 * p.rho0 / 7.0f;
  p.gravity = Vec3{0.0f, 0.0f, -9.81f};
  p.n_materials = 1;
  p.materials[0] = Material{0.01f, 0.5f, 0.0f, 0.0f, 0.0f, 0};
  p.connection_radius = p.h;
  return p;
}

}  // namespace vesph
