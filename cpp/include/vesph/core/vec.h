// Small float vectors shared by both backends. Vec4 is 16-byte aligned so a particle's
// position or velocity is one 128-bit load on the GPU (w is padding or a payload).
#pragma once

#include <cmath>

#include "vesph/core/hd.h"

namespace vesph {

// Vec3T<F>: three numbers of type F. F = float everywhere, and on the CPU also a vector of
// 8 floats (cpu/fluid_lanes.h), one particle per lane, so the pair physics written once for F
// runs 8 particles at a time there.
template <class F>
struct Vec3T {
  F x, y, z;
};
using Vec3 = Vec3T<float>;

struct alignas(16) Vec4 {
  float x, y, z, w;
};

VESPH_HD VESPH_INLINE Vec3 make_vec3(float x, float y, float z) { return Vec3{x, y, z}; }
VESPH_HD VESPH_INLINE Vec3 xyz(const Vec4& a) { return Vec3{a.x, a.y, a.z}; }
VESPH_HD VESPH_INLINE Vec4 make_vec4(const Vec3& a, float w = 0.0f) {
  return Vec4{a.x, a.y, a.z, w};
}

template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> operator+(const Vec3T<F>& a, const Vec3T<F>& b) {
  return Vec3T<F>{a.x + b.x, a.y + b.y, a.z + b.z};
}
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> operator-(const Vec3T<F>& a, const Vec3T<F>& b) {
  return Vec3T<F>{a.x - b.x, a.y - b.y, a.z - b.z};
}
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> operator-(const Vec3T<F>& a) {
  return Vec3T<F>{-a.x, -a.y, -a.z};
}
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> operator*(F s, const Vec3T<F>& a) {
  return Vec3T<F>{s * a.x, s * a.y, s * a.z};
}
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F> operator*(const Vec3T<F>& a, F s) {
  return s * a;
}
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F>& operator+=(Vec3T<F>& a, const Vec3T<F>& b) {
  a.x += b.x;
  a.y += b.y;
  a.z += b.z;
  return a;
}
template <class F>
VESPH_HD VESPH_INLINE Vec3T<F>& operator-=(Vec3T<F>& a, const Vec3T<F>& b) {
  a.x -= b.x;
  a.y -= b.y;
  a.z -= b.z;
  return a;
}
// a * b + c. On the host with FMA, one fused operation, written out: gcc contracts a sum of
// two products by fusing either one, and not always the same one for floats and for
// vectors, while the 8-lane CPU loops must round as the float code does. On the GPU, and
// on CPUs without FMA, the plain expression (nvcc contracts it as it always has).
VESPH_HD VESPH_INLINE float lane_fma(float a, float b, float c) {
#if !defined(__CUDA_ARCH__) && defined(__FMA__)
  return __builtin_fmaf(a, b, c);
#else
  return a * b + c;
#endif
}

// a.x b.x + a.y b.y + a.z b.z, rounded as fma(a.z, b.z, fma(a.x, b.x, a.y b.y)) on the host
// (what gcc chose for the float code before this was written out).
template <class F>
VESPH_HD VESPH_INLINE F dot(const Vec3T<F>& a, const Vec3T<F>& b) {
  return lane_fma(a.z, b.z, lane_fma(a.x, b.x, a.y * b.y));
}
template <class F>
VESPH_HD VESPH_INLINE F norm2(const Vec3T<F>& a) {
  return dot(a, a);
}
VESPH_HD VESPH_INLINE float norm(const Vec3& a) { return sqrtf(norm2(a)); }

// The float forms of what lane-generic physics calls (cpu/fluid_lanes.h has the 8-lane ones):
// a square root, |x|, and c ? a : b.
VESPH_HD VESPH_INLINE float lane_sqrt(float x) { return sqrtf(x); }
VESPH_HD VESPH_INLINE float lane_abs(float x) { return fabsf(x); }
VESPH_HD VESPH_INLINE float select(bool c, float a, float b) { return c ? a : b; }

}  // namespace vesph
