// VESPH_HD marks functions callable from host and device: __host__ __device__ under
// nvcc, nothing otherwise, so the physics headers compile unchanged for both backends.
#pragma once

#if defined(__CUDACC__)
#define VESPH_HD __host__ __device__
#define VESPH_INLINE __forceinline__
#else
#define VESPH_HD
#define VESPH_INLINE inline
#endif
