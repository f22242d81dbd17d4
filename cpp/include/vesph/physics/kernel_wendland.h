// Wendland C2 kernel in 3D (Wendland 1995), support 2h, as in DualSPHysics:
//   W(r) = aD (1 - q/2)^4 (2q + 1),  q = r/h in [0, 2],  aD = 21 / (16 pi h^3)
//   grad_i W_ij = x_ij F(r),  F(r) = -5 aD / h^2 (1 - q/2)^3
// F is the kernel factor |grad W| / r, so pairs never need a square root for the gradient.
#pragma once

#include "vesph/core/hd.h"

namespace vesph {

struct WendlandC2 {
  float h;
  float inv_h;
  float support2;   // (2h)^2
  float a_d;        // 21 / (16 pi h^3)
  float grad_coef;  // -5 aD / h^2

  VESPH_HD static WendlandC2 make(float h) {
    const float pi = 3.14159265358979f;
    WendlandC2 k;
    k.h = h;
    k.inv_h = 1.0f / h;
    k.support2 = 4.0f * h * h;
    k.a_d = 21.0f / (16.0f * pi * h * h * h);
    k.grad_coef = -5.0f * k.a_d / (h * h);
    return k;
  }

  // W(r) for r in [0, 2h].
  // (F: float, or 8 lanes of floats on the CPU, vec.h.)
  template <class F>
  VESPH_HD VESPH_INLINE F w(F r) const {
    const F q = r * inv_h;
    const F t = 1.0f - 0.5f * q;
    const F t2 = t * t;
    return a_d * t2 * t2 * (2.0f * q + 1.0f);
  }

  // F(r) with grad_i W_ij = x_ij F(r), r in [0, 2h].
  template <class F>
  VESPH_HD VESPH_INLINE F grad_factor(F r) const {
    const F t = 1.0f - 0.5f * r * inv_h;
    return grad_coef * t * t * t;
  }
};

}  // namespace vesph
