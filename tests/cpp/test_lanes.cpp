// The CPU's 8-lane pair loop (cpu/fluid_lanes.h) against the one-particle pair terms: the
// same template, instantiated for 8 lanes, must give every lane the float code's bits.
#include <gtest/gtest.h>

#include <cstring>
#include <random>

#include "cpu/fluid_lanes.h"

using namespace vesph;

#if defined(VESPH_CPU_LANES)
namespace {

uint32_t bits(float x) {
  uint32_t u;
  std::memcpy(&u, &x, 4);
  return u;
}

float lane(const F8& v, int l) {
  alignas(32) float a[8];
  _mm256_store_ps(a, v.m());
  return a[l];
}

F8 load8(const float* a) { return F8(_mm256_loadu_ps(a)); }

}  // namespace

TEST(Lanes, PairTermsEqualTheFloatCodeBitForBit) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f), rho(990.0f, 1010.0f);
  for (int variant = 0; variant < 4; ++variant) {
    SphParams p{};
    p.dp = 0.01f;
    p.h = 0.015f;
    p.mass = 1e-3f;
    p.c0 = 20.0f;
    p.alpha = variant & 1 ? 0.01f : 0.0f;
    p.delta = variant & 2 ? 0.1f : 0.0f;
    p.symplectic_density = variant == 3;
    const WendlandC2 k = WendlandC2::make(p.h);
    ForceAccumulator want[8];
    for (auto& f : want) f = ForceAccumulator{0.0f, Vec3{0.0f, 0.0f, 0.0f}, MuMax{}};
    ForceAccumulatorT<F8> got{0.0f, Vec3T<F8>{0.0f, 0.0f, 0.0f}, MuMaxT<F8>{}};
    float rho_i[8], por_i[8];
    for (int l = 0; l < 8; ++l) {
      rho_i[l] = rho(rng);
      por_i[l] = u(rng) * 1e-3f;
    }
    for (int pair = 0; pair < 40; ++pair) {
      float xs[3][8], vs[3][8], r2s[8], rho_j[8], por_j[8];
      for (int l = 0; l < 8; ++l) {
        const Vec3 x{0.02f * u(rng), 0.02f * u(rng), 0.02f * u(rng)};
        xs[0][l] = x.x, xs[1][l] = x.y, xs[2][l] = x.z;
        for (int d = 0; d < 3; ++d) vs[d][l] = u(rng);
        r2s[l] = pair_r2(x);
        rho_j[l] = rho(rng);
        por_j[l] = u(rng) * 1e-3f;
        add_pair_terms(p, k, x, r2s[l], Vec3{vs[0][l], vs[1][l], vs[2][l]}, rho_i[l], rho_j[l],
                       por_i[l], por_j[l], true, &want[l]);
      }
      const Vec3T<F8> x8{load8(xs[0]), load8(xs[1]), load8(xs[2])};
      add_pair_terms(p, k, x8, pair_r2(x8), Vec3T<F8>{load8(vs[0]), load8(vs[1]), load8(vs[2])},
                     load8(rho_i), load8(rho_j), load8(por_i), load8(por_j), true, &got);
      for (int l = 0; l < 8; ++l) ASSERT_EQ(bits(lane(pair_r2(x8), l)), bits(r2s[l]));
    }
    for (int l = 0; l < 8; ++l) {
      EXPECT_EQ(bits(lane(got.drho_dt, l)), bits(want[l].drho_dt)) << "variant " << variant;
      EXPECT_EQ(bits(lane(got.acc.x, l)), bits(want[l].acc.x)) << "variant " << variant;
      EXPECT_EQ(bits(lane(got.acc.y, l)), bits(want[l].acc.y)) << "variant " << variant;
      EXPECT_EQ(bits(lane(got.acc.z, l)), bits(want[l].acc.z)) << "variant " << variant;
      EXPECT_EQ(bits(lane(got.mu.num, l)), bits(want[l].mu.num)) << "variant " << variant;
      EXPECT_EQ(bits(lane(got.mu.den, l)), bits(want[l].mu.den)) << "variant " << variant;
    }
  }
}

TEST(Lanes, XsphTermsEqualTheFloatCodeBitForBit) {
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f), vol(0.9e-6f, 1.1e-6f);
  for (bool symplectic : {false, true}) {
    SphParams p{};
    p.h = 0.015f;
    p.mass = 1e-3f;
    p.symplectic_density = symplectic;
    const WendlandC2 k = WendlandC2::make(p.h);
    Vec3 want[8];
    float want_drho[8] = {};
    for (auto& w : want) w = Vec3{0.0f, 0.0f, 0.0f};
    Vec3T<F8> got{0.0f, 0.0f, 0.0f};
    F8 got_drho = 0.0f;
    for (int pair = 0; pair < 40; ++pair) {
      float xs[3][8], vs[3][8], vols[8];
      for (int l = 0; l < 8; ++l) {
        for (int d = 0; d < 3; ++d) xs[d][l] = 0.02f * u(rng), vs[d][l] = u(rng);
        vols[l] = vol(rng);
        const Vec3 x{xs[0][l], xs[1][l], xs[2][l]};
        add_xsph_terms(p, k, x, pair_r2(x), Vec3{vs[0][l], vs[1][l], vs[2][l]}, vols[l], true,
                       &want[l], &want_drho[l]);
      }
      const Vec3T<F8> x8{load8(xs[0]), load8(xs[1]), load8(xs[2])};
      add_xsph_terms(p, k, x8, pair_r2(x8), Vec3T<F8>{load8(vs[0]), load8(vs[1]), load8(vs[2])},
                     load8(vols), true, &got, &got_drho);
    }
    for (int l = 0; l < 8; ++l) {
      EXPECT_EQ(bits(lane(got.x, l)), bits(want[l].x));
      EXPECT_EQ(bits(lane(got.y, l)), bits(want[l].y));
      EXPECT_EQ(bits(lane(got.z, l)), bits(want[l].z));
      EXPECT_EQ(bits(lane(got_drho, l)), bits(want_drho[l]));
    }
  }
}
#endif
