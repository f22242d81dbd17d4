// Built instead of the CUDA backend when CMake finds no nvcc (VESPH_CUDA=OFF).
#include "vesph/sim/backend.h"

namespace vesph {

bool cuda_compiled() { return false; }
int cuda_device_count() { return 0; }
std::string cuda_device_name(int) { return ""; }
std::string cuda_device_error() { return "built without CUDA"; }
std::unique_ptr<Backend> make_cuda_backend(const InitialState&, int) {
  throw BackendError("this vesph was built without CUDA (no nvcc found at build time)");
}

}  // namespace vesph
