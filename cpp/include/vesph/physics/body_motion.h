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
//
// Or a keyframed path (n_keys > 0, the closed-form terms then unused): keys k at times t_k
// give the translation d_k of the centre and the rotation vector theta_k (axis times angle,
// rad) of the body about it, with their rates (tangents) dd_k, dtheta_k; between two keys
// each component is the cubic Hermite curve through them (or the straight line, `linear`):
//   x(t) = c + d(t) + R(theta(t)) (x_0 - c),   R(theta) = exp([theta]x) (Rodrigues)
//   v(t) = d'(t) + w x (R (x_0 - c)),           w = J(theta) theta'
// with J the left Jacobian of SO(3), J = 1 + (1 - cos a) / a^2 [theta]x + (a - sin a) / a^3
// [theta]x^2, a = |theta| (w = theta' for a turn about a fixed axis), and the acceleration
// d'' + w' x r + w x (w x r). Before the first key the body rests in its pose (the scene's:
// the first key's position and rotation are 0), after the last in that one.
#pragma once

#include <cmath>

#include "vesph/core/hd.h"
#include "vesph/core/vec.h"

namespace vesph {

// Body 0 is the static walls; bodies 1..kMaxBodies move. A boundary particle's body is in
// its pos.w: -1 - body (-1: static), so the wall branch of a stage learns it from the
// position it loads anyway.
constexpr int kMaxBodies = 64;
// A keyframed path's keys per body (held in BodyMotion, so that a body is one flat record
// on the device: 256 keys are 14 KB, of which a step reads the two around t).
constexpr int kMaxBodyKeys = 256;

struct BodyKey {
  double time = 0.0;  // s
  Vec3 d{};           // translation of the centre (m)
  Vec3 dd{};          // its rate at the key (m/s)
  Vec3 theta{};       // rotation vector about the centre (rad)
  Vec3 dtheta{};      // its rate (rad/s)
};

struct BodyMotion {
  Vec3 center{};           // c: rotation centre at t = 0 (m)
  Vec3 velocity{};         // u (m/s)
  Vec3 omega{};            // angular velocity (rad/s), right-handed about its direction
  Vec3 amplitude{};        // A (m)
  float frequency = 0.0f;  // f (Hz)
  float phase = 0.0f;      // phi (rad)
  double start = 0.0;      // s
  double stop = 1e300;     // s; the body rests in its last pose after it
  int n_keys = 0;          // > 0: the keyframed path below instead of the terms above
  int linear = 0;          // keyframes joined by straight lines instead of Hermite cubics
  BodyKey keys[kMaxBodyKeys];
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

// r0 turned about the unit axis k by the angle whose sine and cosine are sa, ca (Rodrigues).
VESPH_HD VESPH_INLINE Vec3 rodrigues(const Vec3& k, float sa, float ca, const Vec3& r0) {
  return r0 * ca + cross(k, r0) * sa + k * (dot(k, r0) * (1.0f - ca));
}

// r0 (a point's offset from the centre at t = 0) turned by |omega| tau about omega, the
// angle reduced in double; r0 itself when the body does not turn.
VESPH_HD VESPH_INLINE Vec3 body_turn(const BodyMotion& m, const Vec3& r0, double tau) {
  const float w = norm(m.omega);
  if (!(w > 0.0f)) return r0;
  const double angle = fmod(double(w) * tau, kTwoPi);
  return rodrigues(m.omega * (1.0f / w), static_cast<float>(sin(angle)),
                   static_cast<float>(cos(angle)), r0);
}

// A keyframed path's pose at t: translation d, rotation vector th, and their first and
// second time derivatives (0 outside the keys' span and, for `linear`, the second).
struct KeyedPose {
  Vec3 d, dd, ddd, th, dth, ddth;
};

VESPH_HD VESPH_INLINE KeyedPose keyed_pose(const BodyMotion& m, double t) {
  const BodyKey* k = m.keys;
  const Vec3 zero{0.0f, 0.0f, 0.0f};
  const int last = m.n_keys - 1;
  // At rest before the first key and from the last (as a closed-form motion's window
  // [start, stop): moving at the first key's time).
  if (t < k[0].time) return KeyedPose{k[0].d, zero, zero, k[0].theta, zero, zero};
  if (t >= k[last].time) return KeyedPose{k[last].d, zero, zero, k[last].theta, zero, zero};
  int lo = 0, hi = last;  // k[lo].time <= t < k[hi].time: bisect to one segment
  while (hi - lo > 1) {
    const int mid = (lo + hi) / 2;
    if (k[mid].time <= t)
      lo = mid;
    else
      hi = mid;
  }
  const BodyKey& a = k[lo];
  const BodyKey& b = k[hi];
  const double span = b.time - a.time, u = (t - a.time) / span;
  KeyedPose q;
  if (m.linear) {
    const float fu = static_cast<float>(u), rate = static_cast<float>(1.0 / span);
    q.d = a.d + (b.d - a.d) * fu;
    q.dd = (b.d - a.d) * rate;
    q.th = a.theta + (b.theta - a.theta) * fu;
    q.dth = (b.theta - a.theta) * rate;
    q.ddd = q.ddth = zero;
    return q;
  }
  // Hermite basis on u in [0, 1] (tangents scaled by the span), and its derivatives in t.
  const double u2 = u * u, u3 = u2 * u;
  const float h00 = float(2 * u3 - 3 * u2 + 1), h10 = float((u3 - 2 * u2 + u) * span);
  const float h01 = float(-2 * u3 + 3 * u2), h11 = float((u3 - u2) * span);
  const float g00 = float((6 * u2 - 6 * u) / span), g10 = float(3 * u2 - 4 * u + 1);
  const float g01 = float((-6 * u2 + 6 * u) / span), g11 = float(3 * u2 - 2 * u);
  const float a00 = float((12 * u - 6) / (span * span)), a10 = float((6 * u - 4) / span);
  const float a01 = float((-12 * u + 6) / (span * span)), a11 = float((6 * u - 2) / span);
  q.d = a.d * h00 + a.dd * h10 + b.d * h01 + b.dd * h11;
  q.dd = a.d * g00 + a.dd * g10 + b.d * g01 + b.dd * g11;
  q.ddd = a.d * a00 + a.dd * a10 + b.d * a01 + b.dd * a11;
  q.th = a.theta * h00 + a.dtheta * h10 + b.theta * h01 + b.dtheta * h11;
  q.dth = a.theta * g00 + a.dtheta * g10 + b.theta * g01 + b.dtheta * g11;
  q.ddth = a.theta * a00 + a.dtheta * a10 + b.theta * a01 + b.dtheta * a11;
  return q;
}

// r0 turned by the rotation vector th.
VESPH_HD VESPH_INLINE Vec3 rotate_by(const Vec3& th, const Vec3& r0) {
  const float angle = norm(th);
  if (!(angle > 0.0f)) return r0;
  return rodrigues(th * (1.0f / angle), sinf(angle), cosf(angle), r0);
}

// J(th) x: the angular velocity of the rotation exp([th]x) whose vector changes at x.
VESPH_HD VESPH_INLINE Vec3 left_jacobian(const Vec3& th, const Vec3& x) {
  const double a2 = double(dot(th, th));
  if (!(a2 > 1e-16)) return x + cross(th, x) * 0.5f;
  const double a = sqrt(a2);  // the coefficients in double: 1 - cos a cancels in float
  const float c1 = float((1.0 - cos(a)) / a2), c2 = float((a - sin(a)) / (a2 * a));
  return x + cross(th, x) * c1 + cross(th, cross(th, x)) * c2;
}

// dw/dt of w = J(th) th' = th' + c1 th x th' + c2 th x (th x th'), c1 = (1 - cos a) / a^2,
// c2 = (a - sin a) / a^3, a = |th|:  J th'' + a' (c1' th x th' + c2' th x (th x th'))
// + c2 th' x (th x th'), a' = th . th' / a, c1' = (a sin a - 2 + 2 cos a) / a^3,
// c2' = (3 sin a - 2a - a cos a) / a^4 (series below a = 1e-3: -a / 12, -a / 60).
VESPH_HD VESPH_INLINE Vec3 keyed_angular_acceleration(const KeyedPose& q) {
  const Vec3 &th = q.th, &dth = q.dth;
  const double a2 = double(dot(th, th));
  const Vec3 base = left_jacobian(th, q.ddth);
  if (!(a2 > 0.0)) return base;  // (the other terms have a factor th)
  const double a = sqrt(a2), da = double(dot(th, dth)) / a;
  double d1, d2, c2;
  if (a < 1e-3) {
    d1 = -a / 12.0;
    d2 = -a / 60.0;
    c2 = 1.0 / 6.0 - a2 / 120.0;
  } else {
    d1 = (a * sin(a) - 2.0 + 2.0 * cos(a)) / (a2 * a);
    d2 = (3.0 * sin(a) - 2.0 * a - a * cos(a)) / (a2 * a2);
    c2 = (a - sin(a)) / (a2 * a);
  }
  const Vec3 txd = cross(th, dth);
  return base + txd * float(da * d1) + cross(th, txd) * float(da * d2) +
         cross(dth, txd) * float(c2);
}

// Where the body point that started at x0 is at time t, and its velocity, written as x0 +
// d + (R - 1)(x0 - c) so that a body at rest keeps its points bit for bit. The angles are
// reduced in double (a body may turn or oscillate for many periods), then evaluated in
// float.
VESPH_HD VESPH_INLINE BodyPoint body_point(const BodyMotion& m, const Vec3& x0, double t) {
  if (m.n_keys > 0) {
    const KeyedPose q = keyed_pose(m, t);
    const Vec3 r0 = x0 - m.center;
    const Vec3 r = rotate_by(q.th, r0);
    return BodyPoint{x0 + q.d + (r - r0), q.dd + cross(left_jacobian(q.th, q.dth), r)};
  }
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
  if (m.n_keys > 0) {  // d'' + alpha x r + w x (w x r), alpha = dw/dt (keyed_angular_acceleration)
    const KeyedPose q = keyed_pose(m, t);
    const Vec3 r = rotate_by(q.th, x0 - m.center);
    const Vec3 w = left_jacobian(q.th, q.dth);
    return q.ddd + cross(keyed_angular_acceleration(q), r) + cross(w, cross(w, r));
  }
  bool moving;
  const double tau = motion_tau(m, t, &moving);
  if (!moving) return Vec3{0.0f, 0.0f, 0.0f};
  const float two_pi_f = static_cast<float>(kTwoPi) * m.frequency;
  const float s = static_cast<float>(sin(oscillation_phase(m, tau)));
  const Vec3 r = body_turn(m, x0 - m.center, tau);
  return m.amplitude * (-two_pi_f * two_pi_f * s) + cross(m.omega, cross(m.omega, r));
}

}  // namespace vesph
