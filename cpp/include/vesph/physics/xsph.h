// XSPH velocity smoothing (Schechter and Bridson 2012; seed Eq. 6 with the sign of its
// CUDA listing, the printed equation's sign is wrong):
//   v_i = v*_i - eps sum_j (m_j / rho_j) (v*_i - v*_j) W_ij     over fluid neighbours j.
// With the m_j / rho_j weight the pair terms are antisymmetric only where rho_i = rho_j,
// so linear momentum is conserved up to the density differences (measured: 2.5e-7 of
// sum |m v| over a collision, docs/VALIDATION.md); XSPH does damp angular momentum.
#pragma once

#include "vesph/core/vec.h"
#include "vesph/physics/kernel_wendland.h"
#include "vesph/physics/sph_params.h"

namespace vesph {

// m_j / rho_j, once per particle (the first sweep writes it beside v*).
VESPH_HD VESPH_INLINE float xsph_volume(const SphParams& p, float rho_j) { return p.mass / rho_j; }

// One neighbour's share of sum_j (m_j / rho_j) (v*_i - v*_j) W_ij, volume_j = m_j / rho_j.
// F: float, or 8 lanes on the CPU (vec.h).
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> xsph_term(const WendlandC2& k, F r, const Vec3T<F>& vstar_ij,
                                         F volume_j) {
  return (volume_j * k.w(r)) * vstar_ij;
}

// v_i from v*_i and the gathered sum.
VESPH_HD VESPH_INLINE Vec3 xsph_apply(float eps, const Vec3& vstar_i, const Vec3& sum) {
  return vstar_i - eps * sum;
}

}  // namespace vesph
