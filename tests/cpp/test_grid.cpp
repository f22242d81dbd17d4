// The cell grid's neighbour sets equal a brute-force search, domain edges included.
#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <vector>

#include "cpu/counting_sort.h"
#include "vesph/neighbors/cell_grid.h"
#include "vesph/sim/setup.h"

using namespace vesph;

TEST(CountingSort, StableAndOffsets) {
  const std::vector<uint32_t> keys{3, 1, 3, 0, 1, 4, 3};
  std::vector<uint32_t> perm, start;
  CountingSort().sort(keys, 4, perm, start);
  EXPECT_EQ(perm, (std::vector<uint32_t>{3, 1, 4, 0, 2, 6, 5}));
  EXPECT_EQ(start, (std::vector<uint32_t>{0, 1, 3, 3, 6, 7}));
}

TEST(CellGrid, NeighboursEqualBruteForce) {
  std::mt19937 rng(7);
  const Vec3 lo{0.0f, 0.0f, 0.0f}, hi{0.3f, 0.2f, 0.25f};
  std::uniform_real_distribution<float> ux(lo.x, hi.x), uy(lo.y, hi.y), uz(lo.z, hi.z);
  std::vector<Vec4> pts;
  for (int i = 0; i < 4000; ++i) pts.push_back(Vec4{ux(rng), uy(rng), uz(rng), 0.0f});
  // Points exactly on the box faces and corners.
  pts.push_back(Vec4{lo.x, lo.y, lo.z, 0.0f});
  pts.push_back(Vec4{hi.x, hi.y, hi.z, 0.0f});
  pts.push_back(Vec4{hi.x, lo.y, 0.1f, 0.0f});
  pts.push_back(Vec4{0.15f, hi.y, lo.z, 0.0f});
  const float radius = 0.03f;
  const GridGeometry geo = make_grid(lo, hi, radius);
  std::vector<uint32_t> keys(pts.size()), perm, start;
  for (size_t i = 0; i < pts.size(); ++i) {
    int cx, cy, cz;
    geo.cell_of(xyz(pts[i]), &cx, &cy, &cz);
    keys[i] = geo.index(cx, cy, cz);
  }
  CountingSort().sort(keys, geo.n_cells(), perm, start);
  std::vector<Vec4> sorted(pts.size());
  for (size_t s = 0; s < pts.size(); ++s) sorted[s] = pts[perm[s]];
  const GridView grid{geo, start.data()};
  size_t checked = 0;
  for (uint32_t s = 0; s < sorted.size(); ++s) {
    std::vector<uint32_t> got, want;
    grid.for_each_neighbor(s, xyz(sorted[s]), sorted.data(), radius * radius,
                           [&](uint32_t j, const Vec4&, const Vec3&, float) { got.push_back(j); });
    for (uint32_t j = 0; j < sorted.size(); ++j)
      if (j != s && norm2(xyz(sorted[s]) - xyz(sorted[j])) < radius * radius) want.push_back(j);
    std::sort(got.begin(), got.end());
    ASSERT_EQ(got, want) << "particle " << s;
    checked += want.size();
  }
  EXPECT_GT(checked, 10000u);
}

TEST(CellGrid, InsideBoxRejectsNaN) {
  const Vec3 lo{0, 0, 0}, hi{1, 1, 1};
  EXPECT_TRUE(inside_box(Vec3{0.5f, 0.5f, 1.0f}, lo, hi));
  EXPECT_FALSE(inside_box(Vec3{0.5f, 1.01f, 0.5f}, lo, hi));
  EXPECT_FALSE(inside_box(Vec3{NAN, 0.5f, 0.5f}, lo, hi));
}
