// The CPU's 8-lane pair loop (cpu/fluid_lanes.h) against the one-particle pair terms: the
// same template, instantiated for 8 lanes, must give every lane the float code's bits; and
// the lane operations under it (core/simd8.h) against their scalar meaning. Built twice: as
// this machine compiles the core, and for AVX2 only (vesph_cpp_tests_avx2), so both halves
// of simd8.h are tested on an AVX-512 machine.
#include <gtest/gtest.h>
#include <sys/mman.h>
#include <unistd.h>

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
  // The live lanes at the very end of a readable page, the next page unreadable: a lane
  // read past them faults; the dead lanes come back 0.
  const size_t page = static_cast<size_t>(sysconf(_SC_PAGESIZE));
  void* mem = mmap(nullptr, 2 * page, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  ASSERT_NE(mem, MAP_FAILED);
  ASSERT_EQ(mprotect(static_cast<char*>(mem) + page, page, PROT_NONE), 0);
  float* end = reinterpret_cast<float*>(static_cast<char*>(mem) + page);
  for (int c = 1; c <= 8; ++c) end[-c] = float(1000 - c);
  alignas(32) float got[8];
  _mm256_store_ps(got, load_live(mask_from_bits(0x07u), end - 3));
  for (int l = 0; l < 8; ++l) EXPECT_EQ(got[l], l < 3 ? float(997 + l) : 0.0f) << "lane " << l;
  _mm256_store_ps(got, load_live(mask_from_bits(0xFFu), end - 8));  // a whole vector, last
  for (int l = 0; l < 8; ++l) EXPECT_EQ(got[l], float(992 + l));
  munmap(mem, 2 * page);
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
    const LaneRows::Entries e = lr.entries(c);
    ASSERT_EQ(bits(e.live), want_live) << "entry " << c;
    uint32_t got[8];
    store8(e.j, got);
    for (uint32_t l = 0; l < 8; ++l)
      EXPECT_EQ(got[l], (want_live >> l) & 1u ? rows[l * stride + c] : 0u) << l << " " << c;
  }
}

TEST(Lanes, PairTermsEqualTheFloatCodeBitForBit) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f), rho(990.0f, 1010.0f);
  for (int variant = 0; variant < 6; ++variant) {
    SphParams p{};
    p.dp = 0.01f;
    p.h = 0.015f;
    p.mass = 1e-3f;
    p.c0 = 20.0f;
    p.alpha = variant & 1 ? 0.01f : 0.0f;
    p.delta = variant & 2 ? 0.1f : 0.0f;
    p.symplectic_density = variant == 3;
    p.nu = variant >= 4 ? 1e-3f : 0.0f;  // 4: nu alone, 5: nu with alpha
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
// fluid_sums8 and xsph_sums8 on a block of 8 particles (some lanes off, lists of unequal
// lengths in their own orders) against the one-particle loops' sums over the same lists:
// the rows, the live masks, the record loads and the per-lane selects, bit for bit.
TEST(Lanes, BlockSumsEqualTheOneParticleSums) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f), rho(990.0f, 1010.0f);
  SphParams p{};
  p.dp = 0.01f;
  p.h = 0.015f;
  p.mass = 1e-3f;
  p.c0 = 20.0f;
  p.alpha = 0.01f;
  p.delta = 0.1f;
  p.connection_radius = 0.012f;
  const WendlandC2 k = WendlandC2::make(p.h);
  const uint32_t n_boundary = 5, n = 70, cap = 24, i0 = 13;
  std::vector<Vec4> pos(n), velrho(n), vstar(n);
  std::vector<float> por(n), vol(n);
  for (uint32_t i = 0; i < n; ++i) {  // within a ball of radius h: every pair inside 2h
    Vec3 x;
    do x = Vec3{u(rng), u(rng), u(rng)};
    while (norm2(x) > 1.0f);
    pos[i] = Vec4{p.h * x.x, p.h * x.y, p.h * x.z, 0.0f};
    velrho[i] = Vec4{u(rng), u(rng), u(rng), rho(rng)};
    vstar[i] = Vec4{u(rng), u(rng), u(rng), rho(rng)};
    por[i] = 1e-3f * u(rng);
    vol[i] = 1e-6f * (1.0f + 0.1f * u(rng));
  }
  std::vector<uint32_t> index(size_t(n - n_boundary) * cap, 0xFFFFFFFFu);
  StepViews s{};
  s.n_total = s.n_active = n;
  s.n_boundary = n_boundary;
  s.pos = pos.data();
  s.velrho = velrho.data();
  s.p_over_rho2 = por.data();
  s.vstar = vstar.data();
  s.vstar_volume = vol.data();
  s.nlist = NeighborListView{index.data(), nullptr, cap, cap, 1};
  const uint32_t on = 0xDBu;  // lanes 0, 1, 3, 4, 6, 7
  uint32_t listed[8] = {};
  for (uint32_t l = 0; l < 8; ++l) {
    if (!((on >> l) & 1u)) continue;
    listed[l] = 3 + (l * 7) % (cap - 3);  // unequal lengths up to the cap
    uint32_t* row = index.data() + size_t(i0 + l - n_boundary) * cap;
    for (uint32_t c = 0; c < listed[l]; ++c) {
      uint32_t j;
      do j = rng() % n;
      while (j == i0 + l);
      row[c] = j;
    }
  }
  FluidSums got1[8];
  XsphSums got2[8];
  fluid_sums8<true>(i0, on, listed, list_rows(s, i0, on), p, k, s, got1);
  xsph_sums8(i0, on, listed, true, p, k, s, got2);
  const float conn_r2 = p.connection_radius * p.connection_radius;
  uint32_t near_total = 0, listed_total = 0;
  for (uint32_t l = 0; l < 8; ++l) {
    if (!((on >> l) & 1u)) continue;
    const uint32_t i = i0 + l;
    const uint32_t* row = index.data() + size_t(i - n_boundary) * cap;
    const Vec3 x_i = xyz(pos[i]);
    ForceAccumulator f{0.0f, Vec3{0.0f, 0.0f, 0.0f}, MuMax{}};
    Vec3 xsph{0.0f, 0.0f, 0.0f};
    float drho = 0.0f;
    uint32_t near = 0;
    for (uint32_t c = 0; c < listed[l]; ++c) {
      const uint32_t j = row[c];
      const Vec3 x_ij = pair_offset(x_i, pos[j]);
      const float r2 = pair_r2(x_ij);
      near += r2 < conn_r2 ? 1u : 0u;
      add_pair_terms(p, k, x_ij, r2, xyz(velrho[i]) - xyz(velrho[j]), velrho[i].w, velrho[j].w,
                     por[i], por[j], true, &f);
      add_xsph_terms(p, k, x_ij, r2, xyz(vstar[i]) - xyz(vstar[j]), vol[j], true, &xsph, &drho);
    }
    EXPECT_EQ(got1[l].n_listed, listed[l]);
    EXPECT_EQ(got1[l].n_near, near) << "lane " << l;
    near_total += near;
    listed_total += listed[l];
    EXPECT_EQ(bits(got1[l].f.drho_dt), bits(f.drho_dt)) << "lane " << l;
    EXPECT_EQ(bits(got1[l].f.acc.x), bits(f.acc.x)) << "lane " << l;
    EXPECT_EQ(bits(got1[l].f.acc.y), bits(f.acc.y)) << "lane " << l;
    EXPECT_EQ(bits(got1[l].f.acc.z), bits(f.acc.z)) << "lane " << l;
    EXPECT_EQ(bits(got1[l].f.mu.num), bits(f.mu.num)) << "lane " << l;
    EXPECT_EQ(bits(got1[l].f.mu.den), bits(f.mu.den)) << "lane " << l;
    EXPECT_EQ(bits(got2[l].xsph.x), bits(xsph.x)) << "lane " << l;
    EXPECT_EQ(bits(got2[l].xsph.y), bits(xsph.y)) << "lane " << l;
    EXPECT_EQ(bits(got2[l].xsph.z), bits(xsph.z)) << "lane " << l;
    EXPECT_EQ(bits(got2[l].drho_dt), bits(drho)) << "lane " << l;
  }
  EXPECT_GT(near_total, 0u);  // the near count is tested on both sides of its radius
  EXPECT_LT(near_total, listed_total);
}
#endif
