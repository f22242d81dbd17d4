// Stable counting sort of particles by cell key on CPU threads (OpenMP). Each thread
// counts and scatters its own contiguous chunk, so the permutation equals the serial
// stable sort's for any thread count: runs are bitwise reproducible.
//
// Each thread's histogram spans only the keys of its own chunk. Particles are stored in
// the previous step's cell order and move less than a cell per step, so a chunk's keys
// cover about n_keys / threads cells plus a layer of cells at each end: the histograms
// total about n_keys instead of threads x n_keys (16 threads, 2M cells: 9 MB, not 135 MB
// zeroed and scanned per step). Unordered keys still sort correctly, at the old cost.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace vesph {

class CountingSort {
 public:
  // keys[i] in [0, n_keys]; writes perm (sorted position -> old index) and
  // start[k] = base + first sorted index of key k (n_keys + 2 entries:
  // start[n_keys + 1] = base + n). `base` offsets every start (particles stored after
  // `base` others).
  void sort(const std::vector<uint32_t>& keys, uint32_t n_keys, std::vector<uint32_t>& perm,
            std::vector<uint32_t>& start, int threads = 0, uint32_t base = 0) {
    const int64_t n = static_cast<int64_t>(keys.size());
    const uint32_t n_bins = n_keys + 1;
    int n_threads = 1;
#ifdef _OPENMP
    n_threads = threads > 0 ? threads : omp_get_max_threads();
#else
    (void)threads;
#endif
    if (n < 65536) n_threads = 1;
    constexpr uint32_t kBlock = 4096;  // keys per block of the offset and prefix passes
    const uint32_t n_blocks = (n_bins + kBlock - 1) / kBlock;
    block_sum_.assign(n_blocks + 1, 0u);
    perm.resize(keys.size());
    start.resize(n_bins + 1);
#pragma omp parallel num_threads(n_threads)
    {
      // Chunks follow the team OpenMP actually gave (it may be smaller than asked for).
      int t = 0, T = 1;
#ifdef _OPENMP
      t = omp_get_thread_num();
      T = omp_get_num_threads();
#endif
#pragma omp single
      {
        kmin_.assign(T, 0u);
        kmax_.assign(T, 0u);
        hoff_.assign(T + 1, 0u);
      }
      const int64_t lo = n * t / T, hi = n * (t + 1) / T;
      std::vector<int> active(T);  // the threads whose key range meets a block
      uint32_t a = n_bins, b = 0;  // this chunk's key range [a, b]
      for (int64_t i = lo; i < hi; ++i) {
        a = std::min(a, keys[i]);
        b = std::max(b, keys[i]);
      }
      if (lo == hi) a = 1, b = 0;  // empty chunk: empty range
      kmin_[t] = a;
      kmax_[t] = b;
#pragma omp barrier
#pragma omp single
      {
        for (int tt = 0; tt < T; ++tt)
          hoff_[tt + 1] = hoff_[tt] + (size_t(kmax_[tt]) + 1u - kmin_[tt]);
        hist_.resize(hoff_[T]);
      }
      uint32_t* h = hist_.data() + hoff_[t];
      std::fill(h, h + (b + 1u - a), 0u);
      for (int64_t i = lo; i < hi; ++i) ++h[keys[i] - a];
#pragma omp barrier
      // Per key: count -> start[k], and each thread's count -> its exclusive offset among
      // threads < t with that key (thread order = index order: stable).
#pragma omp for schedule(static)
      for (int64_t blk = 0; blk < static_cast<int64_t>(n_blocks); ++blk) {
        const uint32_t k0 = static_cast<uint32_t>(blk) * kBlock;
        const uint32_t k1 = std::min(k0 + kBlock, n_bins);
        int n_active = 0;
        for (int tt = 0; tt < T; ++tt)
          if (kmin_[tt] < k1 && kmax_[tt] >= k0 && kmin_[tt] <= kmax_[tt]) active[n_active++] = tt;
        uint32_t sum = 0;
        for (uint32_t k = k0; k < k1; ++k) {
          uint32_t total = 0;
          for (int q = 0; q < n_active; ++q) {
            const int tt = active[q];
            if (k < kmin_[tt] || k > kmax_[tt]) continue;
            uint32_t& c = hist_[hoff_[tt] + (k - kmin_[tt])];
            const uint32_t count = c;
            c = total;
            total += count;
          }
          start[k] = total;
          sum += total;
        }
        block_sum_[blk] = sum;
      }
#pragma omp single
      {
        uint32_t run = base;
        for (uint32_t blk = 0; blk < n_blocks; ++blk) {
          const uint32_t s = block_sum_[blk];
          block_sum_[blk] = run;
          run += s;
        }
        start[n_bins] = run;
      }
#pragma omp for schedule(static)
      for (int64_t blk = 0; blk < static_cast<int64_t>(n_blocks); ++blk) {
        const uint32_t k0 = static_cast<uint32_t>(blk) * kBlock;
        const uint32_t k1 = std::min(k0 + kBlock, n_bins);
        uint32_t run = block_sum_[blk];
        for (uint32_t k = k0; k < k1; ++k) {
          const uint32_t c = start[k];
          start[k] = run;
          run += c;
        }
      }
      for (int64_t i = lo; i < hi; ++i) {
        const uint32_t k = keys[i];
        perm[start[k] - base + h[k - a]++] = static_cast<uint32_t>(i);
      }
    }
  }

 private:
  std::vector<uint32_t> hist_, kmin_, kmax_, block_sum_;
  std::vector<size_t> hoff_;  // threads x keys can pass 2^32 when the keys are unordered
};

}  // namespace vesph
