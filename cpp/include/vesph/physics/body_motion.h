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
  // A floating body (floating = 1; the terms and keys above unused, center its centre of
  // mass at t = 0): its pose is state, advanced every step by advance_floating from the
  // force and torque its particles received (two-way coupling), and placed from it.
  int floating = 0;
  int rotates = 1;         // 0: it only translates (its rotation held)
  float friction = 0.0f;   // its contacts' Coulomb coefficient mu (stages.h: floating_force)
  double mass = 0.0;       // kg
  double inertia[6] = {};  // about its centre of mass at t = 0: xx yy zz xy xz yz (kg m^2)
  double d[3] = {};        // its centre's translation since t = 0 (m), summed in double
  // Its rotation since t = 0 (unit quaternion w x y z), velocity (m/s) and angular velocity
  // (rad/s), and its accelerations over the last step (m/s^2, rad/s^2).
  float q[4] = {1.0f, 0.0f, 0.0f, 0.0f};
  double v[3] = {};
  double w[3] = {};
  Vec3 a{};
  Vec3 alpha{};
  // Fluid stuck to it (stick on; derived each step, not state): the step's count of stuck
  // connections to its particles that pull (stage 3c sets it); its inverse inertia in the
  // world frame (xx yy zz xy xz yz, 1 / (kg m^2); 0 when it does not rotate) and its
  // centre, both at the step's end pose before the stuck fluid's pull moves it, which the
  // connections' shares and the pull's moment are taken with (advance_floating sets them).
  float stuck = 0.0f;
  float inv_inertia[6] = {};
  Vec3 pull_center{};
  BodyKey keys[kMaxBodyKeys];
};

// A floating body's state as numbers (checkpoints, the Python side): d 3, q 4, v 3, w 3,
// a 3, alpha 3.
constexpr int kFloatingStateSize = 19;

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

// r0 turned by the unit quaternion q = (w, u): r0 + 2 w (u x r0) + 2 u x (u x r0).
VESPH_HD VESPH_INLINE Vec3 quat_rotate(const float q[4], const Vec3& r0) {
  const Vec3 u{q[1], q[2], q[3]};
  const Vec3 t = cross(u, r0) * 2.0f;
  return r0 + t * q[0] + cross(u, t);
}

// A double triple as a Vec3.
VESPH_HD VESPH_INLINE Vec3 vec3_of(const double* x) {
  return Vec3{float(x[0]), float(x[1]), float(x[2])};
}

// A floating body's centre of mass now.
VESPH_HD VESPH_INLINE Vec3 floating_center(const BodyMotion& m) { return m.center + vec3_of(m.d); }

// Where the body point that started at x0 is at time t, and its velocity, written as x0 +
// d + (R - 1)(x0 - c) so that a body at rest keeps its points bit for bit. The angles are
// reduced in double (a body may turn or oscillate for many periods), then evaluated in
// float.
VESPH_HD VESPH_INLINE BodyPoint body_point(const BodyMotion& m, const Vec3& x0, double t) {
  if (m.floating) {  // its pose now (t is the time its state was advanced to)
    const Vec3 r0 = x0 - m.center;
    const Vec3 r = quat_rotate(m.q, r0);
    return BodyPoint{x0 + vec3_of(m.d) + (r - r0), vec3_of(m.v) + cross(vec3_of(m.w), r)};
  }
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
  if (m.floating) {  // a + alpha x r + w x (w x r), from the last step's accelerations
    const Vec3 r = quat_rotate(m.q, x0 - m.center);
    const Vec3 w = vec3_of(m.w);
    return m.a + cross(m.alpha, r) + cross(w, cross(w, r));
  }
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

// The force and torque (about the centre of mass now) a floating body's particles
// received in one step, summed in double.
struct BodyLoad {
  double f[3] = {}, t[3] = {};
};

// Adds particle force f at x to a body's load about its centre c.
VESPH_HD VESPH_INLINE void add_body_load(BodyLoad* load, const Vec3& x, const Vec3& c,
                                         const Vec3& f) {
  const double r[3] = {double(x.x) - c.x, double(x.y) - c.y, double(x.z) - c.z};
  const double fd[3] = {f.x, f.y, f.z};
  for (int a = 0; a < 3; ++a) load->f[a] += fd[a];
  load->t[0] += r[1] * fd[2] - r[2] * fd[1];
  load->t[1] += r[2] * fd[0] - r[0] * fd[2];
  load->t[2] += r[0] * fd[1] - r[1] * fd[0];
}

// Adds a couple (a moment without a force) to a body's load.
VESPH_HD VESPH_INLINE void add_body_couple(BodyLoad* load, const Vec3& m) {
  load->t[0] += m.x;
  load->t[1] += m.y;
  load->t[2] += m.z;
}

// Its inertia about its centre in the world frame now, I = R I_0 R^T (R from q).
VESPH_HD VESPH_INLINE void world_inertia(const BodyMotion& m, double I[3][3]) {
  const double qw = m.q[0], qx = m.q[1], qy = m.q[2], qz = m.q[3];
  const double R[3][3] = {
      {1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)},
      {2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)},
      {2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)}};
  const double* c = m.inertia;
  const double I0[3][3] = {{c[0], c[3], c[4]}, {c[3], c[1], c[5]}, {c[4], c[5], c[2]}};
  double RI[3][3];
  for (int r = 0; r < 3; ++r)
    for (int s = 0; s < 3; ++s)
      RI[r][s] = R[r][0] * I0[0][s] + R[r][1] * I0[1][s] + R[r][2] * I0[2][s];
  for (int r = 0; r < 3; ++r)
    for (int s = 0; s < 3; ++s)
      I[r][s] = RI[r][0] * R[s][0] + RI[r][1] * R[s][1] + RI[r][2] * R[s][2];
}

// q <- (cos(|w| dt / 2), sin(|w| dt / 2) w / |w|) q, normalised: the turn by w over dt.
VESPH_HD VESPH_INLINE void turn_quaternion(float q[4], const double w[3], double dt) {
  const double wn = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
  if (!(wn > 0.0)) return;
  const double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
  const double half = 0.5 * wn * dt, s = sin(half) / wn;
  const double pw = cos(half), px = w[0] * s, py = w[1] * s, pz = w[2] * s;
  const double n[4] = {pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                       pw * qy - px * qz + py * qw + pz * qx,
                       pw * qz + px * qy - py * qx + pz * qw};
  const double len = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] + n[3] * n[3]);
  for (int k = 0; k < 4; ++k) q[k] = float(n[k] / len);
}

// m->inv_inertia from its pose now: I^-1 = adj(I) / det(I) (I symmetric positive
// definite); 0 for a body that does not rotate.
VESPH_HD VESPH_INLINE void set_world_inverse_inertia(BodyMotion* m) {
  if (!m->rotates) {
    for (int k = 0; k < 6; ++k) m->inv_inertia[k] = 0.0f;
    return;
  }
  double I[3][3];
  world_inertia(*m, I);
  const double a00 = I[1][1] * I[2][2] - I[1][2] * I[2][1];
  const double a11 = I[0][0] * I[2][2] - I[0][2] * I[2][0];
  const double a22 = I[0][0] * I[1][1] - I[0][1] * I[1][0];
  const double a01 = I[0][2] * I[2][1] - I[0][1] * I[2][2];
  const double a02 = I[0][1] * I[1][2] - I[0][2] * I[1][1];
  const double a12 = I[0][2] * I[1][0] - I[0][0] * I[1][2];
  const double det = I[0][0] * a00 + I[0][1] * (I[1][2] * I[2][0] - I[1][0] * I[2][2]) +
                     I[0][2] * (I[1][0] * I[2][1] - I[1][1] * I[2][0]);
  const double adj[6] = {a00, a11, a22, a01, a02, a12};
  for (int k = 0; k < 6; ++k) m->inv_inertia[k] = float(adj[k] / det);
}

// The symmetric matrix s (xx yy zz xy xz yz) times x.
VESPH_HD VESPH_INLINE Vec3 symmetric_times(const float s[6], const Vec3& x) {
  return Vec3{s[0] * x.x + s[3] * x.y + s[4] * x.z, s[3] * x.x + s[1] * x.y + s[5] * x.z,
              s[4] * x.x + s[5] * x.y + s[2] * x.z};
}

// One step dt of a floating body under its load and gravity g, symplectic Euler as the
// fluid's step (velocities from the forces at the step's start, then the pose from the new
// velocities):
//   a = F / M + g,  v += a dt,  d += v dt
//   alpha = I^-1 (T - w x I w),  I = R I_0 R^T (the inertia turned with the body),
//   w += alpha dt,  q <- exp(w dt / 2) q  (normalised)
// Euler's equations in the world frame; a body that does not rotate keeps w = 0.
VESPH_HD VESPH_INLINE void advance_floating(BodyMotion* m, const BodyLoad& load, const Vec3& g,
                                            double dt) {
  double a[3];
  const double gd[3] = {g.x, g.y, g.z};
  for (int k = 0; k < 3; ++k) {
    a[k] = load.f[k] / m->mass + gd[k];
    m->v[k] += a[k] * dt;
    m->d[k] += m->v[k] * dt;
  }
  m->a = vec3_of(a);
  m->pull_center = floating_center(*m);
  if (!m->rotates) return;
  double I[3][3];
  world_inertia(*m, I);
  double* w = m->w;
  double L[3], rhs[3];
  for (int r = 0; r < 3; ++r) L[r] = I[r][0] * w[0] + I[r][1] * w[1] + I[r][2] * w[2];
  rhs[0] = load.t[0] - (w[1] * L[2] - w[2] * L[1]);
  rhs[1] = load.t[1] - (w[2] * L[0] - w[0] * L[2]);
  rhs[2] = load.t[2] - (w[0] * L[1] - w[1] * L[0]);
  // alpha = I^-1 rhs by Cramer's rule (I symmetric positive definite).
  const double det = I[0][0] * (I[1][1] * I[2][2] - I[1][2] * I[2][1]) -
                     I[0][1] * (I[1][0] * I[2][2] - I[1][2] * I[2][0]) +
                     I[0][2] * (I[1][0] * I[2][1] - I[1][1] * I[2][0]);
  double al[3];
  for (int k = 0; k < 3; ++k) {
    double M[3][3];
    for (int r = 0; r < 3; ++r)
      for (int s = 0; s < 3; ++s) M[r][s] = s == k ? rhs[r] : I[r][s];
    al[k] = (M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1]) -
             M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0]) +
             M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0])) /
            det;
    w[k] += al[k] * dt;
  }
  m->alpha = vec3_of(al);
  turn_quaternion(m->q, w, dt);
  set_world_inverse_inertia(m);
}

// Stage 3c (stick on): the pull of the fluid stuck to a floating body over the step, the
// momentum J its stuck connections took from the fluid particles (impulse.f) and its
// moment H about the centre (impulse.t), given to the body at the step's end: to its
// velocities and to the pose they move it to over this step,
//   dv = J / M,    v += dv,  d += dv dt,  a += dv / dt
//   dw = I^-1 H,   w += dw,  q <- exp(dw dt / 2) q,  alpha += dw / dt
// (I^-1 at the step's end pose, as the connections' shares were computed with).
VESPH_HD VESPH_INLINE void apply_stuck_impulse(BodyMotion* m, const BodyLoad& impulse, double dt) {
  double dv[3];
  for (int k = 0; k < 3; ++k) {
    dv[k] = impulse.f[k] / m->mass;
    m->v[k] += dv[k];
    m->d[k] += dv[k] * dt;
  }
  m->a += vec3_of(dv) * float(1.0 / dt);
  if (!m->rotates) return;
  const Vec3 dw = symmetric_times(m->inv_inertia, vec3_of(impulse.t));
  const double dwd[3] = {dw.x, dw.y, dw.z};
  for (int k = 0; k < 3; ++k) m->w[k] += dwd[k];
  m->alpha += dw * float(1.0 / dt);
  turn_quaternion(m->q, dwd, dt);
}

// A floating body's state into / from kFloatingStateSize numbers.
inline void floating_state_of(const BodyMotion& m, double* out) {
  const Vec3* acc[2] = {&m.a, &m.alpha};
  for (int k = 0; k < 3; ++k) {
    out[k] = m.d[k];
    out[7 + k] = m.v[k];
    out[10 + k] = m.w[k];
  }
  for (int k = 0; k < 4; ++k) out[3 + k] = m.q[k];
  for (int j = 0; j < 2; ++j) {
    out[13 + 3 * j] = acc[j]->x;
    out[14 + 3 * j] = acc[j]->y;
    out[15 + 3 * j] = acc[j]->z;
  }
}
inline void set_floating_state(BodyMotion* m, const double* in) {
  for (int k = 0; k < 3; ++k) {
    m->d[k] = in[k];
    m->v[k] = in[7 + k];
    m->w[k] = in[10 + k];
  }
  for (int k = 0; k < 4; ++k) m->q[k] = float(in[3 + k]);
  m->a = vec3_of(in + 13);
  m->alpha = vec3_of(in + 16);
}

}  // namespace vesph
