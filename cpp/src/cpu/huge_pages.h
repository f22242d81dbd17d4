// Large CPU arrays on transparent huge pages (Linux): one 2 MB page is one TLB entry where
// 512 pages of 4 KB would be 512, and in a virtual machine a TLB miss walks the guest's and
// the host's page tables both. The sweeps gather neighbours from ~25 grid rows spread over
// arrays of tens of MB (and the neighbour lists of ~0.7 GB at 1M particles), so their
// misses are many. Where the kernel's THP mode is `madvise` (most distributions) an
// allocation gets huge pages only when it asks; `always` gives them anyway, `never` not.
//
// VESPH_CPU_HUGE_PAGES=0 turns the request off (the A/B); elsewhere than Linux it is a plain
// allocation. Results never depend on it: only where the bytes live.
#pragma once

#include <cstddef>
#include <cstdlib>
#include <memory>
#include <new>
#include <vector>

#include "vesph/sim/setup.h"

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace vesph {

// Read at each allocation (a backend's few, at its construction), like the other knobs.
inline bool huge_pages_setting() { return env_switch_on("VESPH_CPU_HUGE_PAGES"); }

// std::allocator's contract, with allocations of at least 2 MB aligned to 2 MB, rounded up
// to whole huge pages and advised MADV_HUGEPAGE. Everything is released with free().
template <class T>
struct HugePageAllocator {
  using value_type = T;
  static constexpr std::size_t kHuge = std::size_t(2) << 20;

  HugePageAllocator() = default;
  template <class U>
  HugePageAllocator(const HugePageAllocator<U>&) noexcept {}  // NOLINT: rebinding is implicit

  T* allocate(std::size_t n) {
    if (n > std::size_t(-1) / sizeof(T)) throw std::bad_array_new_length();
    const std::size_t bytes = n * sizeof(T);
    void* p = nullptr;
    if (bytes >= kHuge && huge_pages_setting()) {
      const std::size_t rounded = (bytes + kHuge - 1) / kHuge * kHuge;
      p = std::aligned_alloc(kHuge, rounded);
#if defined(__linux__) && defined(MADV_HUGEPAGE)
      if (p) madvise(p, rounded, MADV_HUGEPAGE);  // advice: refused is the 4 KB pages as before
#endif
    } else {
      p = std::malloc(bytes == 0 ? 1 : bytes);
    }
    if (!p) throw std::bad_alloc();
    return static_cast<T*>(p);
  }
  void deallocate(T* p, std::size_t) noexcept { std::free(p); }

  template <class U>
  bool operator==(const HugePageAllocator<U>&) const noexcept {
    return true;
  }
  template <class U>
  bool operator!=(const HugePageAllocator<U>&) const noexcept {
    return false;
  }
};

template <class T>
using HugeVector = std::vector<T, HugePageAllocator<T>>;

// An array of n uninitialised T on huge pages (no serial first touch: the threads that
// fill it place its pages).
template <class T>
struct HugeArrayDeleter {
  std::size_t n = 0;
  void operator()(T* p) const noexcept { HugePageAllocator<T>().deallocate(p, n); }
};
template <class T>
using HugeArray = std::unique_ptr<T[], HugeArrayDeleter<T>>;
template <class T>
HugeArray<T> make_huge_array(std::size_t n) {
  return HugeArray<T>(HugePageAllocator<T>().allocate(n), HugeArrayDeleter<T>{n});
}

}  // namespace vesph
