// Stable counting sort of particles by cell key on CPU threads (OpenMP). Each thread
// counts and scatters its own contiguous chunk, so the permutation equals the serial
// stable sort's for any thread count: runs are bitwise reproducible.
#pragma once

#include <cstdint>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace vesph {

class CountingSort {
 public:
  // keys[i] in [0, n_keys]; writes perm (sorted position -> old index) and
  // start[k] = first sorted index of key k (n_keys + 2 entries: start[n_keys + 1] = n).
  void sort(const std::vector<uint32_t>& keys, uint32_t n_keys, std::vector<uint32_t>& perm,
            std::vector<uint32_t>& start, int threads = 0) {
    const int64_t n = static_cast<int64_t>(keys.size());
    const uint32_t n_bins = n_keys + 1;
    int n_threads = 1;
#ifdef _OPENMP
    n_threads = threads > 0 ? threads : omp_get_max_threads();
#else
    (void)threads;
#endif
    if (n < 65536) n_threads = 1;
    hist_.assign(static_cast<size_t>(n_threads) * n_bins, 0u);
    perm.resize(keys.size());
    start.assign(n_bins + 1, 0u);
#pragma omp parallel num_threads(n_threads)
    {
      int t = 0;
#ifdef _OPENMP
      t = omp_get_thread_num();
#endif
      const int64_t lo = n * t / n_threads, hi = n * (t + 1) / n_threads;
      uint32_t* h = &hist_[static_cast<size_t>(t) * n_bins];
      for (int64_t i = lo; i < hi; ++i) ++h[keys[i]];
#pragma omp barrier
      // Exclusive prefix over (key, thread): thread t's slot for key k starts after all
      // smaller keys and after threads < t with key k. Parallel over keys.
#pragma omp for schedule(static)
      for (int64_t k = 0; k < static_cast<int64_t>(n_bins); ++k) {
        uint32_t total = 0;
        for (int tt = 0; tt < n_threads; ++tt) {
          const uint32_t c = hist_[static_cast<size_t>(tt) * n_bins + k];
          hist_[static_cast<size_t>(tt) * n_bins + k] = total;
          total += c;
        }
        start[k + 1] = total;  // count of key k, turned into offsets below
      }
#pragma omp single
      {
        for (uint32_t k = 0; k < n_bins; ++k) start[k + 1] += start[k];
      }
      for (int64_t i = lo; i < hi; ++i) {
        const uint32_t k = keys[i];
        perm[start[k] + h[k]++] = static_cast<uint32_t>(i);
      }
    }
  }

 private:
  std::vector<uint32_t> hist_;
};

}  // namespace vesph
