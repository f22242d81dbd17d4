// 8-lane vectors for the CPU's neighbour loops (host only): the few lane operations the
// candidate test (cell_grid.h) and the 8-particle pair loops (cpu/fluid_lanes.h) need, for
// the two x86 instruction sets that have 8 floats and FMA:
//   AVX-512VL (x86-64-v4: Xeons, Zen 4 and later): lane masks live in mask registers, with
//     masked loads, gathers and a compress instruction;
//   AVX2 + FMA (x86-64-v3: most desktop and laptop CPUs since 2013): lane masks are vectors
//     of all-ones / all-zero lanes, and the compress is a permutation from a 2 KB table.
// Both give every lane that is read the same value (only the registers differ; compress's
// lanes past its count, never read, are 0 on one and lane 0's on the other), so the
// neighbours, their order and every sum are the same on either, and the same as the
// one-particle loops.
// VESPH_SIMD8 is defined where either is available; elsewhere the portable loops run.
#pragma once

#include <cstdint>

#if !defined(__CUDA_ARCH__) && defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define VESPH_SIMD8 1
#if defined(__AVX512F__) && defined(__AVX512VL__)
#define VESPH_SIMD8_AVX512 1
#endif

#include "vesph/core/hd.h"

namespace vesph {

// A set of the 8 lanes, in the form the instruction set compares into. Bits (lane l: bit l)
// are the scalar form: bits() and mask_from_bits() convert.
struct Mask8 {
#if defined(VESPH_SIMD8_AVX512)
  __mmask8 m;
#else
  __m256i m;  // lane l: all ones (in) or zero (out)
#endif
};

VESPH_INLINE __m256i lane_iota() { return _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7); }

#if defined(VESPH_SIMD8_AVX512)
VESPH_INLINE uint32_t bits(Mask8 a) { return a.m; }
VESPH_INLINE Mask8 mask_from_bits(uint32_t b) { return Mask8{static_cast<__mmask8>(b)}; }
VESPH_INLINE Mask8 operator&(Mask8 a, Mask8 b) { return Mask8{static_cast<__mmask8>(a.m & b.m)}; }
// a < b and a > b lane by lane (floats: ordered, quiet; ints: signed).
VESPH_INLINE Mask8 lanes_lt(__m256 a, __m256 b) { return {_mm256_cmp_ps_mask(a, b, _CMP_LT_OQ)}; }
VESPH_INLINE Mask8 lanes_gt(__m256 a, __m256 b) { return {_mm256_cmp_ps_mask(a, b, _CMP_GT_OQ)}; }
VESPH_INLINE Mask8 lanes_lt(__m256i a, __m256i b) { return {_mm256_cmplt_epi32_mask(a, b)}; }
// c ? a : b lane by lane.
VESPH_INLINE __m256 blend(Mask8 c, __m256 a, __m256 b) { return _mm256_mask_blend_ps(c.m, b, a); }
VESPH_INLINE __m256i blend(Mask8 c, __m256i a, __m256i b) {
  return _mm256_mask_blend_epi32(c.m, b, a);
}
// 8 floats from p, only the lanes in `live` read (the others 0: a row's end may be the
// array's end).
VESPH_INLINE __m256 load_live(Mask8 live, const float* p) {
  return _mm256_maskz_loadu_ps(live.m, p);
}
// base[idx_l] for the lanes in `live`, 0 in the others (not read).
VESPH_INLINE __m256i gather_live(Mask8 live, const uint32_t* base, __m256i idx) {
  return _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live.m, idx,
                                      reinterpret_cast<const int*>(base), 4);
}
// acc + 1 in the lanes of c.
VESPH_INLINE __m256i count_lanes(__m256i acc, Mask8 c) {
  return _mm256_mask_add_epi32(acc, c.m, acc, _mm256_set1_epi32(1));
}
// The lanes of v whose bit is set in b, moved down to lanes 0, 1, ... in order (vpcompressd;
// the lanes past them: 0).
VESPH_INLINE __m256i compress(uint32_t b, __m256i v) {
  return _mm256_maskz_compress_epi32(static_cast<__mmask8>(b), v);
}
// Lanes 0 .. k-1 of v to out[0, k), k <= 8; nothing written past them.
VESPH_INLINE void store_first(uint32_t* out, uint32_t k, __m256i v) {
  _mm256_mask_storeu_epi32(out, static_cast<__mmask8>((1u << k) - 1u), v);
}
#else
VESPH_INLINE uint32_t bits(Mask8 a) {
  return static_cast<uint32_t>(_mm256_movemask_ps(_mm256_castsi256_ps(a.m)));
}
VESPH_INLINE Mask8 mask_from_bits(uint32_t b) {
  const __m256i bit = _mm256_sllv_epi32(_mm256_set1_epi32(1), lane_iota());
  return Mask8{_mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(int(b)), bit), bit)};
}
VESPH_INLINE Mask8 operator&(Mask8 a, Mask8 b) { return Mask8{_mm256_and_si256(a.m, b.m)}; }
VESPH_INLINE Mask8 lanes_lt(__m256 a, __m256 b) {
  return {_mm256_castps_si256(_mm256_cmp_ps(a, b, _CMP_LT_OQ))};
}
VESPH_INLINE Mask8 lanes_gt(__m256 a, __m256 b) {
  return {_mm256_castps_si256(_mm256_cmp_ps(a, b, _CMP_GT_OQ))};
}
VESPH_INLINE Mask8 lanes_lt(__m256i a, __m256i b) { return {_mm256_cmpgt_epi32(b, a)}; }
VESPH_INLINE __m256 blend(Mask8 c, __m256 a, __m256 b) {
  return _mm256_blendv_ps(b, a, _mm256_castsi256_ps(c.m));
}
VESPH_INLINE __m256i blend(Mask8 c, __m256i a, __m256i b) { return _mm256_blendv_epi8(b, a, c.m); }
VESPH_INLINE __m256 load_live(Mask8 live, const float* p) { return _mm256_maskload_ps(p, live.m); }
VESPH_INLINE __m256i gather_live(Mask8 live, const uint32_t* base, __m256i idx) {
  return _mm256_mask_i32gather_epi32(_mm256_setzero_si256(), reinterpret_cast<const int*>(base),
                                     idx, live.m, 4);
}
VESPH_INLINE __m256i count_lanes(__m256i acc, Mask8 c) { return _mm256_sub_epi32(acc, c.m); }

// For each 8-bit set b: the lanes of its bits in ascending order, one byte each (lanes past
// the count: 0, so compress leaves lane 0's value there), built at compile time.
struct CompressTable {
  uint64_t perm[256];
  constexpr CompressTable() : perm() {
    for (uint32_t b = 0; b < 256; ++b) {
      uint64_t p = 0;
      uint32_t k = 0;
      for (uint32_t l = 0; l < 8; ++l)
        if ((b >> l) & 1u) p |= uint64_t(l) << (8 * k++);
      perm[b] = p;
    }
  }
};
inline constexpr CompressTable kCompressTable{};

VESPH_INLINE __m256i compress(uint32_t b, __m256i v) {
  const __m256i perm = _mm256_cvtepu8_epi32(
      _mm_cvtsi64_si128(static_cast<long long>(kCompressTable.perm[b & 0xFFu])));
  return _mm256_permutevar8x32_epi32(v, perm);
}
VESPH_INLINE void store_first(uint32_t* out, uint32_t k, __m256i v) {
  _mm256_maskstore_epi32(reinterpret_cast<int*>(out),
                         _mm256_cmpgt_epi32(_mm256_set1_epi32(int(k)), lane_iota()), v);
}
#endif

}  // namespace vesph

#endif
