// RAII device memory and CUDA error checks for the CUDA backend. Every CUDA call goes
// through VESPH_CUDA_CHECK, which throws BackendError carrying CUDA's message.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>
#include <string>
#include <utility>

#include "vesph/sim/backend.h"

namespace vesph {

inline void cuda_check(cudaError_t err, const char* what, const char* file, int line) {
  if (err != cudaSuccess) {
    throw BackendError(std::string("CUDA error in ") + what + " (" + file + ":" +
                       std::to_string(line) + "): " + cudaGetErrorName(err) + ": " +
                       cudaGetErrorString(err));
  }
}
#define VESPH_CUDA_CHECK(call) ::vesph::cuda_check((call), #call, __FILE__, __LINE__)

// Owning device array of T; kernels get .data().
template <class T>
class DeviceBuffer {
 public:
  DeviceBuffer() = default;
  explicit DeviceBuffer(std::size_t n) { resize(n); }
  DeviceBuffer(const DeviceBuffer&) = delete;
  DeviceBuffer& operator=(const DeviceBuffer&) = delete;
  DeviceBuffer(DeviceBuffer&& o) noexcept { swap(o); }
  DeviceBuffer& operator=(DeviceBuffer&& o) noexcept {
    swap(o);
    return *this;
  }
  ~DeviceBuffer() {
    if (ptr_) cudaFree(ptr_);
  }
  void resize(std::size_t n) {
    if (ptr_) VESPH_CUDA_CHECK(cudaFree(ptr_));
    ptr_ = nullptr;
    n_ = n;
    if (n) VESPH_CUDA_CHECK(cudaMalloc(&ptr_, n * sizeof(T)));
  }
  void upload(const T* host, std::size_t n, cudaStream_t s) {
    VESPH_CUDA_CHECK(cudaMemcpyAsync(ptr_, host, n * sizeof(T), cudaMemcpyHostToDevice, s));
  }
  T* data() { return ptr_; }
  const T* data() const { return ptr_; }
  std::size_t size() const { return n_; }
  std::size_t bytes() const { return n_ * sizeof(T); }
  void swap(DeviceBuffer& o) noexcept {
    std::swap(ptr_, o.ptr_);
    std::swap(n_, o.n_);
  }

 private:
  T* ptr_ = nullptr;
  std::size_t n_ = 0;
};

// Page-locked host array, the staging area of asynchronous copies.
template <class T>
class PinnedBuffer {
 public:
  PinnedBuffer() = default;
  PinnedBuffer(const PinnedBuffer&) = delete;
  PinnedBuffer& operator=(const PinnedBuffer&) = delete;
  ~PinnedBuffer() {
    if (ptr_) cudaFreeHost(ptr_);
  }
  void resize(std::size_t n) {
    if (ptr_) VESPH_CUDA_CHECK(cudaFreeHost(ptr_));
    ptr_ = nullptr;
    n_ = n;
    if (n) VESPH_CUDA_CHECK(cudaMallocHost(&ptr_, n * sizeof(T)));
  }
  T* data() { return ptr_; }
  std::size_t size() const { return n_; }
  T& operator[](std::size_t i) { return ptr_[i]; }

 private:
  T* ptr_ = nullptr;
  std::size_t n_ = 0;
};

}  // namespace vesph
