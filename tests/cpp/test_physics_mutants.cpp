// Tests from mutation testing of the physics headers (cpp/include/vesph/physics/) and the
// step stages (sim/stages.h): each pins a formula of SPEC §1-2 whose mistake (a sign, a
// factor, a dropped term, the wrong density) no earlier test caught. The header formulas
// are checked against their analytic values; the stages against a brute-force reference
// of the whole step in double precision, written from SPEC §1-2 alone (no vesph header
// formula is reused), run on the CPU backend with a few dozen particles.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "vesph/physics/connections_takahashi2016.h"
#include "vesph/physics/eos_tait.h"
#include "vesph/physics/kernel_wendland.h"
#include "vesph/physics/time_step.h"
#include "vesph/physics/wcsph_pair.h"
#include "vesph/physics/xsph.h"
#include "vesph/sim/backend.h"
#include "vesph/sim/setup.h"
#include "vesph/sim/stages.h"
#include "water_params.h"

using namespace vesph;

namespace {

// The Wendland C2 kernel and its factor F = |grad W| / r of SPEC §1, in double.
constexpr double kPi = 3.14159265358979323846;
double w_ref(double h, double r) {
  const double q = r / h, t = 1.0 - 0.5 * q;
  return 21.0 / (16.0 * kPi * h * h * h) * t * t * t * t * (2.0 * q + 1.0);
}
double f_ref(double h, double r) {
  const double t = 1.0 - 0.5 * r / h;
  return -5.0 * 21.0 / (16.0 * kPi * h * h * h) / (h * h) * t * t * t;
}

}  // namespace

// ---------------------------------------------------------------------------------------
// Header formulas against their analytic values.

// SPEC §1 time step, force part: sqrt(h / |a - g|) where it is the smaller bound. (The
// existing CflRule test only reaches the acoustic bound, so a dropped sqrt went unseen.)
TEST(TimeStepFormulas, ForceBoundIsSqrtOfHOverAcceleration) {
  const SphParams p = water();
  // |a| = 5e4 m/s^2: sqrt(h / a) = 5.5e-4 s, under the acoustic h / c0 = 7.5e-4 s.
  const Vec3 a{3e4f, 0.0f, -4e4f};
  EXPECT_NEAR(particle_time_step(p, a, 0.0f), std::sqrt(p.h / 5e4), 1e-6 * std::sqrt(p.h / 5e4));
  // No force: the acoustic bound.
  EXPECT_FLOAT_EQ(particle_time_step(p, Vec3{0.0f, 0.0f, 0.0f}, 0.0f), p.h / p.c0);
}

// SPEC §1 time step, viscous part: h / (c0 + max_j |mu_ij|) — mu_max lowers the bound.
TEST(TimeStepFormulas, ViscousBoundAddsMuMaxToTheSoundSpeed) {
  const SphParams p = water();
  EXPECT_FLOAT_EQ(particle_time_step(p, Vec3{0.0f, 0.0f, 0.0f}, 5.0f), p.h / (p.c0 + 5.0f));
}

// The first step: CFL min(h / c0, sqrt(h / |g|)); with |g| = 1e5 m/s^2 the gravity bound
// sqrt(0.015 / 1e5) = 3.9e-4 s is under h / c0 = 7.5e-4 s, so it is the one taken.
TEST(TimeStepFormulas, InitialStepTakesTheGravityBound) {
  SphParams p = water();
  p.gravity = Vec3{6e4f, 0.0f, -8e4f};  // |g| = 1e5
  const TimeStepRule rule{0.0, 0.2};
  EXPECT_NEAR(initial_time_step(p, rule), 0.2 * std::sqrt(p.h / 1e5), 1e-12);
}

// XSPH (SPEC §1): v_i = v*_i - eps sum_j (m_j / rho_j) (v*_i - v*_j) W_ij: each factor,
// with rho_j away from rho0 so that the volume m_j / rho_j is not m / rho0.
TEST(XsphFormulas, TermIsVolumeTimesKernelTimesVelocityDifference) {
  const SphParams p = water();
  const WendlandC2 k = WendlandC2::make(p.h);
  const float rho_j = 1100.0f;
  const float vol = xsph_volume(p, rho_j);
  EXPECT_NEAR(vol, p.mass / 1100.0, 1e-6 * p.mass / 1100.0);
  const Vec3 v_ij{0.4f, -0.2f, 0.1f};
  for (float r : {0.2f * p.h, 0.8f * p.h, 1.3f * p.h, 1.9f * p.h}) {
    const Vec3 t = xsph_term(k, r, v_ij, vol);
    const double want = p.mass / 1100.0 * w_ref(p.h, r);
    EXPECT_NEAR(t.x, want * 0.4, 1e-5 * want * 0.4) << r;
    EXPECT_NEAR(t.y, want * -0.2, 1e-5 * want * 0.2) << r;
  }
  // eps applied: v*_i - 0.3 sum.
  const Vec3 v = xsph_apply(0.3f, Vec3{1.0f, 2.0f, -1.0f}, Vec3{0.5f, -1.0f, 0.2f});
  EXPECT_FLOAT_EQ(v.x, 1.0f - 0.15f);
  EXPECT_FLOAT_EQ(v.y, 2.0f + 0.3f);
  EXPECT_FLOAT_EQ(v.z, -1.0f - 0.06f);
}

// Molteni-Colagrossi delta-SPH (wcsph_pair.h, PHYSICS.md):
//   drho_i/dt += 2 delta h c0 (rho_j - rho_i) (x_ji . grad_i W_ij) / (r^2 + 0.01 h^2) m_j / rho_j
// x_ji . grad_i W_ij = -r^2 F(r) > 0, so density diffuses from the denser particle. (No
// gravity here: the hydrostatic part is 0; HydrostaticColumnHasNone below.)
TEST(DensityDiffusion, AnalyticValueAndDirection) {
  SphParams p = water();
  p.gravity = Vec3{0.0f, 0.0f, 0.0f};
  p.delta = 0.1f;
  const WendlandC2 k = WendlandC2::make(p.h);
  const Vec3 x_ij{0.006f, -0.004f, 0.009f};
  const double r2 = 0.006 * 0.006 + 0.004 * 0.004 + 0.009 * 0.009, r = std::sqrt(r2);
  const PairGeometry g = make_pair(k, x_ij, norm2(x_ij));
  for (auto [rho_i, rho_j] : {std::pair{1000.0f, 1100.0f}, std::pair{1100.0f, 1000.0f}}) {
    const double want = 2.0 * 0.1 * p.h * p.c0 * (double(rho_j) - rho_i) * (-r2 * f_ref(p.h, r)) /
                        (r2 + 0.01 * p.h * p.h) * p.mass / rho_j;
    const float got = density_diffusion_term(p, g, rho_i, rho_j);
    EXPECT_NEAR(got, want, 1e-5 * std::fabs(want)) << rho_i << " " << rho_j;
    EXPECT_EQ(got > 0.0f, rho_j > rho_i);  // toward the neighbour's density
  }
}

// Fourtakas et al.'s correction: a column at rest diffuses no density, however its
// neighbours are cut (here the bottom particle of a column, with neighbours above only);
// without the correction (g taken out of the term while the densities keep the column's
// profile) it does, by about the column's gradient. At rest dP / rho = g dz, with Tait's
// P(rho): c0^2 / 6 ((rho / rho0)^6 - 1) = g (H - z).
TEST(DensityDiffusion, HydrostaticColumnHasNone) {
  SphParams p = water();
  p.delta = 0.1f;
  const WendlandC2 k = WendlandC2::make(p.h);
  const double g = 9.81, H = 0.5;
  auto rho_at = [&](double z) {
    return float(p.rho0 * std::pow(1.0 + 6.0 * g * (H - z) / (p.c0 * p.c0), 1.0 / 6.0));
  };
  float with = 0.0f, without = 0.0f, scale = 0.0f;
  SphParams flat = p;
  flat.gravity = Vec3{0.0f, 0.0f, 0.0f};
  const float z_i = 0.5f * p.dp;
  for (int a = -3; a <= 3; ++a)
    for (int b = -3; b <= 3; ++b)
      for (int c = 1; c <= 3; ++c) {  // the neighbours above the bottom particle
        const Vec3 x_ij{-a * p.dp, -b * p.dp, -c * p.dp};
        const float r2 = norm2(x_ij);
        if (!(r2 < k.support2)) continue;
        const PairGeometry pg = make_pair(k, x_ij, r2);
        const float rho_i = rho_at(z_i), rho_j = rho_at(z_i + c * p.dp);
        with += density_diffusion_term(p, pg, rho_i, rho_j);
        without += density_diffusion_term(flat, pg, rho_i, rho_j);
        scale += std::fabs(density_diffusion_term(flat, pg, rho_i, rho_j));
      }
  EXPECT_LT(without, -0.5f * scale);          // the bottom particle loses density: the drift
  EXPECT_LT(std::fabs(with), 2e-3f * scale);  // (float rounding of the densities)
}

// SPEC §1 momentum: a_i = -sum_j m (P_i / rho_i^2 + P_j / rho_j^2 + Pi_ij + V_ij) grad_i W_ij,
// with Monaghan's Pi_ij = -alpha c0 mu_ij / rho_ij for approaching pairs only,
// mu_ij = h v_ij . x_ij / (r^2 + 0.01 h^2), rho_ij the mean density, and the physical
// viscosity V_ij = -2 (d + 2) nu (v_ij . x_ij) / (rho_ij (r^2 + 0.01 h^2)) for every pair,
// approaching or receding; and mu_max records |mu_ij| for the CFL step. One pair, both
// directions of v_ij.
static void expect_momentum_term(const SphParams& p) {
  const WendlandC2 k = WendlandC2::make(p.h);
  const Vec3 x_ij{0.008f, 0.003f, -0.005f};
  const double r2 = 0.008 * 0.008 + 0.003 * 0.003 + 0.005 * 0.005, r = std::sqrt(r2);
  const PairGeometry g = make_pair(k, x_ij, norm2(x_ij));
  const float rho_i = 1000.0f, rho_j = 1100.0f;
  const float qi = 0.004f, qj = 0.009f;  // P / rho^2 of each (any values: linear in them)
  const double f = f_ref(p.h, r), den = r2 + 0.01 * p.h * p.h, rho_ij = 0.5 * (rho_i + rho_j);
  for (const Vec3 v_ij : {Vec3{-0.6f, 0.1f, 0.3f}, Vec3{0.6f, -0.1f, -0.3f}}) {
    const double vx = 0.008 * v_ij.x + 0.003 * v_ij.y - 0.005 * v_ij.z;
    double coef = qi + qj - 10.0 * double(p.nu) * vx / (rho_ij * den);
    if (vx < 0.0) coef += -double(p.alpha) * p.c0 * (p.h * vx / den) / rho_ij;
    MuMax mu;
    const Vec3 a = momentum_term(p, g, v_ij, rho_i, qi, rho_j, qj, &mu);
    const double s = -p.mass * coef * f;
    EXPECT_NEAR(a.x, s * 0.008, 1e-5 * std::fabs(s * 0.008)) << vx;
    EXPECT_NEAR(a.y, s * 0.003, 1e-5 * std::fabs(s * 0.003)) << vx;
    EXPECT_NEAR(a.z, s * -0.005, 1e-5 * std::fabs(s * 0.005)) << vx;
    EXPECT_NEAR(mu.value(p.h), p.h * std::fabs(vx) / den, 1e-5 * p.h * std::fabs(vx) / den);
  }
}

TEST(MomentumFormulas, PressureAndViscosityAnalytic) {
  SphParams p = water();
  p.alpha = 0.5f;
  expect_momentum_term(p);
  p.nu = 2e-3f;  // with the physical viscosity too
  expect_momentum_term(p);
}

// The physical viscosity alone: antisymmetric in (i, j), so the pair's forces cancel;
// zero for a rigid rotation (v_ij perpendicular to x_ij).
TEST(MomentumFormulas, PhysicalViscosityIsCentralAndAntisymmetric) {
  SphParams p = water();
  p.nu = 2e-3f;
  expect_momentum_term(p);
  const WendlandC2 k = WendlandC2::make(p.h);
  const Vec3 x_ij{0.008f, 0.003f, -0.005f};
  const double r2 = 0.008 * 0.008 + 0.003 * 0.003 + 0.005 * 0.005;
  const double f = f_ref(p.h, std::sqrt(r2)), den = r2 + 0.01 * p.h * p.h;
  const PairGeometry g = make_pair(k, x_ij, norm2(x_ij));
  const float rho_i = 1000.0f, rho_j = 1100.0f;
  MuMax mu;
  for (const Vec3 v_ij : {Vec3{-0.6f, 0.1f, 0.3f}, Vec3{0.6f, -0.1f, -0.3f}}) {
    // j's side of the pair (x_ji = -x_ij, v_ji = -v_ij, same densities): the opposite force.
    const PairGeometry gj = make_pair(k, -1.0f * x_ij, norm2(x_ij));
    const Vec3 aj = momentum_term(p, gj, -1.0f * v_ij, rho_j, 0.0f, rho_i, 0.0f, &mu);
    const Vec3 ai = momentum_term(p, g, v_ij, rho_i, 0.0f, rho_j, 0.0f, &mu);
    EXPECT_NEAR(ai.x + aj.x, 0.0, 1e-6 * std::fabs(ai.x));
    EXPECT_NEAR(ai.z + aj.z, 0.0, 1e-6 * std::fabs(ai.z));
    EXPECT_GT(std::fabs(ai.x), 0.0f);
  }
  // A rigid rotation: v_ij = w x x_ij is perpendicular to x_ij, no viscous force.
  const Vec3 w{0.0f, 0.0f, 30.0f};
  const Vec3 v_rot{w.y * x_ij.z - w.z * x_ij.y, w.z * x_ij.x - w.x * x_ij.z,
                   w.x * x_ij.y - w.y * x_ij.x};
  const Vec3 a = momentum_term(p, g, v_rot, rho_i, 0.0f, rho_j, 0.0f, &mu);
  EXPECT_LT(norm(a), 1e-6f * p.mass * std::fabs(float(f)) * 30.0f * float(r2) / float(den));
}

// The viscous step bound: an adaptive step is at most CFL 0.5 h^2 / nu (fixed steps are kept).
TEST(TimeStepFormulas, ViscousDiffusionBoundsTheAdaptiveStep) {
  SphParams p = water();
  const TimeStepRule rule{0.0, 0.2};
  const double acoustic = 0.2 * p.h / p.c0;
  EXPECT_NEAR(next_time_step(p, rule, 1e30f), acoustic, 1e-9 * acoustic);
  p.nu = 1.0f;  // CFL 0.5 h^2 / nu well under CFL h / c0
  const double dt_nu = 0.2 * 0.5 * double(p.h) * p.h / 1.0;
  ASSERT_LT(dt_nu, acoustic);
  EXPECT_NEAR(next_time_step(p, rule, 1e30f), dt_nu, 1e-9 * dt_nu);
  EXPECT_NEAR(initial_time_step(p, rule), dt_nu, 1e-9 * dt_nu);
  EXPECT_DOUBLE_EQ(next_time_step(p, TimeStepRule{1e-3, 0.2}, 1e30f), 1e-3);
  // It takes the CFL number: a smaller CFL shortens it too.
  EXPECT_NEAR(next_time_step(p, TimeStepRule{0.0, 0.05}, 1e30f), dt_nu / 4, 1e-9 * dt_nu);
}

// Connection control (connections_takahashi2016.h): a connection between two materials
// takes the mean of their breaking stretch, yield ratio and creep rate; a breaking stretch
// set on one side only applies as set.
TEST(ConnectionControlFormulas, PairControlTakesTheMeans) {
  const Material a{0.01f, 0.5f, 1.4f, 0.1f, 2.0f, 0}, b{0.01f, 0.5f, 2.0f, 0.3f, 4.0f, 0};
  const ConnectionControl ab = pair_control(a, b);
  EXPECT_FLOAT_EQ(ab.break_stretch, 1.7f);
  EXPECT_FLOAT_EQ(ab.yield_ratio, 0.2f);
  EXPECT_FLOAT_EQ(ab.plasticity_rate, 3.0f);
  const Material none{0.01f, 0.5f, 0.0f, 0.0f, 0.0f, 0};
  EXPECT_FLOAT_EQ(pair_control(a, none).break_stretch, 1.4f);
  EXPECT_FLOAT_EQ(pair_control(none, b).break_stretch, 2.0f);
  EXPECT_FLOAT_EQ(pair_control(none, none).break_stretch, 0.0f);
}

// Breaking: L > break_stretch r0 ends the connection, L below does not; 0 never breaks.
TEST(ConnectionControlFormulas, BreaksBeyondTheStretchTimesTheRestLength) {
  const ConnectionControl cc{1.5f, 0.0f, 0.0f};
  const float r0 = 0.02f;
  EXPECT_TRUE(connection_breaks(cc, 0.0302f, r0));
  EXPECT_FALSE(connection_breaks(cc, 0.0298f, r0));
  EXPECT_FALSE(connection_breaks(ConnectionControl{0.0f, 0.0f, 0.0f}, 1.0f, r0));
}

// Plasticity (Clavet et al. 2005): beyond the yield strain gamma, r0 creeps toward L at
// rate alpha: r0 += dt alpha (L - (1 + gamma) r0) stretched, r0 -= dt alpha ((1 - gamma) r0
// - L) compressed, unchanged in between. gamma = 0.1, alpha = 5 /s, dt = 1e-3 s, r0 = 0.01:
TEST(ConnectionControlFormulas, PlasticCreepAnalytic) {
  const ConnectionControl cc{0.0f, 0.1f, 5.0f};
  const float r0 = 0.01f, dt = 1e-3f;
  // L = 0.012 > 0.011: r0 + 5e-3 * 0.001 = 0.010005.
  EXPECT_NEAR(plastic_rest_length(cc, 0.012f, r0, dt), 0.010005f, 2e-9f);
  // L = 0.0085 < 0.009: r0 - 5e-3 * 0.0005 = 0.0099975 (shorter: toward L).
  EXPECT_NEAR(plastic_rest_length(cc, 0.0085f, r0, dt), 0.0099975f, 2e-9f);
  EXPECT_FLOAT_EQ(plastic_rest_length(cc, 0.0105f, r0, dt), r0);
  EXPECT_FLOAT_EQ(plastic_rest_length(cc, 0.0095f, r0, dt), r0);
}

// A creep step dt alpha beyond 1/(1 + gamma) (1/(1 - gamma)) is clamped to it: r0 relaxes
// at most to the length that puts L at the yield strain, never past it (the explicit update
// would give r0 = 0.01 + 2 * 0.001 = 0.012 for L = 0.012: L/r0 = 1, past the yield band, and
// for dt alpha = 20 a rest length longer than L; compressed, 0.01 - 2 * 0.0005 = 0.009 < L/0.9).
TEST(ConnectionControlFormulas, PlasticCreepNeverOvershootsTheYieldLength) {
  const ConnectionControl cc{0.0f, 0.1f, 2000.0f};
  const float r0 = 0.01f, dt = 1e-3f;  // dt alpha = 2 > 1/1.1 and > 1/0.9
  EXPECT_NEAR(plastic_rest_length(cc, 0.012f, r0, dt), 0.012f / 1.1f, 2e-9f);
  EXPECT_NEAR(plastic_rest_length(cc, 0.0085f, r0, dt), 0.0085f / 0.9f, 2e-9f);
  // Below the clamp the explicit update is unchanged: dt alpha = 0.5.
  const ConnectionControl slow{0.0f, 0.1f, 500.0f};
  EXPECT_NEAR(plastic_rest_length(slow, 0.012f, r0, dt), 0.0105f, 2e-9f);
  // gamma = 1: no compressive yield (lo = 0), the stretched clamp is 1/2.
  const ConnectionControl full{0.0f, 1.0f, 2000.0f};
  EXPECT_NEAR(plastic_rest_length(full, 0.03f, r0, dt), 0.015f, 2e-9f);
  EXPECT_FLOAT_EQ(plastic_rest_length(full, 0.001f, r0, dt), r0);
}

// ---------------------------------------------------------------------------------------
// The step stages against a brute-force reference of SPEC §1-2 (double precision).

namespace {

struct D3 {
  double x = 0, y = 0, z = 0;
};
D3 operator+(D3 a, D3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
D3 operator-(D3 a, D3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
D3 operator*(double s, D3 a) { return {s * a.x, s * a.y, s * a.z}; }
double dot3(D3 a, D3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
double len(D3 a) { return std::sqrt(dot3(a, a)); }
D3 d3(const Vec4& v) { return {v.x, v.y, v.z}; }
D3 d3(const Vec3& v) { return {v.x, v.y, v.z}; }
D3 cross3(D3 a, D3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}

// A moving body's point (body_motion.h's formula, in double): where the point at x0 at
// t = 0 is at time t, and its velocity.
std::pair<D3, D3> ref_body_point(const BodyMotion& m, D3 x0, double t) {
  const D3 r0 = x0 - d3(m.center);
  const double span = m.stop - m.start, tau = std::clamp(t - m.start, 0.0, span);
  const bool moving = t - m.start >= 0.0 && t - m.start < span;
  const double w = 2.0 * M_PI * m.frequency, ph = m.phase;
  const D3 amp = d3(m.amplitude), om = d3(m.omega);
  D3 x = d3(m.center) + tau * d3(m.velocity) + (std::sin(w * tau + ph) - std::sin(ph)) * amp;
  D3 r = r0;
  const double wl = len(om);
  if (wl > 0.0) {
    const D3 k = (1.0 / wl) * om;
    const double a = wl * tau;
    r = std::cos(a) * r0 + std::sin(a) * cross3(k, r0) + (dot3(k, r0) * (1.0 - std::cos(a))) * k;
  }
  x = x + r;
  D3 v;
  if (moving) v = d3(m.velocity) + (w * std::cos(w * tau + ph)) * amp + cross3(om, r);
  return {x, v};
}

// A run's state as the reference keeps it: particles by id (fluid first, then walls).
struct RefState {
  std::vector<D3> x, v;
  std::vector<double> rho;
  std::vector<int> mat;    // fluid: material; wall: -1
  std::vector<D3> prev_v;  // Verlet: the previous step's v, rho
  std::vector<double> prev_rho;
  int64_t step = 0;
  double time = 0.0;
  double dt = 0.0;  // the step the next step takes
  uint32_t stride = 0;
  std::vector<uint32_t> partner;
  std::vector<double> rest;  // < 0: broken
  std::vector<uint8_t> count;
  // Stick: each fluid particle's boundary connections (partner id -> rest) and best count.
  std::vector<std::map<uint32_t, double>> bconn;
  std::vector<uint32_t> bbest;
};

class Reference {
 public:
  Reference(const InitialState& init)
      : p_(init.params), rule_(init.time_step), bodies_(init.bodies), body_ref_(init.body_ref) {
    const size_t n = init.pos.size();
    nf_ = p_.n_fluid;
    s_.x.resize(n);
    s_.v.resize(n);
    s_.rho.resize(n);
    s_.mat.resize(n);
    for (size_t i = 0; i < n; ++i) {
      s_.x[i] = d3(init.pos[i]);
      s_.v[i] = d3(xyz(init.velrho[i]));
      s_.rho[i] = init.velrho[i].w;
      s_.mat[i] = i < nf_ ? static_cast<int>(init.pos[i].w) : -1;
      if (i >= nf_) body_.push_back(body_of(init.pos[i]));
    }
    s_.prev_v = s_.v;
    s_.prev_rho = s_.rho;
    s_.stride = init.conn_stride;
    s_.partner = init.conn_partner;
    s_.rest.assign(init.conn_rest.begin(), init.conn_rest.end());
    s_.count = init.conn_count;
    s_.bconn.resize(nf_);
    s_.bbest.assign(nf_, 0);
    h_ = p_.h;
    c0_ = p_.c0;
    rho0_ = p_.rho0;
    m_ = double(p_.rho0) * p_.dp * p_.dp * p_.dp;
    // The first step: CFL min(h / c0, sqrt(h / |g|)), or the fixed step.
    const double g = len(d3(p_.gravity));
    s_.dt = rule_.dt_fixed > 0.0
                ? rule_.dt_fixed
                : std::min(rule_.cfl * std::min(h_ / c0_, g > 0.0 ? std::sqrt(h_ / g) : 1e300),
                           nu_bound());
  }

  const RefState& state() const { return s_; }

  void step() {
    const size_t n = s_.x.size();
    const double dt = static_cast<float>(s_.dt);  // the backends step in float
    const bool verlet = p_.verlet != 0;
    const bool euler = !verlet || s_.step % p_.verlet_steps == 0;
    const double leap = euler ? dt : 2.0 * dt;
    const D3 g = d3(p_.gravity);
    const double support2 = 4.0 * h_ * h_, eta2 = 0.01 * h_ * h_;
    std::vector<double> q(n);  // P / rho^2, Tait with gamma = 7, B = c0^2 rho0 / 7
    for (size_t i = 0; i < n; ++i)
      q[i] = c0_ * c0_ * rho0_ / 7.0 * (std::pow(s_.rho[i] / rho0_, 7.0) - 1.0) /
             (s_.rho[i] * s_.rho[i]);
    std::vector<D3> vstar(n), x_new = s_.x, v_new(n);
    std::vector<double> rho_star(n), rho_new(n);
    double min_bound = 1e300;
    // Stage 2-3: continuity, momentum, v*, rho, the CFL bound.
    for (size_t i = 0; i < n; ++i) {
      const D3 base_v = euler ? s_.v[i] : s_.prev_v[i];
      const double base_rho = euler ? s_.rho[i] : s_.prev_rho[i];
      double drho = 0.0, mu_max = 0.0;
      D3 a;
      for (size_t j = 0; j < n; ++j) {
        const D3 x_ij = s_.x[i] - s_.x[j];
        const double r2 = dot3(x_ij, x_ij);
        if (j == i || !(r2 < support2)) continue;
        const double r = std::sqrt(r2), f = f_ref(h_, r);
        const bool fluid_j = j < nf_;
        if (i >= nf_) {  // a wall: continuity from fluid neighbours only, its own v its body's
          if (fluid_j && !p_.symplectic_density) drho += m_ * dot3(s_.v[i] - s_.v[j], x_ij) * f;
          continue;
        }
        const D3 v_ij = s_.v[i] - s_.v[j];
        const double vx = dot3(v_ij, x_ij);
        if (!p_.symplectic_density) drho += m_ * vx * f;
        if (fluid_j && p_.delta > 0.0f) {  // less the hydrostatic difference rho_ij g . x_ji / c^2
          const double rho_m = 0.5 * (s_.rho[i] + s_.rho[j]), ratio = rho_m / p_.rho0;
          const double hydro =
              rho_m * dot3(d3(p_.gravity), x_ij) / (c0_ * c0_ * std::pow(ratio, 6));
          drho += 2.0 * p_.delta * h_ * c0_ * (s_.rho[j] - s_.rho[i] + hydro) * (-r2 * f) /
                  (r2 + eta2) * m_ / s_.rho[j];
        }
        double coef = q[i] + q[j];
        const double mu = h_ * vx / (r2 + eta2);
        if (p_.alpha > 0.0f && vx < 0.0)
          coef += -p_.alpha * c0_ * mu / (0.5 * (s_.rho[i] + s_.rho[j]));
        coef += -10.0 * double(p_.nu) * vx / (0.5 * (s_.rho[i] + s_.rho[j]) * (r2 + eta2));
        a = a + (-m_ * coef * f) * x_ij;
        mu_max = std::max(mu_max, std::fabs(mu));
      }
      if (i >= nf_) {  // walls only push: rho >= rho0
        rho_star[i] = p_.symplectic_density ? s_.rho[i] : std::max(rho0_, base_rho + drho * leap);
        vstar[i] = s_.v[i];
        continue;
      }
      const double an = len(a);
      min_bound = std::min({min_bound, an > 0.0 ? std::sqrt(h_ / an) : 1e300, h_ / (c0_ + mu_max)});
      if (verlet) {
        v_new[i] = base_v + leap * (a + g);
        rho_new[i] = base_rho + drho * leap;
        x_new[i] = s_.x[i] + dt * s_.v[i] + (0.5 * dt * dt) * (a + g);
      }
      vstar[i] = s_.v[i] + dt * (a + g);
      rho_star[i] = s_.rho[i] + drho * dt;
    }
    if (verlet) {
      for (size_t i = nf_; i < n; ++i) {
        rho_new[i] = rho_star[i];
        wall_next(i, &x_new[i], &v_new[i]);
      }
      s_.prev_v = s_.v;
      s_.prev_rho = s_.rho;
      finish(x_new, v_new, rho_new, min_bound);
      return;
    }
    // Stage 3b, stick: rebuild where more walls are within the connection radius than at
    // the last rebuild, rest length the current distance.
    const double conn_r2 = double(p_.connection_radius) * p_.connection_radius;
    if (p_.stick)
      for (size_t i = 0; i < nf_; ++i) {
        std::map<uint32_t, double> found;
        for (size_t k = nf_; k < n; ++k) {
          const double r2 = dot3(s_.x[i] - s_.x[k], s_.x[i] - s_.x[k]);
          if (r2 < conn_r2) found[static_cast<uint32_t>(k)] = std::sqrt(r2);
        }
        EXPECT_LE(found.size(), size_t(kMaxBoundaryConnections));  // the test's premise
        if (found.size() > s_.bbest[i]) {
          s_.bconn[i] = found;
          s_.bbest[i] = static_cast<uint32_t>(found.size());
        }
      }
    // Stage 4-5: XSPH from v*, (symplectic) continuity from v*, connection correction on
    // predicted positions p = x + dt v*, then v and x.
    std::vector<double> rest = s_.rest;
    for (size_t i = 0; i < n; ++i) {
      if (i >= nf_) {
        double drho = 0.0;
        if (p_.symplectic_density)
          for (size_t j = 0; j < nf_; ++j) {
            const D3 x_ij = s_.x[i] - s_.x[j];
            const double r2 = dot3(x_ij, x_ij);
            if (r2 < support2)
              drho += m_ * dot3(vstar[i] - vstar[j], x_ij) * f_ref(h_, std::sqrt(r2));
          }
        rho_new[i] = p_.symplectic_density ? std::max(rho0_, rho_star[i] + drho * dt) : rho_star[i];
        wall_next(i, &x_new[i], &v_new[i]);
        continue;
      }
      const Material& mi = p_.materials[s_.mat[i]];
      D3 xsph;
      double drho = 0.0;
      for (size_t j = 0; j < n; ++j) {
        const D3 x_ij = s_.x[i] - s_.x[j];
        const double r2 = dot3(x_ij, x_ij);
        if (j == i || !(r2 < support2)) continue;
        const double r = std::sqrt(r2);
        const D3 v_ij = vstar[i] - vstar[j];  // a wall's v* is its velocity
        if (j < nf_) xsph = xsph + (m_ / rho_star[j] * w_ref(h_, r)) * v_ij;
        if (p_.symplectic_density) drho += m_ * dot3(v_ij, x_ij) * f_ref(h_, r);
      }
      D3 v = vstar[i] - double(mi.xsph_eps) * xsph;
      const D3 pred_i = s_.x[i] + dt * vstar[i];
      const double ci = c_eff(mi.correction, dt);
      D3 dv;
      for (uint32_t c = 0; c < (s_.count.empty() ? 0u : s_.count[i]); ++c) {
        const size_t slot = i * s_.stride + c;
        double r0 = rest[slot];
        if (r0 < 0.0) continue;
        const uint32_t j = s_.partner[slot];
        const Material& mj = p_.materials[s_.mat[j]];
        const D3 p_ij = pred_i - (s_.x[j] + dt * vstar[j]);
        const double L = len(p_ij);
        if (p_.connection_control) {
          const double brk = mi.break_stretch > 0.0f && mj.break_stretch > 0.0f
                                 ? 0.5 * (double(mi.break_stretch) + mj.break_stretch)
                                 : std::max(mi.break_stretch, mj.break_stretch);
          if (brk > 0.0 && L > brk * r0) {
            s_.rest[slot] = -1.0;
            continue;
          }
          const double gam = 0.5 * (double(mi.yield_ratio) + mj.yield_ratio);
          const double alpha = 0.5 * (double(mi.plasticity_rate) + mj.plasticity_rate);
          if (gam > 0.0 && alpha > 0.0) {
            if (L > (1.0 + gam) * r0)
              r0 += std::min(dt * alpha, 1.0 / (1.0 + gam)) * (L - (1.0 + gam) * r0);
            else if (L < (1.0 - gam) * r0)
              r0 -= std::min(dt * alpha, 1.0 / (1.0 - gam)) * ((1.0 - gam) * r0 - L);
          }
          s_.rest[slot] = r0;
        }
        // (c_i + c_j) / 2 times m_j / (m_i + m_j) = 1/2 (equal masses); connections pull.
        const double coef = 0.5 * (ci + c_eff(mj.correction, dt)) * 0.5;
        if (L > r0) dv = dv + (-coef * (L - r0) / (dt * L)) * p_ij;
      }
      if (p_.stick)
        for (const auto& [k, r0] : s_.bconn[i]) {  // a wall: factor 1, c_k = c_i
          const D3 p_ik = pred_i - (s_.x[k] + dt * vstar[k]);
          const double L = len(p_ik);
          if (L > r0) dv = dv + (-ci * (L - r0) / (dt * L)) * p_ik;
        }
      v_new[i] = v + dv;
      rho_new[i] = rho_star[i] + drho * dt;
      x_new[i] = s_.x[i] + dt * v_new[i];
    }
    finish(x_new, v_new, rho_new, min_bound);
  }

 private:
  // A wall at the end of the step: its body's pose and velocity then (static: as it is).
  void wall_next(size_t i, D3* x, D3* v) const {
    const int body = body_[i - nf_];
    if (body == 0) {
      *x = s_.x[i];
      *v = D3{};
      return;
    }
    const auto [xb, vb] =
        ref_body_point(bodies_[body - 1], d3(body_ref_[i - nf_]), s_.time + s_.dt);
    *x = xb;
    *v = vb;
  }

  double c_eff(float c, double dt) const {
    if (p_.dt_ref <= 0.0f || c <= 0.0f) return c;
    if (c >= 1.0f) return 1.0;
    return 1.0 - std::pow(1.0 - c, dt / p_.dt_ref);
  }

  void finish(const std::vector<D3>& x, const std::vector<D3>& v, const std::vector<double>& rho,
              double min_bound) {
    s_.x = x;
    s_.v = v;
    s_.rho = rho;
    s_.step += 1;
    s_.time += s_.dt;
    s_.dt = rule_.dt_fixed > 0.0 ? rule_.dt_fixed
                                 : std::min(rule_.cfl * std::min(min_bound, h_ / c0_), nu_bound());
  }

  SphParams p_;
  TimeStepRule rule_;
  std::vector<BodyMotion> bodies_;
  std::vector<Vec4> body_ref_;
  std::vector<int> body_;  // by wall index (id - n_fluid): 0 static, k moving body k
  size_t nf_ = 0;
  double h_, c0_, rho0_, m_;
  // The viscous diffusion bound of an adaptive step, CFL 0.5 h^2 / nu (none without nu).
  double nu_bound() const {
    return p_.nu > 0.0f ? rule_.cfl * 0.5 * h_ * h_ / double(p_.nu) : 1e300;
  }
  RefState s_;
};

// A scene: fluid particles (jittered lattice, random v and rho, materials alternating)
// over a patch of wall particles two layers thick.
struct Scene {
  SphParams p;
  TimeStepRule rule{0.0, 0.2};
  std::vector<Vec4> fluid_pos, fluid_velrho, wall_pos, wall_velrho;
};

Scene cluster_scene(uint32_t seed, int nx, int ny, int nz, bool walls) {
  Scene sc;
  sc.p = water();
  SphParams& p = sc.p;
  p.n_materials = 2;
  p.box_min = Vec3{-0.1f, -0.1f, -0.1f};
  p.box_max = Vec3{0.2f, 0.2f, 0.2f};
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> jitter(-0.15f, 0.15f), vel(-0.3f, 0.3f),
      rho(990.0f, 1020.0f), wall_rho(1000.0f, 1015.0f);
  const float dp = p.dp;
  for (int i = 0; i < nx; ++i)
    for (int j = 0; j < ny; ++j)
      for (int l = 0; l < nz; ++l) {
        const float m = float(sc.fluid_pos.size() % 2);
        sc.fluid_pos.push_back(Vec4{(2.0f + i + jitter(rng)) * dp, (2.0f + j + jitter(rng)) * dp,
                                    (1.0f + l + jitter(rng)) * dp, m});
        sc.fluid_velrho.push_back(Vec4{vel(rng), vel(rng), vel(rng), rho(rng)});
      }
  if (walls)
    for (int i = 0; i < nx + 4; ++i)
      for (int j = 0; j < ny + 4; ++j)
        for (int l = 0; l < 2; ++l) {
          sc.wall_pos.push_back(Vec4{i * dp, j * dp, -l * dp, -1.0f});
          sc.wall_velrho.push_back(Vec4{0.0f, 0.0f, 0.0f, wall_rho(rng)});
        }
  return sc;
}

// The InitialState of a scene: connections within the connection radius (setup.h), their
// rest lengths then scaled by a factor in [0.94, 1.04] per pair (both copies alike), so
// that most start stretched and some compressed.
InitialState initial_state(const Scene& sc) {
  InitialState s;
  s.params = sc.p;
  SphParams& p = s.params;
  p.n_fluid = static_cast<uint32_t>(sc.fluid_pos.size());
  set_material_flags(p);
  s.time_step = sc.rule;
  s.pos = sc.fluid_pos;
  s.pos.insert(s.pos.end(), sc.wall_pos.begin(), sc.wall_pos.end());
  s.velrho = sc.fluid_velrho;
  s.velrho.insert(s.velrho.end(), sc.wall_velrho.begin(), sc.wall_velrho.end());
  build_connections(s, p.connection_radius);
  for (uint32_t i = 0; i < p.n_fluid && !s.conn_count.empty(); ++i)
    for (uint32_t c = 0; c < s.conn_count[i]; ++c) {
      const uint32_t j = s.conn_partner[size_t(i) * s.conn_stride + c];
      const uint32_t a = std::min(i, j), b = std::max(i, j);
      const float u = float((a * 7919u + b * 104729u) % 1000u) / 1000.0f;
      s.conn_rest[size_t(i) * s.conn_stride + c] *= 0.94f + 0.1f * u;
    }
  Vec3 lo = p.box_min, hi = p.box_max;
  for (const Vec4& w : sc.wall_pos) {
    lo = Vec3{std::min(lo.x, w.x), std::min(lo.y, w.y), std::min(lo.z, w.z)};
    hi = Vec3{std::max(hi.x, w.x), std::max(hi.y, w.y), std::max(hi.z, w.z)};
  }
  s.grid = make_grid(lo, hi, 2.0f * p.h, 2);
  return s;
}

double max_abs(const std::vector<double>& v) {
  double m = 0.0;
  for (double x : v) m = std::max(m, std::fabs(x));
  return m;
}

// Runs `steps` steps on the CPU backend and on the reference and compares after each:
// the change of every particle's x, v and rho over the step (fluid and walls), the next
// time step, and the connection tables (rest lengths with breaking and plasticity; stick's
// boundary connections). Tolerance: 3e-4 of the largest change of each quantity over all
// particles (float against double: measured agreement ~1e-5 of it) plus float's
// resolution of the values themselves.
void compare_run(const InitialState& init, int steps) {
  std::unique_ptr<Backend> backend = make_cpu_backend(init, 1);
  Reference ref(init);
  const size_t n = init.pos.size(), nf = init.params.n_fluid;
  Snapshot prev = backend->snapshot();
  for (int s = 0; s < steps; ++s) {
    const RefState before = ref.state();
    ASSERT_NEAR(backend->state().dt, before.dt, 1e-6 * before.dt) << "step " << s;
    backend->advance(1e30, 1);
    ref.step();
    const RefState& r = ref.state();
    const Snapshot now = backend->snapshot();
    std::vector<double> dx, dv, drho;
    for (size_t i = 0; i < n; ++i) {
      const D3 ddx = r.x[i] - before.x[i], ddv = r.v[i] - before.v[i];
      dx.insert(dx.end(), {ddx.x, ddx.y, ddx.z});
      dv.insert(dv.end(), {ddv.x, ddv.y, ddv.z});
      drho.push_back(r.rho[i] - before.rho[i]);
    }
    const double tol_x = 3e-4 * max_abs(dx) + 1e-8, tol_v = 3e-4 * max_abs(dv) + 1e-6,
                 tol_rho = 3e-4 * max_abs(drho) + 2e-4;
    ASSERT_GT(max_abs(dv), 1e-3);  // something happened
    int bad = 0;
    for (size_t i = 0; i < n && bad < 5; ++i) {
      const D3 gx = d3(now.pos[i]) - d3(prev.pos[i]),
               gv = d3(xyz(now.velrho[i])) - d3(xyz(prev.velrho[i]));
      const double gr = double(now.velrho[i].w) - prev.velrho[i].w;
      const double e[7] = {gx.x - dx[3 * i], gx.y - dx[3 * i + 1], gx.z - dx[3 * i + 2],
                           gv.x - dv[3 * i], gv.y - dv[3 * i + 1], gv.z - dv[3 * i + 2],
                           gr - drho[i]};
      const bool ok = std::fabs(e[0]) < tol_x && std::fabs(e[1]) < tol_x &&
                      std::fabs(e[2]) < tol_x && std::fabs(e[3]) < tol_v &&
                      std::fabs(e[4]) < tol_v && std::fabs(e[5]) < tol_v &&
                      std::fabs(e[6]) < tol_rho;
      if (!ok) {
        ++bad;
        ADD_FAILURE() << "step " << s << (i < nf ? " fluid " : " wall ") << i << ": dx err ("
                      << e[0] << ", " << e[1] << ", " << e[2] << ") tol " << tol_x << "; dv err ("
                      << e[3] << ", " << e[4] << ", " << e[5] << ") tol " << tol_v << "; drho err "
                      << e[6] << " tol " << tol_rho;
      }
    }
    EXPECT_NEAR(backend->state().dt, r.dt, 1e-5 * r.dt) << "next step, after step " << s;
    const BackendState st = backend->save_state();
    ASSERT_EQ(st.conn_rest.size(), r.rest.size());
    for (size_t k = 0; k < r.rest.size(); ++k)
      EXPECT_NEAR(st.conn_rest[k], r.rest[k], 1e-8 + 1e-5 * std::fabs(r.rest[k]))
          << "rest length slot " << k << " after step " << s;
    if (init.params.stick)
      for (size_t i = 0; i < nf; ++i) {
        std::map<uint32_t, double> got;
        for (uint32_t c = 0; c < st.bcount[i]; ++c)
          got[st.bpartner[i * kMaxBoundaryConnections + c]] =
              st.brest[i * kMaxBoundaryConnections + c];
        ASSERT_EQ(got.size(), r.bconn[i].size()) << "fluid " << i << " after step " << s;
        for (const auto& [k, r0] : r.bconn[i]) {
          ASSERT_TRUE(got.count(k)) << "fluid " << i << " wall " << k;
          EXPECT_NEAR(got[k], r0, 1e-8) << "fluid " << i << " wall " << k << " after step " << s;
        }
      }
    prev = now;
  }
}

// An environment variable set for one scope (restored after; nullptr: left as it is).
class ScopedEnv {
 public:
  ScopedEnv(const char* name, const char* value) : name_(name) {
    const char* old = std::getenv(name);
    had_ = old != nullptr;
    if (had_) old_ = old;
    if (value) setenv(name, value, 1);
  }
  ~ScopedEnv() {
    if (had_)
      setenv(name_, old_.c_str(), 1);
    else
      unsetenv(name_);
  }

 private:
  const char* name_;
  bool had_ = false;
  std::string old_;
};

// compare_run with the CPU's 8-lane pair loops (cpu/fluid_lanes.h, the default) and with
// the one-particle loops of stages.h (VESPH_CPU_LANES=0: what the CUDA backend runs, and
// the CPU's fallback for overflowing neighbour rows): the pair terms of each are checked.
void compare_with_reference(const InitialState& init, int steps) {
  for (const char* lanes : {static_cast<const char*>(nullptr), "0"}) {
    ScopedEnv env("VESPH_CPU_LANES", lanes);
    SCOPED_TRACE(lanes ? "VESPH_CPU_LANES=0" : "default loops");
    compare_run(init, steps);
  }
}

// Two materials with different c, eps and connection control; alpha, delta-SPH, nu, c's
// reference step and stick on: every term of SPEC §1 in one scene.
Scene full_scene(uint32_t seed) {
  Scene sc = cluster_scene(seed, 4, 4, 3, true);
  SphParams& p = sc.p;
  p.alpha = 0.05f;
  p.delta = 0.1f;
  p.nu = 2e-4f;
  p.dt_ref = 2e-4f;
  p.stick = 1;
  // Material 1 breaks at 1.05 r0 (material 0 never: the pair's breaking stretch is 1.05);
  // both yield beyond 2% (mean of 1% and 3%) at a creep rate fast enough to show in one step.
  p.materials[0] = Material{0.05f, 0.5f, 0.0f, 0.01f, 800.0f, 0};
  p.materials[1] = Material{0.02f, 0.2f, 1.05f, 0.03f, 1200.0f, 0};
  return sc;
}

// Newtonian water for the Verlet scheme (no XSPH, no connections; alpha, delta-SPH), an Euler
// step every `euler_every` steps.
Scene verlet_scene(uint32_t seed, int euler_every) {
  Scene sc = cluster_scene(seed, 4, 4, 3, true);
  sc.p.alpha = 0.05f;
  sc.p.delta = 0.1f;
  sc.p.verlet = 1;
  sc.p.verlet_steps = euler_every;
  sc.p.materials[0] = sc.p.materials[1] = Material{0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0};
  return sc;
}

}  // namespace

// The seed's step (SPEC §2: continuity with the force, XSPH and connections in the second
// sweep), every term on, two steps (the second sees stick's rebuild rule at an unchanged
// count and the rest lengths plasticity changed in the first).
TEST(StepReference, SeedStepMatchesTheReference) {
  const InitialState init = initial_state(full_scene(11));
  ASSERT_GT(init.conn_stride, 0u);
  compare_with_reference(init, 2);
}

// The same with drho/dt from v* in the second sweep (simulation.density_update =
// "symplectic"): fluid and wall continuity move to stage 4-5; delta-SPH stays in sweep 1.
TEST(StepReference, SymplecticDensityStepMatchesTheReference) {
  Scene sc = full_scene(12);
  sc.p.symplectic_density = 1;
  compare_with_reference(initial_state(sc), 2);
}

// DualSPHysics' Verlet scheme (Newtonian fluid: no XSPH, no connections): an Euler step,
// then leaps over 2 dt from the previous step's v, rho; x^{n+1} = x^n + dt v^n + dt^2/2 a^n.
TEST(StepReference, VerletStepsMatchTheReference) {
  compare_with_reference(initial_state(verlet_scene(13, 40)), 3);
}

// The CFL force bound is sqrt(h / |a_i - g|) (SPEC §1): gravity does not bound the step
// once the run is going. A lattice at rho0 in uniform motion feels no pair force (v_ij = 0,
// P = 0), so under |g| = 1e5 m/s^2 the first step takes the gravity bound of
// initial_time_step, CFL sqrt(h / |g|) = 7.7e-5 s, and the next the acoustic CFL h / c0 =
// 1.5e-4 s (a bound from a rather than a - g would give 7.7e-5 s again).
TEST(StepReference, GravityDoesNotBoundTheStepAfterTheFirst) {
  Scene sc = cluster_scene(14, 3, 3, 3, false);
  sc.p.gravity = Vec3{0.0f, 0.0f, -1e5f};
  sc.p.materials[0] = sc.p.materials[1] = Material{0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0};
  for (size_t i = 0; i < sc.fluid_pos.size(); ++i) {
    Vec4& x = sc.fluid_pos[i];
    x = Vec4{std::round(x.x / sc.p.dp) * sc.p.dp, std::round(x.y / sc.p.dp) * sc.p.dp,
             std::round(x.z / sc.p.dp) * sc.p.dp + 0.1f, x.w};
    sc.fluid_velrho[i] = Vec4{0.2f, -0.1f, 0.0f, 1000.0f};
  }
  const InitialState init = initial_state(sc);
  std::unique_ptr<Backend> b = make_cpu_backend(init, 1);
  const double dt_g = 0.2 * std::sqrt(sc.p.h / 1e5), dt_c = 0.2 * sc.p.h / sc.p.c0;
  EXPECT_NEAR(b->state().dt, dt_g, 1e-6 * dt_g);
  b->advance(1e30, 1);
  EXPECT_NEAR(b->state().time, dt_g, 1e-6 * dt_g);
  EXPECT_NEAR(b->state().dt, dt_c, 1e-6 * dt_c);
  // Free fall: v_z = g dt, the same for every particle.
  const Snapshot snap = b->snapshot();
  for (size_t i = 0; i < sc.fluid_pos.size(); ++i)
    EXPECT_NEAR(snap.velrho[i].z, -1e5 * dt_g, 1e-5 * 1e5 * dt_g);
}

// Merging: two particles of a merging material within the connection radius and not yet
// connected connect, both ends, at their distance at the start of the step.
TEST(StepReference, MergedConnectionRestsAtTheCurrentDistance) {
  SphParams p = water();
  p.gravity = Vec3{0.0f, 0.0f, 0.0f};
  p.materials[0] = Material{0.05f, 0.0f, 0.0f, 0.0f, 0.0f, 1};
  set_material_flags(p);  // merging on
  p.n_fluid = 2;
  p.box_min = Vec3{-0.1f, -0.1f, -0.1f};
  p.box_max = Vec3{0.1f, 0.1f, 0.1f};
  InitialState s;
  s.params = p;
  s.pos = {Vec4{0.0f, 0.0f, 0.0f, 0.0f}, Vec4{0.006f, 0.008f, 0.0f, 0.0f}};  // 0.01 < h
  s.velrho = {Vec4{0.1f, 0.0f, 0.0f, 1000.0f}, Vec4{-0.1f, 0.0f, 0.0f, 1000.0f}};
  s.conn_stride = kMergeSpareSlots;  // no connection yet, only the spare slots
  s.conn_partner.assign(2 * s.conn_stride, 0u);
  s.conn_rest.assign(2 * s.conn_stride, 0.0f);
  s.conn_count.assign(2, 0);
  s.grid = make_grid(p.box_min, p.box_max, 2.0f * p.h, 2);
  std::unique_ptr<Backend> b = make_cpu_backend(s, 1);
  b->advance(1e30, 1);
  const BackendState st = b->save_state();
  ASSERT_EQ(st.conn_count[0], 1);
  ASSERT_EQ(st.conn_count[1], 1);
  EXPECT_EQ(st.conn_partner[0], 1u);
  EXPECT_EQ(st.conn_partner[s.conn_stride], 0u);
  EXPECT_NEAR(st.conn_rest[0], 0.01f, 1e-8f);
  EXPECT_NEAR(st.conn_rest[s.conn_stride], 0.01f, 1e-8f);
}

namespace {

// Moves part of the scene's wall patch as body 1 (the walls at x >= x_split; the rest stay
// static): the motion's parts all on (a translation, an oscillation and a turn about the
// patch's centre), or, `still`, a body that does not move.
InitialState with_moving_walls(InitialState s, float x_split, bool still = false) {
  const uint32_t nf = s.params.n_fluid, nb = s.n_total() - nf;
  BodyMotion m;
  m.center = Vec3{0.02f, 0.02f, -0.005f};
  if (!still) {
    m.velocity = Vec3{0.05f, -0.03f, 0.02f};
    m.omega = Vec3{0.1f, 0.0f, 0.8f};
    m.amplitude = Vec3{0.002f, 0.0f, 0.001f};
    m.frequency = 3.0f;
    m.phase = 0.3f;
  }
  s.bodies = {m};
  s.body_ref.assign(nb, Vec4{0.0f, 0.0f, 0.0f, 0.0f});
  for (uint32_t b = 0; b < nb; ++b) {
    Vec4& x = s.pos[nf + b];
    if (x.x < x_split) continue;
    x.w = body_tag(1);
    s.body_ref[b] = x;
  }
  place_bodies(s, 0.0);
  return s;
}

}  // namespace

// A motion with every part on: a translation, an oscillation and a turn (5 rad/s about
// (0, 0.6, 0.8)), over the window [0.5, 2.5) s.
static BodyMotion every_part_motion() {
  BodyMotion m;
  m.center = Vec3{0.1f, 0.2f, 0.3f};
  m.velocity = Vec3{0.5f, 0.0f, -0.25f};
  m.omega = Vec3{0.0f, 3.0f, 4.0f};
  m.amplitude = Vec3{0.01f, 0.02f, 0.0f};
  m.frequency = 2.0f;
  m.phase = 1.0f;
  m.start = 0.5;
  m.stop = 2.5;
  return m;
}

// A moving body's point: the closed form of body_motion.h in float against the test's
// double one, over a turn, an oscillation and the window's ends; v against the derivative
// of x (central differences).
TEST(BodyMotion, PathAndVelocityMatchTheClosedForm) {
  const BodyMotion m = every_part_motion();
  const Vec3 r0 = m.center + Vec3{0.05f, -0.02f, 0.01f};
  for (double t : {0.0, 0.5, 0.7, 1.3, 2.0, 2.4999, 3.0, 10.0}) {
    const BodyPoint b = body_point(m, r0, t);
    const auto [x, v] = ref_body_point(m, d3(r0), t);
    EXPECT_NEAR(b.x.x, x.x, 2e-6) << t;
    EXPECT_NEAR(b.x.y, x.y, 2e-6) << t;
    EXPECT_NEAR(b.x.z, x.z, 2e-6) << t;
    EXPECT_NEAR(b.v.x, v.x, 2e-6) << t;
    EXPECT_NEAR(b.v.y, v.y, 2e-6) << t;
    EXPECT_NEAR(b.v.z, v.z, 2e-6) << t;
    if (t > 0.5 && t < 2.4) {  // inside the window: v = dx/dt
      const double e = 1e-5;
      const D3 dx = (1.0 / (2.0 * e)) * (ref_body_point(m, d3(r0), t + e).first -
                                         ref_body_point(m, d3(r0), t - e).first);
      EXPECT_NEAR(v.x, dx.x, 1e-6) << t;
      EXPECT_NEAR(v.y, dx.y, 1e-6) << t;
      EXPECT_NEAR(v.z, dx.z, 1e-6) << t;
    }
  }
  // Before the start at rest where it began; after the stop at rest in its last pose.
  const BodyPoint before = body_point(m, r0, 0.2), after = body_point(m, r0, 7.0);
  EXPECT_EQ(before.x.x, r0.x);
  EXPECT_EQ(norm(before.v), 0.0f);
  EXPECT_EQ(norm(after.v), 0.0f);
  const BodyPoint last = body_point(m, r0, 2.5);
  EXPECT_NEAR(norm(after.x - last.x), 0.0f, 1e-7);
  // A rigid motion: distances between points are kept.
  const Vec3 r1 = m.center + Vec3{-0.03f, 0.04f, 0.0f};
  EXPECT_NEAR(norm(body_point(m, r0, 1.7).x - body_point(m, r1, 1.7).x), norm(r0 - r1), 1e-6);
}

// A moving body's acceleration (Adami's walls take it into their pressure): the closed
// form against the central difference of the velocity, inside the window; 0 outside it.
TEST(BodyMotion, AccelerationIsTheVelocitysDerivative) {
  const BodyMotion m = every_part_motion();
  const Vec3 r0 = m.center + Vec3{0.05f, -0.02f, 0.01f};
  for (double t : {0.7, 1.3, 2.0, 2.4}) {
    const Vec3 a = body_acceleration(m, r0, t);
    const double e = 1e-4;
    const D3 dv = (1.0 / (2.0 * e)) * (ref_body_point(m, d3(r0), t + e).second -
                                       ref_body_point(m, d3(r0), t - e).second);
    EXPECT_NEAR(a.x, dv.x, 2e-4 * (1.0 + std::abs(dv.x))) << t;
    EXPECT_NEAR(a.y, dv.y, 2e-4 * (1.0 + std::abs(dv.y))) << t;
    EXPECT_NEAR(a.z, dv.z, 2e-4 * (1.0 + std::abs(dv.z))) << t;
    EXPECT_GT(norm(a), 0.5f) << t;  // the turn's centripetal part alone is |omega|^2 r
  }
  EXPECT_EQ(norm(body_acceleration(m, r0, 0.2)), 0.0f);
  EXPECT_EQ(norm(body_acceleration(m, r0, 3.0)), 0.0f);
}

// A keyframed path of four keys over [0.2, 1.4] s: a translation and a turn about an axis
// that changes (z, then x + z), or with `fixed_axis` about z only.
static BodyMotion keyed_motion(bool linear, bool fixed_axis) {
  BodyMotion m;
  m.center = Vec3{0.1f, 0.2f, 0.3f};
  m.n_keys = 4;
  m.linear = linear ? 1 : 0;
  const double times[4] = {0.2, 0.5, 1.0, 1.4};
  const Vec3 d[4] = {{0, 0, 0}, {0.1f, 0, 0.02f}, {0.15f, 0.05f, 0}, {0.2f, 0.05f, -0.03f}};
  const Vec3 th[4] = {{0, 0, 0},
                      {0, 0, 0.8f},
                      {fixed_axis ? 0.0f : 0.6f, 0, 1.5f},
                      {fixed_axis ? 0.0f : 0.9f, 0, 2.0f}};
  for (int k = 0; k < 4; ++k) {
    m.keys[k].time = times[k];
    m.keys[k].d = d[k];
    m.keys[k].theta = th[k];
  }
  for (int k = 1; k < 3; ++k) {  // Catmull-Rom rates (as the scene sets them)
    const float span = float(times[k + 1] - times[k - 1]);
    m.keys[k].dd = (d[k + 1] - d[k - 1]) * (1.0f / span);
    m.keys[k].dtheta = (th[k + 1] - th[k - 1]) * (1.0f / span);
  }
  return m;
}

// Rodrigues in double: r0 turned by the rotation vector th.
static D3 ref_rotate(D3 th, D3 r0) {
  const double a = len(th);
  if (a == 0.0) return r0;
  const D3 k = (1.0 / a) * th;
  return std::cos(a) * r0 + std::sin(a) * cross3(k, r0) + (dot3(k, r0) * (1.0 - std::cos(a))) * k;
}

// The central difference (f(t + e) - f(t - e)) / 2e of a body point's position or velocity.
template <class F>
static Vec3 central_difference(F f, double t, double e) {
  return (f(t + e) - f(t - e)) * static_cast<float>(1.0 / (2.0 * e));
}

// a and b component by component within tol.
static void expect_near3(const Vec3& a, const Vec3& b, double tol, const std::string& what) {
  EXPECT_NEAR(a.x, b.x, tol) << what;
  EXPECT_NEAR(a.y, b.y, tol) << what;
  EXPECT_NEAR(a.z, b.z, tol) << what;
}

// The path passes through each key's pose at its time and rests before the first and
// after the last; a rigid motion (distances kept).
TEST(BodyMotion, KeyframesPassThroughTheirPoses) {
  for (bool linear : {false, true}) {
    const BodyMotion m = keyed_motion(linear, false);
    const Vec3 x0 = m.center + Vec3{0.05f, -0.02f, 0.01f};
    for (int k = 0; k < m.n_keys; ++k) {
      const BodyKey& key = m.keys[k];
      const D3 want = d3(m.center) + d3(key.d) + ref_rotate(d3(key.theta), d3(x0 - m.center));
      const Vec3 x = body_point(m, x0, key.time).x;
      EXPECT_NEAR(x.x, want.x, 2e-6) << k;
      EXPECT_NEAR(x.y, want.y, 2e-6) << k;
      EXPECT_NEAR(x.z, want.z, 2e-6) << k;
    }
    const BodyPoint before = body_point(m, x0, 0.1), after = body_point(m, x0, 3.0);  // rest
    EXPECT_EQ(before.x.x, x0.x);
    EXPECT_EQ(norm(before.v), 0.0f);
    EXPECT_EQ(norm(after.v), 0.0f);
    EXPECT_NEAR(norm(after.x - body_point(m, x0, 1.4).x), 0.0f, 1e-7);
    const Vec3 x1 = m.center + Vec3{-0.03f, 0.04f, 0.0f};
    EXPECT_NEAR(norm(body_point(m, x0, 0.8).x - body_point(m, x1, 0.8).x), norm(x0 - x1), 1e-6);
  }
}

// v = dx/dt along the path (the turn's angular velocity through SO(3)'s left Jacobian, its
// axis changing), the smooth path at rest at its ends and continuous at the keys, the
// linear one at constant speed in a segment.
TEST(BodyMotion, KeyframedVelocityIsThePositionsDerivative) {
  for (bool linear : {false, true}) {
    const BodyMotion m = keyed_motion(linear, false);
    const Vec3 x0 = m.center + Vec3{0.05f, -0.02f, 0.01f};
    for (double t : {0.3, 0.45, 0.7, 0.9, 1.2, 1.35}) {
      const Vec3 v = body_point(m, x0, t).v;
      const Vec3 dx = central_difference([&](double s) { return body_point(m, x0, s).x; }, t, 1e-3);
      expect_near3(v, dx, 2e-3 * (1.0f + norm(v)),
                   std::to_string(t) + " linear " + std::to_string(linear));
      EXPECT_GT(norm(v), 0.01f) << t;
    }
  }
  const BodyMotion smooth = keyed_motion(false, false);
  const Vec3 x0 = smooth.center + Vec3{0.05f, -0.02f, 0.01f};
  EXPECT_LT(norm(body_point(smooth, x0, 0.2 + 1e-6).v), 1e-3f);
  EXPECT_LT(norm(body_point(smooth, x0, 1.4 - 1e-6).v), 1e-3f);
  EXPECT_LT(norm(body_point(smooth, x0, 0.5 - 1e-7).v - body_point(smooth, x0, 0.5 + 1e-7).v),
            1e-4f);
  BodyMotion straight = keyed_motion(true, false);
  straight.center = x0;  // a point on the centre only translates
  const Vec3 v = body_point(straight, x0, 0.6).v;
  EXPECT_NEAR(norm(v - body_point(straight, x0, 0.95).v), 0.0f, 1e-6);
  EXPECT_NEAR(norm(v - (straight.keys[2].d - straight.keys[1].d) * 2.0f), 0.0f, 1e-6);
}

// The acceleration (Adami's walls) against the central difference of the velocity, for a
// turn about a fixed axis and one whose axis turns (the angular acceleration's dJ/dt term).
TEST(BodyMotion, KeyframedAccelerationIsTheVelocitysDerivative) {
  for (bool fixed_axis : {true, false}) {
    const BodyMotion m = keyed_motion(false, fixed_axis);
    const Vec3 x0 = m.center + Vec3{0.05f, -0.02f, 0.01f};
    for (double t : {0.3, 0.7, 0.9, 1.2}) {
      const Vec3 a = body_acceleration(m, x0, t);
      const Vec3 dv = central_difference([&](double s) { return body_point(m, x0, s).v; }, t, 1e-3);
      expect_near3(a, dv, 5e-3 * (1.0f + norm(a)),
                   std::to_string(t) + " fixed axis " + std::to_string(fixed_axis));
      EXPECT_GT(norm(a), 0.05f) << t;
    }
    EXPECT_EQ(norm(body_acceleration(m, x0, 0.1)), 0.0f);
    EXPECT_EQ(norm(body_acceleration(m, x0, 2.0)), 0.0f);
  }
}

// Walls that move (half the patch, with every part of a motion) against the reference:
// their velocity in the fluid's continuity, viscosity and stick, the walls' continuity from
// their own velocity, their next pose, and the boundary grid sorted again every step.
TEST(StepReference, MovingWallsMatchTheReference) {
  const InitialState init = with_moving_walls(initial_state(full_scene(21)), 0.02f);
  compare_with_reference(init, 3);
}

TEST(StepReference, MovingWallsSymplecticDensityMatchTheReference) {
  Scene sc = full_scene(22);
  sc.p.symplectic_density = 1;
  compare_with_reference(with_moving_walls(initial_state(sc), 0.02f), 3);
}

TEST(StepReference, MovingWallsVerletMatchTheReference) {
  compare_with_reference(with_moving_walls(initial_state(verlet_scene(23, 2)), 0.02f), 4);
}

// A body that does not move takes the moving path (the boundary sorted again every step,
// near flags rebuilt) and must give the static walls' run bit for bit.
TEST(StepReference, StillBodyIsBitwiseTheStaticWalls) {
  const InitialState fixed = initial_state(full_scene(24));
  const InitialState still = with_moving_walls(fixed, -1.0f, true);
  std::unique_ptr<Backend> a = make_cpu_backend(fixed, 2), b = make_cpu_backend(still, 2);
  const int n_steps = std::getenv("DBG_STEPS") ? std::atoi(std::getenv("DBG_STEPS")) : 5;
  a->advance(1e30, n_steps);
  b->advance(1e30, n_steps);
  const Snapshot sa = a->snapshot(), sb = b->snapshot();
  ASSERT_EQ(sa.pos.size(), sb.pos.size());
  for (size_t i = 0; i < sa.pos.size(); ++i) {
    ASSERT_EQ(sa.pos[i].x, sb.pos[i].x) << i;
    ASSERT_EQ(sa.pos[i].y, sb.pos[i].y) << i;
    ASSERT_EQ(sa.pos[i].z, sb.pos[i].z) << i;
    ASSERT_EQ(sa.velrho[i].x, sb.velrho[i].x) << i;
    ASSERT_EQ(sa.velrho[i].w, sb.velrho[i].w) << i;
  }
  EXPECT_EQ(a->state().dt, b->state().dt);
}

// A floating body of mass 2 kg and inertia diag(I) about its centre at (0.1, 0.2, 0.3).
static BodyMotion floating_body(double ixx, double iyy, double izz) {
  BodyMotion m;
  m.center = Vec3{0.1f, 0.2f, 0.3f};
  m.floating = 1;
  m.mass = 2.0;
  m.inertia[0] = ixx;
  m.inertia[1] = iyy;
  m.inertia[2] = izz;
  return m;
}

// Gravity alone: symplectic Euler's v_n = g n dt and d_n = g dt^2 n (n + 1) / 2; a point of
// the body moves with its centre (no turn).
TEST(BodyMotion, FloatingFreeFlightIsSymplecticEuler) {
  BodyMotion m = floating_body(1.0, 1.0, 1.0);
  const Vec3 g{0.0f, 0.0f, -9.81f};
  const double dt = 1e-3;
  const int n = 500;
  for (int k = 0; k < n; ++k) advance_floating(&m, BodyLoad{}, g, dt);
  const double gz = g.z;  // (the float's value)
  EXPECT_NEAR(m.v[2], gz * n * dt, 1e-12);
  EXPECT_NEAR(m.d[2], gz * dt * dt * n * (n + 1) / 2.0, 1e-12);
  EXPECT_NEAR(m.d[0], 0.0, 1e-12);
  EXPECT_NEAR(m.a.z, -9.81f, 1e-5);
  const Vec3 x0 = m.center + Vec3{0.05f, 0.0f, 0.0f};
  const BodyPoint b = body_point(m, x0, 0.0);
  expect_near3(b.x, x0 + Vec3{0.0f, 0.0f, float(m.d[2])}, 1e-6, "free flight x");
  expect_near3(b.v, vec3_of(m.v), 1e-7, "free flight v");
  // A force F: a = F / M + g.
  BodyLoad load;
  load.f[2] = 2.0 * 9.81;  // its weight, up
  advance_floating(&m, load, g, dt);
  EXPECT_NEAR(m.a.z, 0.0f, 1e-5);
}

// A spin about a principal axis stays steady; the points turn about the centre at |w| t.
TEST(BodyMotion, FloatingSpinAboutAPrincipalAxisIsSteady) {
  BodyMotion m = floating_body(1.0, 2.0, 3.0);
  m.w[2] = 2.0;
  const double dt = 1e-3;
  const int n = 1000;
  for (int k = 0; k < n; ++k) advance_floating(&m, BodyLoad{}, Vec3{0.0f, 0.0f, 0.0f}, dt);
  expect_near3(vec3_of(m.w), Vec3{0.0f, 0.0f, 2.0f}, 1e-12, "w");
  const Vec3 r0{0.05f, 0.0f, 0.0f};
  const double angle = 2.0 * n * dt;
  const BodyPoint b = body_point(m, m.center + r0, 0.0);
  const Vec3 r{float(0.05 * std::cos(angle)), float(0.05 * std::sin(angle)), 0.0f};
  expect_near3(b.x, m.center + r, 1e-6, "turned point");
  expect_near3(b.v, cross(vec3_of(m.w), r), 1e-6, "its velocity");
  // A held rotation: the same body with rotates = 0 keeps every point's offset.
  BodyMotion held = floating_body(1.0, 2.0, 3.0);
  held.rotates = 0;
  BodyLoad torque;
  torque.t[2] = 5.0;
  for (int k = 0; k < 10; ++k) advance_floating(&held, torque, Vec3{0.0f, 0.0f, 0.0f}, dt);
  EXPECT_EQ(norm(vec3_of(held.w)), 0.0f);
  EXPECT_EQ(held.q[0], 1.0f);
}

// Torque-free tumbling near the major axis of an asymmetric body: the angular momentum
// R I0 R^T w and the kinetic energy w . L / 2 are kept (first-order Euler: to 1% over
// 2 s), while w itself precesses.
TEST(BodyMotion, FloatingTumblingKeepsAngularMomentumAndEnergy) {
  BodyMotion m = floating_body(1.0, 2.0, 3.0);
  m.w[0] = 0.3;
  m.w[1] = 0.2;
  m.w[2] = 2.0;
  auto momentum = [](const BodyMotion& b, double* energy) {
    // L = R I0 R^T w, from the turned unit axes (R's columns).
    Vec3 col[3];
    for (int a = 0; a < 3; ++a)
      col[a] =
          quat_rotate(b.q, Vec3{a == 0 ? 1.0f : 0.0f, a == 1 ? 1.0f : 0.0f, a == 2 ? 1.0f : 0.0f});
    const double I0[3] = {b.inertia[0], b.inertia[1], b.inertia[2]};
    Vec3 L{0.0f, 0.0f, 0.0f};
    const Vec3 w = vec3_of(b.w);
    for (int a = 0; a < 3; ++a) L += col[a] * float(I0[a] * dot(col[a], w));
    *energy = 0.5 * dot(w, L);
    return L;
  };
  double e0, e1;
  const Vec3 L0 = momentum(m, &e0);
  const Vec3 w0 = vec3_of(m.w);
  for (int k = 0; k < 2000; ++k) advance_floating(&m, BodyLoad{}, Vec3{0.0f, 0.0f, 0.0f}, 1e-3);
  const Vec3 L1 = momentum(m, &e1);
  expect_near3(L1, L0, 0.01 * norm(L0), "angular momentum");
  EXPECT_NEAR(e1, e0, 0.01 * e0);
  EXPECT_GT(norm(vec3_of(m.w) - w0), 0.05f);  // (it did tumble)
  EXPECT_NEAR(m.q[0] * m.q[0] + m.q[1] * m.q[1] + m.q[2] * m.q[2] + m.q[3] * m.q[3], 1.0f, 1e-6);
}

// A constant torque about a principal axis: w = T t / I; the load's torque about the
// centre from a force at an offset: r x f.
TEST(BodyMotion, FloatingTorqueSpinsItUp) {
  BodyMotion m = floating_body(1.0, 2.0, 4.0);
  BodyLoad load;
  add_body_load(&load, m.center + Vec3{0.5f, 0.0f, 0.0f}, m.center, Vec3{0.0f, 2.0f, 0.0f});
  EXPECT_NEAR(load.t[2], 1.0, 1e-7);
  EXPECT_NEAR(load.f[1], 2.0, 1e-7);
  for (int k = 0; k < 100; ++k) {
    BodyLoad pure;  // the torque alone (no force)
    pure.t[2] = load.t[2];
    advance_floating(&m, pure, Vec3{0.0f, 0.0f, 0.0f}, 1e-3);
  }
  EXPECT_NEAR(m.w[2], 1.0 * 0.1 / 4.0, 1e-8);  // (the load's lever arm in float)
  EXPECT_NEAR(m.alpha.z, 0.25f, 1e-6);
  EXPECT_EQ(norm(vec3_of(m.v)), 0.0f);
}

// A body tumbled into a general pose: the inverse inertia in the world frame inverts
// R I0 R^T, and a stuck pull's impulse J at an offset r changes its velocity by J / M, its
// angular velocity by I^-1 (r x J), and the pose they move it to over the step.
TEST(BodyMotion, StuckImpulseMovesAndTurnsTheBody) {
  BodyMotion m = floating_body(1.0, 2.0, 4.0);
  m.w[0] = 0.7;
  m.w[1] = -0.4;
  m.w[2] = 1.1;
  for (int k = 0; k < 300; ++k) advance_floating(&m, BodyLoad{}, Vec3{0.0f, 0.0f, 0.0f}, 1e-2);
  double I[3][3];
  world_inertia(m, I);
  const float* s = m.inv_inertia;
  const double inv[3][3] = {{s[0], s[3], s[4]}, {s[3], s[1], s[5]}, {s[4], s[5], s[2]}};
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(I[r][0] * inv[0][c] + I[r][1] * inv[1][c] + I[r][2] * inv[2][c],
                  r == c ? 1.0 : 0.0, 1e-6);
  EXPECT_GT(std::fabs(I[0][1]) + std::fabs(I[0][2]) + std::fabs(I[1][2]), 0.1);  // (turned)
  for (int a = 0; a < 3; ++a)
    EXPECT_FLOAT_EQ((&m.pull_center.x)[a], (&m.center.x)[a] + float(m.d[a]));

  const BodyMotion before = m;
  const Vec3 r{0.3f, -0.1f, 0.2f}, J{0.5f, 1.0f, -0.25f};
  BodyLoad pull;
  add_body_load(&pull, m.pull_center + r, m.pull_center, J);
  const double dt = 1e-3;
  apply_stuck_impulse(&m, pull, dt);
  for (int a = 0; a < 3; ++a) {
    const double j = (&J.x)[a];
    EXPECT_NEAR(m.v[a] - before.v[a], j / 2.0, 1e-12);
    EXPECT_NEAR(m.d[a] - before.d[a], j / 2.0 * dt, 1e-14);
    EXPECT_NEAR((&m.a.x)[a] - (&before.a.x)[a], j / 2.0 / dt, 1e-2);
  }
  // I dw = r x J.
  const double dw[3] = {m.w[0] - before.w[0], m.w[1] - before.w[1], m.w[2] - before.w[2]};
  const Vec3 h = cross(r, J);
  for (int a = 0; a < 3; ++a)
    EXPECT_NEAR(I[a][0] * dw[0] + I[a][1] * dw[1] + I[a][2] * dw[2], (&h.x)[a], 1e-5);
  // The pose turned by dw dt on top of the step's turn: q = exp(dw dt / 2) q_before.
  float q[4] = {before.q[0], before.q[1], before.q[2], before.q[3]};
  turn_quaternion(q, dw, dt);
  for (int a = 0; a < 4; ++a) EXPECT_FLOAT_EQ(m.q[a], q[a]);
  EXPECT_GT(std::fabs(m.q[0] - before.q[0]) + std::fabs(m.q[3] - before.q[3]), 1e-6f);

  // A body that does not rotate takes the momentum and not the moment.
  BodyMotion held = floating_body(1.0, 2.0, 4.0);
  held.rotates = 0;
  advance_floating(&held, BodyLoad{}, Vec3{0.0f, 0.0f, 0.0f}, dt);
  EXPECT_EQ(held.inv_inertia[0], 0.0f);
  apply_stuck_impulse(&held, pull, dt);
  EXPECT_NEAR(held.v[1], 0.5, 1e-12);
  EXPECT_EQ(held.w[0] + held.w[1] + held.w[2], 0.0);
  EXPECT_EQ(held.q[0], 1.0f);
}

// A fluid particle stuck to a floating body's particle: it takes C / (1 + m w) of the
// connection's correction C, the body the opposite momentum (stuck_momenta), and after both
// (apply_stuck_impulse) their relative velocity along the connection changed by exactly C,
// as with a wall that does not move, which takes none.
TEST(Stick, FloatingBodyTakesItsShareOfAStuckConnection) {
  SphParams p = water(0.01f);
  p.mass = 0.4f;  // a heavy particle against the body's 2 kg: a share well below 1
  p.materials[0].correction = 0.4f;
  p.stick = 1;
  BodyMotion body = floating_body(1.0, 2.0, 4.0);
  body.w[0] = 0.5;
  body.w[2] = 1.5;
  for (int k = 0; k < 100; ++k) advance_floating(&body, BodyLoad{}, Vec3{0.0f, 0.0f, 0.0f}, 1e-2);
  body.stuck = 1.0f;
  BodyMotion bodies[1] = {body};
  const float dt = 1e-3f;
  // Sorted index 0: the body's particle (id 1), 1: a static wall's (id 2), 2: the fluid (id 0).
  const Vec3 r{0.2f, -0.15f, 0.1f};
  const Vec3 x_k = body.pull_center + r;
  Vec4 pos[3] = {make_vec4(x_k, body_tag(1)), make_vec4(x_k, body_tag(0)),
                 make_vec4(x_k + Vec3{0.012f, 0.004f, -0.003f}, 0.0f)};
  Vec4 vstar[3] = {make_vec4(Vec3{0.1f, 0.0f, -0.05f}, 1000.0f), Vec4{0.0f, 0.0f, 0.0f, 1000.0f},
                   make_vec4(Vec3{0.3f, 0.2f, 0.1f}, 1000.0f)};
  uint32_t ids[3] = {1, 2, 0};
  int32_t index_of_id[3] = {2, 0, 1};
  uint32_t partner[kMaxBoundaryConnections] = {1, 2};
  float rest[kMaxBoundaryConnections] = {0.005f, 0.005f};
  uint8_t count[1] = {2};
  uint16_t best[1] = {2};
  StepViews s{};
  s.n_total = 3;
  s.n_boundary = 2;
  s.n_active = 3;
  s.pos = pos;
  s.vstar = vstar;
  s.id = ids;
  s.index_of_id = index_of_id;
  s.bodies = bodies;
  s.bconn = BoundaryConnectionView{partner, rest, count, best};

  const Vec3 pred_i = xyz(pos[2]) + dt * xyz(vstar[2]);
  const Vec3 pred_k = x_k + dt * xyz(vstar[0]);
  const Vec3 C = connection_correction(pred_i - pred_k, rest[0], 0.4f, 1.0f / dt);
  ASSERT_GT(norm(C), 1.0f);
  EXPECT_EQ(norm(stuck_pull(p, s, 1, 1, pred_i, 0.4f, dt) -
                 connection_correction(pred_i - xyz(pos[1]), rest[1], 0.4f, 1.0f / dt)),
            0.0f);  // the static wall: all of it
  const Vec3 dv = stuck_pull(p, s, 0, 0, pred_i, 0.4f, dt);
  // w = 1/M + (r' x n) . I^-1 (r' x n), in double from the world inertia.
  const Vec3 n = (pred_i - pred_k) * (1.0f / norm(pred_i - pred_k));
  const Vec3 u = cross(pred_k - body.pull_center, n);
  double I[3][3];
  world_inertia(body, I);
  const double ud[3] = {u.x, u.y, u.z};
  // Solve I y = u (Cramer), then w = 1/M + u . y.
  auto det3 = [](const double a[3][3]) {
    return a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) -
           a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
           a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
  };
  double w = 1.0 / body.mass;
  for (int c = 0; c < 3; ++c) {
    double M[3][3];
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) M[a][b] = b == c ? ud[a] : I[a][b];
    w += ud[c] * det3(M) / det3(I);
  }
  const double share = 1.0 / (1.0 + double(p.mass) * w);
  EXPECT_LT(share, 0.9);
  for (int a = 0; a < 3; ++a) EXPECT_NEAR((&dv.x)[a], (&C.x)[a] * share, 2e-5 * norm(C));

  // The body's momentum and moment from it, at the step's end; then the relative velocity.
  int visits = 0;
  BodyLoad pull;
  stuck_momenta(2, p, s, dt, [&](int b, const Vec3& j, const Vec3& hm) {
    EXPECT_EQ(b, 1);
    ++visits;
    for (int a = 0; a < 3; ++a) {
      EXPECT_FLOAT_EQ((&j.x)[a], -p.mass * (&dv.x)[a]);
      pull.f[a] += (&j.x)[a];
      pull.t[a] += (&hm.x)[a];
    }
  });
  EXPECT_EQ(visits, 1);  // (the static wall's connection is not the body's)
  // The count of the body's connections that pull: this one; slack, none.
  int pulls = 0;
  count_floating_pulls(2, p, s, dt, [&](int b) { pulls += b == 1; });
  EXPECT_EQ(pulls, 1);
  const float taut = rest[0];
  rest[0] = 0.05f;  // longer than the predicted distance: slack, C = 0
  count_floating_pulls(2, p, s, dt, [&](int) { ++pulls; });
  EXPECT_EQ(pulls, 1);
  EXPECT_EQ(norm(stuck_pull(p, s, 0, 0, pred_i, 0.4f, dt)), 0.0f);
  rest[0] = taut;
  BodyMotion moved = body;
  apply_stuck_impulse(&moved, pull, dt);
  const Vec3 rk = pred_k - body.pull_center;
  const Vec3 dv_k =
      vec3_of(moved.v) - vec3_of(body.v) + cross(vec3_of(moved.w) - vec3_of(body.w), rk);
  EXPECT_NEAR(dot(dv - dv_k, n), dot(C, n), 2e-4f * norm(C));
  EXPECT_GT(norm(dv_k), 0.05f * norm(C));
}
