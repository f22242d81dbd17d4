// Small float vectors shared by both backends. Vec4 is 16-byte aligned so a particle's
// position or velocity is one 128-bit load on the GPU (w is padding or a payload).
#pragma once

#include <cmath>

#include "vesph/core/hd.h"

namespace vesph {

struct Vec3 {
  float x, y, z;
};

struct alignas(16) Vec4 {
  float x, y, z, w;
};

VESPH_HD VESPH_INLINE Vec3 make_vec3(float x, float y, float z) { return Vec3{x, y, z}; }
VESPH_HD VESPH_INLINE Vec3 xyz(const Vec4& a) { return Vec3{a.x, a.y, a.z}; }
VESPH_HD VESPH_INLINE Vec4 make_vec4(const Vec3& a, float w = 0.0f) {
  return Vec4{a.x, a.y, a.z, w};
}

VESPH_HD VESPH_INLINE Vec3 operator+(const Vec3& a, const Vec3& b) {
  return Vec3{a.x + b.x, a.y + b.y, a.z + b.z};
}
VESPH_HD VESPH_INLINE Vec3 operator-(const Vec3& a, const Vec3& b) {
  return Vec3{a.x - b.x, a.y - b.y, a.z - b.z};
}
VESPH_HD VESPH_INLINE Vec3 operator-(const Vec3& a) { return Vec3{-a.x, -a.y, -a.z}; }
VESPH_HD VESPH_INLINE Vec3 operator*(float s, const Vec3& a) {
  return Vec3{s * a.x, s * a.y, s * a.z};
}
VESPH_HD VESPH_INLINE Vec3 operator*(const Vec3& a, float s) { return s * a; }
VESPH_HD VESPH_INLINE Vec3& operator+=(Vec3& a, const Vec3& b) {
  a.x += b.x;
  a.y += b.y;
  a.z += b.z;
  return a;
}
VESPH_HD VESPH_INLINE Vec3& operator-=(Vec3& a, const Vec3& b) {
  a.x -= b.x;
  a.y -= b.y;
  a.z -= b.z;
  return a;
}
VESPH_HD VESPH_INLINE float dot(const Vec3& a, const Vec3& b) {
  return a.x * b.x + a.y * b.y + a.z * b.z;
}
VESPH_HD VESPH_INLINE float norm2(const Vec3& a) { return dot(a, a); }
VESPH_HD VESPH_INLINE float norm(const Vec3& a) { return sqrtf(norm2(a)); }

}  // namespace vesph
