// The CPU's 8-lane pair loop (cpu/fluid_lanes.h) against the one-particle pair terms: the
// same template, instantiated for 8 lanes, must give every lane the float code's bits; and
// the lane operations under it (core/simd8.h) against their scalar meaning. Built twice: as
// this machine compiles the core, and for AVX2 only (vesph_cpp_tests_avx2), so both halves
// of simd8.h are tested on an AVX-512 machine.
#include <gtest/gtest.h>

#include <cstring>
#include <random>
#include <vector>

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

void store8(__m256i v, uint32_t* out) { _mm256_storeu_si256(reinterpret_cast<__m256i*>(out), v); }

}  // namespace

#if defined(VESPH_TEST_AVX2)
TEST(Simd8, TheAvx2BuildTakesTheAvx2Half) {
#if defined(VESPH_SIMD8_AVX512)
  FAIL() << "built with AVX-512: this executable must test the AVX2 half of simd8.h";
#endif
}
#endif

TEST(Simd8, MasksConvertToBitsAndBack) {
  for (uint32_t b = 0; b < 256; ++b) {
    ASSERT_EQ(bits(mask_from_bits(b)), b);
    ASSERT_EQ(bits(mask_from_bits(b) & mask_from_bits(0xA5u)), b & 0xA5u);
  }
  const float a[8] = {0, 1, 2, 3, 4, 5, 6, 7}, t[8] = {3.5f, 0, 9, 3, -1, 5, 6.5f, 7};
  const __m256 va = _mm256_loadu_ps(a), vt = _mm256_loadu_ps(t);
  uint32_t lt = 0, gt = 0;
  for (int l = 0; l < 8; ++l) {
    lt |= uint32_t(a[l] < t[l]) << l;
    gt |= uint32_t(a[l] > t[l]) << l;
  }
  EXPECT_EQ(bits(lanes_lt(va, vt)), lt);
  EXPECT_EQ(bits(lanes_gt(va, vt)), gt);
  EXPECT_EQ(bits(lanes_lt(_mm256_set1_epi32(4), lane_iota())), 0xE0u);  // 4 < l: lanes 5-7
  alignas(32) float got[8];
  _mm256_store_ps(got, blend(mask_from_bits(0x0Fu), va, vt));
  for (int l = 0; l < 8; ++l) EXPECT_EQ(got[l], l < 4 ? a[l] : t[l]);
}

TEST(Simd8, CompressKeepsTheSetLanesInOrder) {
  const __m256i v = _mm256_add_epi32(_mm256_mullo_epi32(lane_iota(), _mm256_set1_epi32(10)),
                                     _mm256_set1_epi32(3));
  for (uint32_t b = 0; b < 256; ++b) {
    uint32_t got[8];
    store8(compress(b, v), got);
    uint32_t k = 0;
    for (uint32_t l = 0; l < 8; ++l)
      if ((b >> l) & 1u) ASSERT_EQ(got[k++], 10 * l + 3) << "set " << b;
  }
}

TEST(Simd8, StoreFirstWritesOnlyItsLanes) {
  for (uint32_t k = 0; k <= 8; ++k) {
    uint32_t out[9];
    for (auto& o : out) o = 0xFFFFFFFFu;
    store_first(out, k, lane_iota());
    for (uint32_t l = 0; l < 9; ++l) EXPECT_EQ(out[l], l < k ? l : 0xFFFFFFFFu) << "k " << k;
  }
}

TEST(Simd8, LoadsAndGathersReadOnlyTheLiveLanes) {
  // The live lanes at the very end of a page-sized array: a lane read past it would fault
  // no less than give a wrong value; the dead lanes come back 0.
  std::vector<float> xs(1024);
  for (size_t c = 0; c < xs.size(); ++c) xs[c] = float(c);
  alignas(32) float got[8];
  _mm256_store_ps(got, load_live(mask_from_bits(0x07u), xs.data() + 1021));
  for (int l = 0; l < 8; ++l) EXPECT_EQ(got[l], l < 3 ? float(1021 + l) : 0.0f);
  std::vector<uint32_t> table(64);
  for (uint32_t c = 0; c < 64; ++c) table[c] = 1000 + c;
  // Dead lanes' indices far outside the table: not read.
  const __m256i idx = _mm256_setr_epi32(5, 1 << 28, 63, 0, 1 << 28, 7, -(1 << 28), 2);
  uint32_t g[8];
  store8(gather_live(mask_from_bits(0xADu), table.data(), idx), g);  // lanes 0, 2, 3, 5, 7
  const uint32_t want[8] = {1005, 0, 1063, 1000, 0, 1007, 0, 1002};
  for (int l = 0; l < 8; ++l) EXPECT_EQ(g[l], want[l]) << "lane " << l;
  __m256i n = _mm256_setzero_si256();
  n = count_lanes(n, mask_from_bits(0x81u));
  n = count_lanes(n, mask_from_bits(0x01u));
  store8(n, g);
  for (int l = 0; l < 8; ++l) EXPECT_EQ(g[l], l == 0 ? 2u : (l == 7 ? 1u : 0u));
}

// LaneRows: lane l walks its own row (stride apart from the first lane on's), entry c live
// while c < its count; lanes off are never live.
TEST(Lanes, EachLaneWalksItsOwnRow) {
  const uint32_t stride = 12, on = 0xB6u;  // lanes 1, 2, 4, 5, 7
  const uint32_t n[8] = {9, 3, 0, 7, 11, 1, 5, 12};
  std::vector<uint32_t> rows(8 * stride);
  for (uint32_t c = 0; c < rows.size(); ++c) rows[c] = 100000 + c;
  const LaneRows lr(40, on, n, BlockRows{rows.data() + 1 * stride, stride});
  uint32_t self[8];
  store8(lr.self, self);
  for (uint32_t l = 0; l < 8; ++l) EXPECT_EQ(self[l], (on >> l) & 1u ? 40 + l : 41u) << l;
  EXPECT_EQ(lr.longest, 12u);
  for (uint32_t c = 0; c < 13; ++c) {
    uint32_t want_live = 0;
    for (uint32_t l = 0; l < 8; ++l) want_live |= uint32_t(((on >> l) & 1u) && c < n[l]) << l;
    const Mask8 live = lr.live(c);
    ASSERT_EQ(bits(live), want_live) << "entry " << c;
    uint32_t got[8];
    store8(lr.at(c, live), got);
    for (uint32_t l = 0; l < 8; ++l)
      EXPECT_EQ(got[l], (want_live >> l) & 1u ? rows[l * stride + c] : 0u) << l << " " << c;
  }
}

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
