// Prescribed (kinematic) motion of a solid body's boundary particles: a gate lifted at a
// set speed, a piston or wave paddle oscillating, a stirrer turning. The body moves as a
// rigid whole along a closed-form path (no drift, the same on both backends); the fluid
// sees its particles' positions and velocities through the usual wall terms (dynamic
// boundary conditions: the wall velocity enters v_ij of continuity and viscosity), and
// the fluid does not push the body back (one-way coupling, as DualSPHysics' "moving"
// boundaries).
//
// Over the motion's window, tau = clamp(t - start, 0, stop - start):
//   x(t) = c + d(tau) + R(omega tau) (x_0 - c)
//   d(tau) = u tau + A (sin(2 pi f tau + phi) - sin(phi))
//   v(t) = d'(tau) + omega x (R (x_0 - c))          (0 before start and after stop)
// c: centre of rotation at t = 0, u: linear velocity, A: oscillation amplitude (a vector),
// f: frequency, phi: phase, omega: angular velocity (axis times rad/s, about the moving
// centre c + d). Rotation and translation compose: the centre translates, the body turns
// about it.
#pragma once

#include <cmath>

#include "vesph/core/hd.h"
#include "vesph/core/vec.h"

namespace vesph {

// Body 0 is the static walls; bodies 1..kMaxBodies move. A boundary particle's body is in
// its pos.w: -1 - body (-1: static), so the wall branch of a stage learns it from the
// position it loads anyway.
constexpr int kMaxBodies = 64;

struct BodyMotion {
  Vec3 center{};           // c: rotation centre at t = 0 (m)
  Vec3 velocity{};         // u (m/s)
  Vec3 omega{};            // angular velocity (rad/s), right-handed about its direction
  Vec3 amplitude{};        // A (m)
  float frequency = 0.0f;  // f (Hz)
  float phase = 0.0f;      // phi (rad)
  double start = 0.0;      // s
  double stop = 1e300;     // s; the body rests in its last pose after it
};

VESPH_HD VESPH_INLINE int body_of(const Vec4& pos) { return static_cast<int>(-pos.w + 0.5f) - 1; }
VESPH_HD VESPH_INLINE float body_tag(int body) { return -1.0f - static_cast<float>(body); }

struct BodyPoint {
  Vec3 x;  // position at t (m)
  Vec3 v;  // velocity at t (m/s)
};

VESPH_HD VESPH_INLINE Vec3 cross(const Vec3& a, const Vec3& b) {
  return Vec3{a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}

constexpr double kTwoPi = 6.283185307179586;

// The motion's time tau = clamp(t - start, 0, stop - start); *moving: t inside the window.
VESPH_HD VESPH_INLINE double motion_tau(const BodyMotion& m, double t, bool* moving) {
  const double span = m.stop - m.start;
  const double tau = t - m.start;
  *moving = tau >= 0.0 && tau < span;
  return tau < 0.0 ? 0.0 : (tau > span ? span : tau);
}

// The oscillation's phase 2 pi f tau + phi, reduced in double.
VESPH_HD VESPH_INLINE double oscillation_phase(const BodyMotion& m, double tau) {
  return fmod(kTwoPi * double(m.frequency) * tau, kTwoPi) + double(m.phase);
}

// r0 (a point's offset from the centre at t = 0) turned by |omega| tau about omega
// (Rodrigues); r0 itself when the body does not turn.
VESPH_HD VESPH_INLINE Vec3 body_turn(const BodyMotion& m, const Vec3& r0, double tau) {
  const float w = norm(m.omega);
  if (!(w > 0.0f)) return r0;
  const Vec3 k = m.omega * (1.0f / w);
  const double angle = fmod(double(w) * tau, kTwoPi);
  const float sa = static_cast<float>(sin(angle)), ca = static_cast<float>(cos(angle));
  return r0 * ca + cross(k, r0) * sa + k * (dot(k, r0) * (1.0f - ca));
}

// Where the body point that started at x0 is at time t, and its velocity, written as x0 +
// d + (R - 1)(x0 - c) so that a body at rest keeps its points bit for bit. The angles are
// reduced in double (a body may turn or oscillate for many periods), then evaluated in
// float.
VESPH_HD VESPH_INLINE BodyPoint body_point(const BodyMotion& m, const Vec3& x0, double t) {
  bool moving;
  const double tau = motion_tau(m, t, &moving);
  // Translation: u tau + A (sin(2 pi f tau + phi) - sin phi).
  const double arg = oscillation_phase(m, tau);
  const float s = static_cast<float>(sin(arg) - sin(double(m.phase)));
  const float cs = static_cast<float>(cos(arg));
  const float tf = static_cast<float>(tau);
  Vec3 x = x0 + m.velocity * tf + m.amplitude * s;
  const Vec3 r0 = x0 - m.center;
  const Vec3 r = body_turn(m, r0, tau);
  if (norm(m.omega) > 0.0f) x += r - r0;
  Vec3 v{0.0f, 0.0f, 0.0f};
  if (moving) {
    const float two_pi_f = static_cast<float>(kTwoPi) * m.frequency;
    v = m.velocity + m.amplitude * (two_pi_f * cs) + cross(m.omega, r);
  }
  return BodyPoint{x, v};
}

// The acceleration at time t of the body point that started at x0: the oscillation's
// -A (2 pi f)^2 sin(2 pi f tau + phi) and the rotation's centripetal omega x (omega x r);
// 0 outside the motion's window (the start's and stop's jumps in velocity are not in it).
VESPH_HD VESPH_INLINE Vec3 body_acceleration(const BodyMotion& m, const Vec3& x0, double t) {
  bool moving;
  const double tau = motion_tau(m, t, &moving);
  if (!moving) return Vec3{0.0f, 0.0f, 0.0f};
  const float two_pi_f = static_cast<float>(kTwoPi) * m.frequency;
  const float s = static_cast<float>(sin(oscillation_phase(m, tau)));
  const Vec3 r = body_turn(m, x0 - m.center, tau);
  return m.amplitude * (-two_pi_f * two_pi_f * s) + cross(m.omega, cross(m.omega, r));
}

}  // namespace vesph
