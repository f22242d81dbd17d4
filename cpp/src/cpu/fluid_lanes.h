// The sweeps' fluid pair loops for 8 particles at once (CPU, AVX2 or AVX-512VL: simd8.h): one
// particle per lane of 8 floats, each lane walking its own neighbour list in its own order, so
// every lane computes what the one-particle loop computes for it, operation for operation (the pair
// functions are the same templates, stages.h and physics/, instantiated for F8), and the
// sums come out bit for bit the same. The one-particle loop's ~75 instructions per pair are
// shared by 8 pairs here; the neighbours' records come in as 16-byte loads and a transpose.
#pragma once

#include <cstdint>

#include "vesph/sim/stages.h"

#if defined(VESPH_SIMD8)
#define VESPH_CPU_LANES 1

namespace vesph {

// 8 floats, one particle each. The arithmetic is GCC's generic vector arithmetic, which
// rounds (and contracts a * b + c into an FMA) exactly as the float code does.
typedef float V8f __attribute__((vector_size(32)));

struct F8 {
  V8f v;
  F8() = default;
  // A broadcast, not V8f{} + s: that adds 0 (which turns -0 into +0, so it is not folded
  // away) and kept the kernel's and the parameters' constants out of registers in the loops.
  F8(float s)
      : v(V8f{s, s, s, s, s, s, s, s}) {}  // NOLINT: implicit: float constants mix with lanes
  explicit F8(V8f x) : v(x) {}
  __m256 m() const { return __m256(v); }
};

VESPH_INLINE F8 operator+(F8 a, F8 b) { return F8(a.v + b.v); }
VESPH_INLINE F8 operator-(F8 a, F8 b) { return F8(a.v - b.v); }
VESPH_INLINE F8 operator*(F8 a, F8 b) { return F8(a.v * b.v); }
VESPH_INLINE F8 operator/(F8 a, F8 b) { return F8(a.v / b.v); }
VESPH_INLINE F8 operator-(F8 a) { return F8(-a.v); }
VESPH_INLINE F8& operator+=(F8& a, F8 b) { return a = a + b; }
VESPH_INLINE F8& operator-=(F8& a, F8 b) { return a = a - b; }
VESPH_INLINE Mask8 operator<(F8 a, F8 b) { return lanes_lt(a.m(), b.m()); }
VESPH_INLINE Mask8 operator>(F8 a, F8 b) { return lanes_gt(a.m(), b.m()); }
VESPH_INLINE F8 select(Mask8 c, F8 a, F8 b) { return F8(blend(c, a.m(), b.m())); }
VESPH_INLINE F8 lane_fma(F8 a, F8 b, F8 c) { return F8(_mm256_fmadd_ps(a.m(), b.m(), c.m())); }
VESPH_INLINE F8 lane_sqrt(F8 x) { return F8(_mm256_sqrt_ps(x.m())); }
VESPH_INLINE F8 lane_abs(F8 x) {
  return F8(_mm256_castsi256_ps(
      _mm256_and_si256(_mm256_castps_si256(x.m()), _mm256_set1_epi32(0x7FFFFFFF))));
}

// Keeps lane values of a where live, of b elsewhere, field by field.
VESPH_INLINE Vec3T<F8> select(Mask8 live, const Vec3T<F8>& a, const Vec3T<F8>& b) {
  return Vec3T<F8>{select(live, a.x, b.x), select(live, a.y, b.y), select(live, a.z, b.z)};
}
VESPH_INLINE ForceAccumulatorT<F8> select(Mask8 live, const ForceAccumulatorT<F8>& a,
                                          const ForceAccumulatorT<F8>& b) {
  ForceAccumulatorT<F8> r;
  r.drho_dt = select(live, a.drho_dt, b.drho_dt);
  r.acc = select(live, a.acc, b.acc);
  r.mu.num = select(live, a.mu.num, b.mu.num);
  r.mu.den = select(live, a.mu.den, b.mu.den);
  return r;
}

// The rows of a block's lanes: lane l's row at `first_row` + (l - first) `stride`, where
// `first` is the block's first lane on (rows of lanes before it may not exist).
struct BlockRows {
  const uint32_t* first_row;
  uint32_t stride;
};

// The block's rows in the neighbour lists (sorted particle i's row: i - n_boundary).
inline BlockRows list_rows(const StepViews& s, uint32_t i0, uint32_t lanes) {
  const uint32_t first = static_cast<uint32_t>(__builtin_ctz(lanes));
  return BlockRows{s.nlist.index + size_t(i0 + first - s.n_boundary) * s.nlist.row_stride,
                   s.nlist.row_stride};
}

// The list rows of particles i0 + l (l < 8) whose bit is set in `lanes`, n[l] entries each,
// and the index of each lane's particle (lanes off: the first listed one's, never summed).
struct LaneRows {
  const uint32_t* rows;  // the first listed particle's row; the others at row offsets
  __m256i row;           // each lane's row offset from `rows`, in entries
  __m256i count;         // each lane's entries (0: lane off)
  __m256i self;          // each lane's particle index
  uint32_t longest;

  LaneRows(uint32_t i0, uint32_t on, const uint32_t n[8], BlockRows br) {
    const uint32_t first = static_cast<uint32_t>(__builtin_ctz(on));
    rows = br.first_row;
    alignas(32) int32_t row_at[8], n_at[8];
    longest = 0;
    for (int l = 0; l < 8; ++l) {
      const bool lane_on = (on >> l) & 1u;
      row_at[l] = lane_on ? (l - int(first)) * int(br.stride) : 0;
      n_at[l] = lane_on ? int(n[l]) : 0;
      longest = lane_on && n[l] > longest ? n[l] : longest;
    }
    row = _mm256_load_si256(reinterpret_cast<const __m256i*>(row_at));
    count = _mm256_load_si256(reinterpret_cast<const __m256i*>(n_at));
    self = blend(mask_from_bits(on), _mm256_add_epi32(_mm256_set1_epi32(int(i0)), lane_iota()),
                 _mm256_set1_epi32(int(i0 + first)));
  }
  // Entry c of each lane's row: the lanes whose list has one (a lane off counts 0), and
  // those entries (0 in the other lanes; nothing past a row is read).
  struct Entries {
    Mask8 live;
    __m256i j;
  };
  Entries entries(uint32_t c) const {
    const Mask8 live = lanes_lt(_mm256_set1_epi32(int(c)), count);
    return {live, gather_live(live, rows, _mm256_add_epi32(row, _mm256_set1_epi32(int(c))))};
  }
};

// Lane l of field k (0-3) of the Vec4 records a[idx_l], and of a float array.
VESPH_INLINE F8 gather4(const Vec4* a, __m256i idx, int k) {
  return F8(_mm256_i32gather_ps(&a[0].x + k, _mm256_slli_epi32(idx, 2), 4));
}
VESPH_INLINE Vec3T<F8> gather_xyz(const Vec4* a, __m256i idx) {
  return Vec3T<F8>{gather4(a, idx, 0), gather4(a, idx, 1), gather4(a, idx, 2)};
}
VESPH_INLINE F8 gather1(const float* a, __m256i idx) { return F8(_mm256_i32gather_ps(a, idx, 4)); }

// The records a[idx_l] as four lane vectors (x, y, z, w): eight 16-byte loads and a 4 x 4
// transpose in each 128-bit half, instead of four gathers.
struct Records8 {
  F8 x, y, z, w;
  Vec3T<F8> xyz() const { return Vec3T<F8>{x, y, z}; }
};
VESPH_INLINE Records8 load_records(const Vec4* a, __m256i idx) {
  alignas(32) int32_t j[8];
  _mm256_store_si256(reinterpret_cast<__m256i*>(j), idx);
  auto pair = [&](int l) VESPH_LAMBDA_INLINE {  // records of lanes l and l + 4
    return _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_load_ps(&a[j[l]].x)),
                                _mm_load_ps(&a[j[l + 4]].x), 1);
  };
  const __m256 r0 = pair(0), r1 = pair(1), r2 = pair(2), r3 = pair(3);
  const __m256 t0 = _mm256_unpacklo_ps(r0, r1), t1 = _mm256_unpackhi_ps(r0, r1);
  const __m256 t2 = _mm256_unpacklo_ps(r2, r3), t3 = _mm256_unpackhi_ps(r2, r3);
  return Records8{F8(_mm256_shuffle_ps(t0, t2, 0x44)), F8(_mm256_shuffle_ps(t0, t2, 0xEE)),
                  F8(_mm256_shuffle_ps(t1, t3, 0x44)), F8(_mm256_shuffle_ps(t1, t3, 0xEE))};
}

// Lane l of v, for l < 8.
struct Lanes8 {
  alignas(32) float a[8];
  explicit Lanes8(F8 v) { _mm256_store_ps(a, v.m()); }
  float operator[](int l) const { return a[l]; }
};

// Sweep 1: the fluid-fluid sums of the particles i0 + l (l < 8) whose bit is set in `lanes`
// (fluid, in the run, their rows collected and complete, n[l] entries each: the neighbour
// lists, or scratch rows where a step keeps none), into out[l]: what interact_particle's
// fluid loop adds for each, in its order.
template <bool kCountNear>
void fluid_sums8(uint32_t i0, uint32_t lanes, const uint32_t n[8], BlockRows rows,
                 const SphParams& p, const WendlandC2& k, const StepViews& s, FluidSums out[8]) {
  const LaneRows lr(i0, lanes, n, rows);
  const Vec3T<F8> x_i = gather_xyz(s.pos, lr.self);
  const Vec3T<F8> v_i = gather_xyz(s.velrho, lr.self);
  const F8 rho_i = gather4(s.velrho, lr.self, 3);
  const F8 p_over_rho2_i = gather1(s.p_over_rho2, lr.self);
  ForceAccumulatorT<F8> f{0.0f, Vec3T<F8>{0.0f, 0.0f, 0.0f}, MuMaxT<F8>{}};
  __m256i near = _mm256_setzero_si256();
  const F8 conn_r2 = p.connection_radius * p.connection_radius;
  LaneRows::Entries e = lr.entries(0);
  for (uint32_t c = 0; c < lr.longest; ++c) {
    // The next entries' gather issues before this pair's arithmetic, so its latency hides
    // under it (the loop is longer than the core's window reaches).
    const LaneRows::Entries next = lr.entries(c + 1);
    const Mask8 live = e.live;
    const __m256i j = e.j;
    const Records8 pos_j = load_records(s.pos, j), vr_j = load_records(s.velrho, j);
    const Vec3T<F8> x_ij = x_i - pos_j.xyz();
    const F8 r2 = pair_r2(x_ij);
    if constexpr (kCountNear) near = count_lanes(near, live & (r2 < conn_r2));
    ForceAccumulatorT<F8> g = f;
    add_pair_terms(p, k, x_ij, r2, v_i - vr_j.xyz(), rho_i, vr_j.w, p_over_rho2_i,
                   gather1(s.p_over_rho2, j), true, &g);
    f = select(live, g, f);
    e = next;
  }
  const Lanes8 drho(f.drho_dt), ax(f.acc.x), ay(f.acc.y), az(f.acc.z), num(f.mu.num), den(f.mu.den);
  alignas(32) int32_t near_l[8];
  _mm256_store_si256(reinterpret_cast<__m256i*>(near_l), near);
  for (int l = 0; l < 8; ++l) {
    if (!((lanes >> l) & 1u)) continue;
    out[l].f.drho_dt = drho[l];
    out[l].f.acc = Vec3{ax[l], ay[l], az[l]};
    out[l].f.mu.num = num[l];
    out[l].f.mu.den = den[l];
    out[l].n_listed = n[l];
    out[l].n_near = static_cast<uint32_t>(near_l[l]);
  }
}

// Sweep 2: XSPH's sums (and continuity from v* with p.symplectic_density) over the listed
// fluid neighbours of the particles i0 + l whose bit is set in `lanes`, into out[l]: what
// correct_particle's fluid loop adds for each, in its order (XSPH for every lane where any
// lane's material has it: a lane whose material has none ignores its sum).
inline void xsph_sums8(uint32_t i0, uint32_t lanes, const uint32_t n[8], bool with_xsph,
                       const SphParams& p, const WendlandC2& k, const StepViews& s,
                       XsphSums out[8]) {
  const LaneRows lr(i0, lanes, n, list_rows(s, i0, lanes));
  const Vec3T<F8> x_i = gather_xyz(s.pos, lr.self);
  const Vec3T<F8> vstar_i = gather_xyz(s.vstar, lr.self);
  Vec3T<F8> xsph{0.0f, 0.0f, 0.0f};
  F8 drho_dt = 0.0f;
  LaneRows::Entries e = lr.entries(0);
  for (uint32_t c = 0; c < lr.longest; ++c) {
    const LaneRows::Entries next = lr.entries(c + 1);  // a step ahead, as in fluid_sums8
    const Mask8 live = e.live;
    const __m256i j = e.j;
    const Vec3T<F8> x_ij = x_i - load_records(s.pos, j).xyz();
    Vec3T<F8> xs = xsph;
    F8 d = drho_dt;
    add_xsph_terms(p, k, x_ij, pair_r2(x_ij), vstar_i - load_records(s.vstar, j).xyz(),
                   gather1(s.vstar_volume, j), with_xsph, &xs, &d);
    xsph = select(live, xs, xsph);
    drho_dt = select(live, d, drho_dt);
    e = next;
  }
  const Lanes8 sx(xsph.x), sy(xsph.y), sz(xsph.z), dr(drho_dt);
  for (int l = 0; l < 8; ++l)
    if ((lanes >> l) & 1u) out[l] = XsphSums{Vec3{sx[l], sy[l], sz[l]}, dr[l]};
}

}  // namespace vesph

#endif
