cmake_minimum_required(VERSION 3.18...3.30)
project(vesph LANGUAGES CXX)

# VESPH_CUDA: AUTO (build the CUDA backend when nvcc is found), ON (require it), OFF.
set(VESPH_CUDA "AUTO" CACHE STRING "Build the CUDA backend: AUTO, ON or OFF")
set(VESPH_CUDA_ARCH "90" CACHE STRING "CUDA architectures (sm_XX numbers, ;-separated)")
option(VESPH_BUILD_TESTS "Build the C++ unit tests (GoogleTest)" OFF)
option(VESPH_PYTHON "Build the Python extension" ON)
option(VESPH_NATIVE "Optimise the CPU code for this machine (-march=native)" ON)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(OpenMP REQUIRED COMPONENTS CXX)

set(VESPH_WITH_CUDA OFF)
if(NOT VESPH_CUDA STREQUAL "OFF")
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    set(CMAKE_CUDA_ARCHITECTURES ${VESPH_CUDA_ARCH})
    enable_language(CUDA)
    find_package(CUDAToolkit REQUIRED)
    set(VESPH_WITH_CUDA ON)
  elseif(VESPH_CUDA STREQUAL "ON")
    message(FATAL_ERROR "VESPH_CUDA=ON but no CUDA compiler was found")
  endif()
endif()
message(STATUS "vesph: CUDA backend ${VESPH_WITH_CUDA}")

# The core: shared physics headers, the CPU executor, and one of the CUDA backend / stub.
add_library(vesph_core STATIC cpp/src/common.cpp cpp/src/cpu/cpu_backend.cpp)
target_include_directories(vesph_core PUBLIC cpp/include PRIVATE cpp/src)
target_link_libraries(vesph_core PUBLIC OpenMP::OpenMP_CXX)
# VESPH_MARCH names the target CPU for gcc's -march (x86-64-v3: AVX2 + FMA, the CPU
# backend's 8-lane loops; x86-64-v4: AVX-512) for a build run on other machines than the
# one it is made on; empty: this machine's (-march=native), or x86-64-v2 with VESPH_NATIVE OFF.
set(VESPH_MARCH "" CACHE STRING "gcc -march for the CPU code (empty: native)")
if(NOT VESPH_MARCH STREQUAL "")
  set(VESPH_ARCH_FLAG -march=${VESPH_MARCH})
elseif(VESPH_NATIVE)
  set(VESPH_ARCH_FLAG -march=native)
else()
  set(VESPH_ARCH_FLAG -march=x86-64-v2)
endif()
# -fno-math-errno: sqrtf is the sqrtss instruction alone. With errno, gcc keeps a call to
# libm on each neighbour's sqrt for r^2 < 0 (never taken), and since a call clobbers every
# vector register, the neighbour loops kept their sums and invariants in memory. No result
# changes: vesph never reads errno, and the square root is exact either way.
set(VESPH_CPU_FLAGS ${VESPH_ARCH_FLAG} -fno-math-errno)
target_compile_options(vesph_core PRIVATE
  $<$<COMPILE_LANGUAGE:CXX>:-O3 ${VESPH_CPU_FLAGS} -Wall -Wextra>)
if(VESPH_WITH_CUDA)
  target_sources(vesph_core PRIVATE cpp/src/cuda/cuda_backend.cu)
  set_target_properties(vesph_core PROPERTIES CUDA_SEPARABLE_COMPILATION OFF)
  target_compile_options(vesph_core PRIVATE
    $<$<COMPILE_LANGUAGE:CUDA>:--extended-lambda --expt-relaxed-constexpr -O3 -lineinfo>)
  target_link_libraries(vesph_core PUBLIC CUDA::cudart_static)
else()
  target_sources(vesph_core PRIVATE cpp/src/cuda/cuda_stub.cpp)
endif()

if(VESPH_PYTHON)
  find_package(Python 3.8 COMPONENTS Interpreter Development.Module REQUIRED)
  execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
  find_package(nanobind CONFIG REQUIRED)
  nanobind_add_module(_core NB_STATIC cpp/src/bindings/module.cpp)
  target_link_libraries(_core PRIVATE vesph_core)
  install(TARGETS _core LIBRARY DESTINATION vesph)
  # vesph/_build.py: the x86 instruction-set extensions the CPU code was compiled for (gcc's
  # predefined macros under VESPH_ARCH_FLAG, as /proc/cpuinfo names them), so that importing
  # vesph on a CPU without one of them fails with that said (vesph/cpu_check.py) instead of
  # an illegal instruction: -march=native on one machine of a farm, run on an older one.
  set(VESPH_CPU_FEATURES "")
  if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
    separate_arguments(_vesph_user_flags UNIX_COMMAND "${CMAKE_CXX_FLAGS}")
    execute_process(COMMAND ${CMAKE_CXX_COMPILER} ${_vesph_user_flags} ${VESPH_ARCH_FLAG} -dM -E
                            -x c++ /dev/null
                    OUTPUT_VARIABLE _vesph_macros ERROR_QUIET)
    # A native build needs only what this machine's kernel lists: a feature the CPU has but
    # an older kernel does not name would otherwise stop the import on this very machine.
    set(_vesph_cpuinfo "")
    if(VESPH_ARCH_FLAG STREQUAL "-march=native" AND EXISTS /proc/cpuinfo)
      file(STRINGS /proc/cpuinfo _vesph_cpuinfo REGEX "^flags" LIMIT_COUNT 1)
      string(APPEND _vesph_cpuinfo " ")
    endif()
    foreach(pair SSE3:pni SSSE3:ssse3 SSE4_1:sse4_1 SSE4_2:sse4_2 POPCNT:popcnt AVX:avx
                 AVX2:avx2 FMA:fma F16C:f16c BMI:bmi1 BMI2:bmi2 LZCNT:abm MOVBE:movbe
                 AVX512F:avx512f AVX512VL:avx512vl AVX512BW:avx512bw AVX512DQ:avx512dq
                 AVX512CD:avx512cd AVX512IFMA:avx512ifma AVX512VBMI:avx512vbmi
                 AVX512VBMI2:avx512_vbmi2 AVX512VNNI:avx512_vnni AVX512BITALG:avx512_bitalg
                 AVX512VPOPCNTDQ:avx512_vpopcntdq AVX512BF16:avx512_bf16
                 AVX512FP16:avx512_fp16 AVXVNNI:avx_vnni GFNI:gfni VAES:vaes
                 VPCLMULQDQ:vpclmulqdq SSE4A:sse4a FMA4:fma4 XOP:xop TBM:tbm
                 LAHF_SAHF:lahf_lm PRFCHW:3dnowprefetch)
      string(REPLACE ":" ";" kv ${pair})
      list(GET kv 0 macro)
      list(GET kv 1 flag)
      if(_vesph_macros MATCHES "#define __${macro}__ 1")
        if(_vesph_cpuinfo STREQUAL "" OR _vesph_cpuinfo MATCHES "[ \t]${flag}[ \t]")
          string(APPEND VESPH_CPU_FEATURES "\"${flag}\", ")
        endif()
      endif()
    endforeach()
  endif()
  include(cmake/build_commit.cmake)
  vesph_build_commit(VESPH_BUILD_COMMIT "${CMAKE_CURRENT_SOURCE_DIR}")
  file(CONFIGURE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/_build.py CONTENT
"\"\"\"Written at build time (CMakeLists.txt): what vesph's CPU code was compiled for, and
the commit the compiled core was built from.\"\"\"

MARCH = \"${VESPH_ARCH_FLAG}\"
COMMIT = \"${VESPH_BUILD_COMMIT}\"
CPU_FEATURES = (${VESPH_CPU_FEATURES})
")
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_build.py DESTINATION vesph)
  # The scenes ship inside the package (vesph/scenes/*.toml, and the meshes they fill).
  install(DIRECTORY scenes/ DESTINATION vesph/scenes FILES_MATCHING PATTERN "*.toml"
          PATTERN "*.obj")
endif()

if(VESPH_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_executable(vesph_cpp_tests tests/cpp/test_physics.cpp tests/cpp/test_grid.cpp
               tests/cpp/test_lanes.cpp tests/cpp/test_physics_mutants.cpp
               tests/cpp/test_sizes.cpp)
  target_link_libraries(vesph_cpp_tests PRIVATE vesph_core GTest::gtest_main)
  target_include_directories(vesph_cpp_tests PRIVATE cpp/src)
  # The header-only CPU paths (the grid's candidate test) as the core compiles them.
  target_compile_options(vesph_cpp_tests PRIVATE -O2 ${VESPH_CPU_FLAGS})
  include(GoogleTest)
  gtest_discover_tests(vesph_cpp_tests)
  # The 8-lane code as an AVX2-only CPU compiles it (simd8.h's other half), where this
  # machine's build takes AVX-512: the candidate test, collect() and the lanes against the
  # float code. Its own executable (not linked with vesph_core, whose inline functions are
  # this machine's build of the same names); it skips itself on a CPU without AVX2.
  include(CheckCXXCompilerFlag)
  check_cxx_compiler_flag(-march=x86-64-v3 VESPH_HAS_MARCH_V3)
  if(VESPH_HAS_MARCH_V3 AND CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
    add_executable(vesph_cpp_tests_avx2 tests/cpp/test_grid.cpp tests/cpp/test_lanes.cpp
                   tests/cpp/main_avx2.cpp cpp/src/common.cpp)
    target_include_directories(vesph_cpp_tests_avx2 PRIVATE cpp/include cpp/src)
    target_link_libraries(vesph_cpp_tests_avx2 PRIVATE OpenMP::OpenMP_CXX GTest::gtest)
    target_compile_options(vesph_cpp_tests_avx2 PRIVATE -O2 -march=x86-64-v3 -fno-math-errno)
    target_compile_definitions(vesph_cpp_tests_avx2 PRIVATE VESPH_TEST_AVX2=1)
    gtest_discover_tests(vesph_cpp_tests_avx2 TEST_PREFIX avx2.)
  endif()
endif()
