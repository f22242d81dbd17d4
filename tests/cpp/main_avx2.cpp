// The AVX2 build of the lane tests (CMakeLists.txt: vesph_cpp_tests_avx2). On a CPU without
// AVX2 and FMA every test is skipped (and reported so) before any AVX2 code runs.
#include <gtest/gtest.h>

namespace {

struct RequireAvx2 : ::testing::Environment {
  void SetUp() override {
    if (!__builtin_cpu_supports("avx2") || !__builtin_cpu_supports("fma"))
      GTEST_SKIP() << "this CPU has no AVX2 + FMA";
  }
};

}  // namespace

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  ::testing::AddGlobalTestEnvironment(new RequireAvx2);
  return RUN_ALL_TESTS();
}
