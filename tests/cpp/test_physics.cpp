// Unit tests of the shared physics headers against analytic values.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "vesph/physics/connections_takahashi2016.h"
#include "vesph/physics/eos_tait.h"
#include "vesph/physics/kernel_wendland.h"
#include "vesph/physics/time_step.h"
#include "vesph/physics/wcsph_pair.h"
#include "vesph/physics/xsph.h"
#include "water_params.h"

using namespace vesph;

// The integral of W over space is 1: a fine lattice sum times the cell volume.
TEST(Wendland, NormalisedOnFineLattice) {
  const float h = 1.0f;
  const WendlandC2 k = WendlandC2::make(h);
  const double s = 0.05;
  double sum = 0.0;
  const int n = static_cast<int>(2.0 * h / s) + 1;
  for (int i = -n; i <= n; ++i)
    for (int j = -n; j <= n; ++j)
      for (int l = -n; l <= n; ++l) {
        const double r = s * std::sqrt(double(i * i + j * j + l * l));
        if (r < 2.0 * h) sum += k.w(static_cast<float>(r));
      }
  EXPECT_NEAR(sum * s * s * s, 1.0, 2e-3);
}

TEST(Wendland, VanishesAtSupportAndPeaksAtZero) {
  const WendlandC2 k = WendlandC2::make(0.015f);
  EXPECT_NEAR(k.w(0.03f), 0.0f, 1e-6f);
  EXPECT_NEAR(k.grad_factor(0.03f), 0.0f, 1e-6f);
  EXPECT_FLOAT_EQ(k.w(0.0f), k.a_d);
  EXPECT_GT(k.w(0.001f), k.w(0.01f));
}

// grad_i W_ij = x_ij F(r) equals the central finite difference of W(|x|).
TEST(Wendland, GradientMatchesFiniteDifference) {
  const float h = 0.02f;
  const WendlandC2 k = WendlandC2::make(h);
  for (float r : {0.1f * h, 0.5f * h, 1.0f * h, 1.5f * h, 1.9f * h}) {
    const double eps = 1e-4 * h;
    auto w = [&](double x) {
      const double q = x / h, t = 1.0 - 0.5 * q;
      return k.a_d * t * t * t * t * (2.0 * q + 1.0);
    };
    const double dwdr = (w(r + eps) - w(r - eps)) / (2.0 * eps);
    // |grad W| along x_ij (unit) is r F(r).
    EXPECT_NEAR(r * k.grad_factor(r), dwdr, 1e-4 * std::fabs(dwdr) + 1e-6);
  }
}

TEST(Tait, ZeroAtRestDensityAndStiff) {
  const SphParams p = water();
  EXPECT_FLOAT_EQ(tait_pressure(p, p.rho0), 0.0f);
  const float rho = 1.01f * p.rho0;
  EXPECT_NEAR(tait_pressure(p, rho), p.B * (std::pow(1.01, 7.0) - 1.0), 1e-3 * p.B);
  EXPECT_LT(tait_pressure(p, 0.99f * p.rho0), 0.0f);
  EXPECT_FLOAT_EQ(clamp_boundary_density(p, 990.0f), p.rho0);
  EXPECT_FLOAT_EQ(clamp_boundary_density(p, 1010.0f), 1010.0f);
}

// The pressure terms of i on j and j on i are equal and opposite for equal states.
TEST(Momentum, PairTermsAntisymmetric) {
  const SphParams p = water();
  const WendlandC2 k = WendlandC2::make(p.h);
  const Vec3 x_ij{0.004f, -0.006f, 0.01f};
  const float rho_i = 1003.0f, rho_j = 998.0f;
  const float pi = tait_pressure(p, rho_i), pj = tait_pressure(p, rho_j);
  MuMax mu;
  const PairGeometry gij = make_pair(k, x_ij, norm2(x_ij));
  const PairGeometry gji = make_pair(k, -x_ij, norm2(x_ij));
  const Vec3 v_ij{0.1f, 0.0f, -0.2f};
  const float qi = pi / (rho_i * rho_i), qj = pj / (rho_j * rho_j);
  const Vec3 a_ij = momentum_term(p, gij, v_ij, rho_i, qi, rho_j, qj, &mu);
  const Vec3 a_ji = momentum_term(p, gji, -v_ij, rho_j, qj, rho_i, qi, &mu);
  EXPECT_NEAR(a_ij.x + a_ji.x, 0.0f, 1e-4f * std::fabs(a_ij.x));
  EXPECT_NEAR(a_ij.z + a_ji.z, 0.0f, 1e-4f * std::fabs(a_ij.z));
  // Compressed pair (positive pressures): i is pushed away from j, along x_ij.
  EXPECT_GT(dot(a_ij, x_ij), 0.0f);
}

// The CFL's max |mu_ij| kept as a fraction equals the max of the divided values.
TEST(Momentum, MuMaxByCrossMultiplication) {
  const float h = 0.015f;
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> vx(-0.2f, 0.2f), d(2e-6f, 1e-3f);
  for (int trial = 0; trial < 200; ++trial) {
    MuMax m;
    float want = 0.0f;
    for (int j = 0; j < 100; ++j) {
      const float a = vx(rng), b = d(rng);
      m.add(std::fabs(a), b);
      want = std::max(want, std::fabs(h * a / b));
    }
    EXPECT_NEAR(m.value(h), want, 2e-6f * want);
  }
  EXPECT_EQ(MuMax{}.value(h), 0.0f);  // no neighbour: no viscous bound
}

TEST(Continuity, ApproachingPairCompresses) {
  const SphParams p = water();
  const WendlandC2 k = WendlandC2::make(p.h);
  const Vec3 x_ij{0.01f, 0.0f, 0.0f};
  const PairGeometry g = make_pair(k, x_ij, norm2(x_ij));
  EXPECT_GT(continuity_term(p, g, Vec3{-1.0f, 0.0f, 0.0f}), 0.0f);  // approaching
  EXPECT_LT(continuity_term(p, g, Vec3{1.0f, 0.0f, 0.0f}), 0.0f);   // separating
}

TEST(Xsph, UniformFieldUnchangedAndSmoothsTowardNeighbour) {
  const SphParams p = water();
  const WendlandC2 k = WendlandC2::make(p.h);
  const Vec3 v{0.3f, -0.2f, 1.0f};
  const Vec3 term = xsph_term(k, 0.01f, v - v, xsph_volume(p, 1000.0f));
  const Vec3 out = xsph_apply(0.5f, v, term);
  EXPECT_FLOAT_EQ(out.x, v.x);
  EXPECT_FLOAT_EQ(out.z, v.z);
  // A faster particle is slowed toward its slower neighbour.
  const Vec3 fast{1.0f, 0.0f, 0.0f};
  const Vec3 t2 = xsph_term(k, 0.01f, fast - Vec3{0.0f, 0.0f, 0.0f}, xsph_volume(p, 1000.0f));
  EXPECT_LT(xsph_apply(0.5f, fast, t2).x, 1.0f);
  EXPECT_GT(xsph_apply(0.5f, fast, t2).x, 0.0f);
}

// A stretched connection pulls its pair together by c * stretch per step; a compressed
// one does not push.
TEST(Connections, StretchedPullsCompressedDoesNot) {
  const float dt = 1e-4f, c = 0.01f, r0 = 0.01f;
  const Vec3 p_ij{0.012f, 0.0f, 0.0f};
  const Vec3 dv = connection_correction(p_ij, r0, c, 1.0f / dt);
  EXPECT_LT(dv.x, 0.0f);  // toward j
  EXPECT_NEAR(dv.x * dt, -c * 0.002f, 1e-9f);
  EXPECT_FLOAT_EQ(dv.y, 0.0f);
  const Vec3 none = connection_correction(Vec3{0.008f, 0.0f, 0.0f}, r0, c, 1.0f / dt);
  EXPECT_FLOAT_EQ(none.x, 0.0f);
  EXPECT_FLOAT_EQ(fluid_mass_factor(1.0f, 1.0f), 0.5f);
}

// c_eff = 1 - (1 - c)^(dt / dt_ref): equal at dt_ref, two half steps remove as much.
TEST(Connections, ReferenceTimeStep) {
  SphParams p = water();
  p.dt_ref = 1e-4f;
  const float c = 0.01f;
  EXPECT_NEAR(effective_correction(p, c, 1e-4f), c, 1e-6f);
  const float half = effective_correction(p, c, 0.5e-4f);
  EXPECT_NEAR(1.0f - (1.0f - half) * (1.0f - half), c, 1e-6f);
  p.dt_ref = 0.0f;
  EXPECT_FLOAT_EQ(effective_correction(p, c, 0.5e-4f), c);
}

TEST(TimeStep, CflRule) {
  const SphParams p = water();
  const TimeStepRule adaptive{0.0, 0.2};
  EXPECT_NEAR(initial_time_step(p, adaptive), 0.2 * p.h / p.c0, 1e-9);
  EXPECT_NEAR(next_time_step(p, adaptive, 1e-5f), 0.2e-5, 1e-9);
  EXPECT_NEAR(next_time_step(p, adaptive, 1e30f), 0.2 * p.h / p.c0, 1e-9);
  const TimeStepRule fixed{1e-5, 0.2};
  EXPECT_DOUBLE_EQ(next_time_step(p, fixed, 1e-9f), 1e-5);
  const float bound = particle_time_step(p, Vec3{0.0f, 0.0f, 100.0f}, 0.0f);
  EXPECT_NEAR(bound, std::min(std::sqrt(p.h / 100.0f), p.h / p.c0), 1e-7f);
}
