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
  CountingSort().sort(keys, 4, perm, start, 1, 10);  // offset by 10 stored before
  EXPECT_EQ(perm, (std::vector<uint32_t>{3, 1, 4, 0, 2, 6, 5}));
  EXPECT_EQ(start, (std::vector<uint32_t>{10, 11, 13, 13, 16, 17}));
}

// Threads count their own chunk's key range. Nearly sorted keys (the usual case: last
// step's order, a few particles a cell off), shuffled keys and keys with an empty key
// range all give the serial stable sort's permutation and offsets, on any thread count.
TEST(CountingSort, ThreadsAgreeWithStableSort) {
  std::mt19937 rng(7);
  const uint32_t n_keys = 50000;
  for (int kind = 0; kind < 3; ++kind) {
    std::vector<uint32_t> keys(200000);
    for (size_t i = 0; i < keys.size(); ++i) {
      const uint32_t sorted = static_cast<uint32_t>(uint64_t(i) * n_keys / keys.size());
      if (kind == 0) keys[i] = std::min<uint32_t>(n_keys, sorted + rng() % 3);
      if (kind == 1) keys[i] = rng() % (n_keys + 1);
      if (kind == 2) keys[i] = i < 100000 ? 17 : n_keys;  // two keys, removed ones last
    }
    std::vector<uint32_t> want(keys.size());
    for (uint32_t i = 0; i < want.size(); ++i) want[i] = i;
    std::stable_sort(want.begin(), want.end(),
                     [&](uint32_t x, uint32_t y) { return keys[x] < keys[y]; });
    for (int threads : {1, 2, 3, 8}) {
      std::vector<uint32_t> perm, start;
      CountingSort().sort(keys, n_keys, perm, start, threads, 5);
      ASSERT_EQ(perm, want) << "kind " << kind << " threads " << threads;
      ASSERT_EQ(start.size(), n_keys + 2u);
      for (uint32_t k = 0; k <= n_keys; ++k) {
        const auto first = std::lower_bound(
            want.begin(), want.end(), k, [&](uint32_t i, uint32_t key) { return keys[i] < key; });
        ASSERT_EQ(start[k], 5u + (first - want.begin())) << "key " << k;
      }
      ASSERT_EQ(start[n_keys + 1], 5u + keys.size());
    }
    // Asked for 4 threads inside a parallel region (nesting off): OpenMP gives a team of
    // one, and the chunks must follow the team it gave.
    std::vector<uint32_t> perm, start;
#pragma omp parallel num_threads(2)
    {
#pragma omp single
      CountingSort().sort(keys, n_keys, perm, start, 4, 5);
    }
    ASSERT_EQ(perm, want) << "kind " << kind << " in a parallel region";
  }
}

// Every reach, with and without row clipping, over points in the box, on its faces and
// beyond the grid (clamped into edge cells, as a rank's ghosts are): the neighbours are the
// brute-force set, visited in ascending sorted order (the order every backend sums in).
// soa: the candidate test reads x, y, z arrays (the CPU backend's default; with AVX-512VL
// the mask-register compares), n points (dense enough for rows of several 32-chunks).
void check_against_brute_force(int reach, bool clip, bool outside, bool soa = false, int n = 4000) {
  std::mt19937 rng(7 + reach);
  const Vec3 lo{0.0f, 0.0f, 0.0f}, hi{0.3f, 0.2f, 0.25f};
  const float pad = outside ? 0.08f : 0.0f;
  std::uniform_real_distribution<float> ux(lo.x - pad, hi.x + pad), uy(lo.y - pad, hi.y + pad),
      uz(lo.z - pad, hi.z + pad);
  std::vector<Vec4> pts;
  for (int i = 0; i < n; ++i) pts.push_back(Vec4{ux(rng), uy(rng), uz(rng), 0.0f});
  // Points exactly on the box faces and corners.
  pts.push_back(Vec4{lo.x, lo.y, lo.z, 0.0f});
  pts.push_back(Vec4{hi.x, hi.y, hi.z, 0.0f});
  pts.push_back(Vec4{hi.x, lo.y, 0.1f, 0.0f});
  pts.push_back(Vec4{0.15f, hi.y, lo.z, 0.0f});
  const float radius = 0.03f;
  GridGeometry geo = make_grid(lo, hi, radius, reach);
  geo.clip = clip ? 1 : 0;
  std::vector<uint32_t> keys(pts.size()), perm, start;
  for (size_t i = 0; i < pts.size(); ++i) {
    int cx, cy, cz;
    geo.cell_of(xyz(pts[i]), &cx, &cy, &cz);
    keys[i] = geo.index(cx, cy, cz);
  }
  CountingSort().sort(keys, geo.n_cells(), perm, start);
  std::vector<Vec4> sorted(pts.size());
  for (size_t s = 0; s < pts.size(); ++s) sorted[s] = pts[perm[s]];
  GridView grid{geo, start.data()};
  std::vector<float> coords;
  if (soa) {
    const size_t m = sorted.size();
    coords.resize(3 * m);
    for (size_t s = 0; s < m; ++s) {
      coords[s] = sorted[s].x;
      coords[m + s] = sorted[s].y;
      coords[2 * m + s] = sorted[s].z;
    }
    grid.soa = coords.data();
    grid.soa_n = static_cast<uint32_t>(m);
  }
  size_t checked = 0;
  for (uint32_t s = 0; s < sorted.size(); ++s) {
    std::vector<uint32_t> got, want;
    grid.for_each_neighbor(s, xyz(sorted[s]), sorted.data(), radius * radius,
                           [&](uint32_t j, const Vec4&, const Vec3&, float) { got.push_back(j); });
    for (uint32_t j = 0; j < sorted.size(); ++j)
      if (j != s && norm2(xyz(sorted[s]) - xyz(sorted[j])) < radius * radius) want.push_back(j);
    ASSERT_EQ(got, want) << "particle " << s << " reach " << reach << " clip " << clip << " soa "
                         << soa;
    checked += want.size();
#if defined(VESPH_SIMD8)
    if (soa) {  // collect(): the same list at once; a short row: counted, nothing written past it
      const uint32_t n_want = static_cast<uint32_t>(want.size());
      for (uint32_t cap : {n_want + 40, n_want, n_want / 2}) {
        std::vector<uint32_t> row(cap + 16, 0xFFFFFFFFu);
        const uint32_t n_got = grid.collect(s, xyz(sorted[s]), radius * radius, row.data(), cap);
        ASSERT_EQ(n_got, n_want) << "particle " << s << " cap " << cap;
        if (cap >= n_want)
          ASSERT_EQ(std::vector<uint32_t>(row.begin(), row.begin() + n_want), want)
              << "particle " << s;
        for (uint32_t c = cap; c < cap + 16; ++c) ASSERT_EQ(row[c], 0xFFFFFFFFu) << "past the row";
      }
    }
#endif
  }
  EXPECT_GT(checked, 5000u);
  // Rows of more than one 32-chunk, so chunk ends and tails are met (at reach 3 the cells
  // hold about one point each: rows stay short).
  if (soa && n > 4000 && reach <= 2) {
    size_t longest_row = 0;
    for (uint32_t c = 0; c + 2 * reach + 1 < start.size(); ++c)
      longest_row = std::max<size_t>(longest_row, start[c + 2 * reach + 1] - start[c]);
    EXPECT_GT(longest_row, 32u);
  }
}

TEST(CellGrid, NeighboursEqualBruteForce) {
  for (int reach = 1; reach <= 3; ++reach)
    for (bool clip : {false, true}) check_against_brute_force(reach, clip, false);
}

// The coordinate arrays' candidate test (AVX-512VL masks where the build has them, the
// portable loop elsewhere), dense enough that rows span several chunks of 32 candidates
// and end in partial vectors (reach 1 and 2). With row clipping too (VESPH_GRID_CLIP=1; off
// by default, the CPU searching at reach 2): collect() finds its rows apart from
// for_each_row and must find the same.
TEST(CellGrid, CoordinateArraysEqualBruteForce) {
  for (int reach = 1; reach <= 3; ++reach)
    for (bool clip : {false, true}) {
      check_against_brute_force(reach, clip, true, true, 4000);
      check_against_brute_force(reach, clip, false, true, 16000);
    }
}

TEST(CellGrid, ClampedParticlesBeyondTheGrid) {
  for (int reach = 1; reach <= 3; ++reach)
    for (bool clip : {false, true}) check_against_brute_force(reach, clip, true);
}

TEST(CellGrid, InsideBoxRejectsNaN) {
  const Vec3 lo{0, 0, 0}, hi{1, 1, 1};
  EXPECT_TRUE(inside_box(Vec3{0.5f, 0.5f, 1.0f}, lo, hi));
  EXPECT_FALSE(inside_box(Vec3{0.5f, 1.01f, 0.5f}, lo, hi));
  EXPECT_FALSE(inside_box(Vec3{NAN, 0.5f, 0.5f}, lo, hi));
}

// The boundary grid's near flags only skip queries that would find nothing: every fluid
// point's boundary neighbours through the flagged grid equal a brute-force search.
TEST(CellGrid, BoundaryNearFlagsSkipOnlyEmptyQueries) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.0f, 0.4f), wall(0.0f, 0.02f);
  InitialState init;
  const uint32_t nf = 3000, nb = 1500;
  for (uint32_t i = 0; i < nf; ++i) init.pos.push_back(Vec4{u(rng), u(rng), u(rng), 0.0f});
  for (uint32_t b = 0; b < nb; ++b) init.pos.push_back(Vec4{u(rng), u(rng), wall(rng), -1.0f});
  init.params.n_fluid = nf;
  const float radius = 0.03f;
  for (int reach = 1; reach <= 3; ++reach) {
    init.grid = make_grid(Vec3{0, 0, 0}, Vec3{0.4f, 0.4f, 0.4f}, radius, reach);
    const BoundaryLayout layout = sort_boundary(init);
    std::vector<Vec4> sorted(nb);
    for (uint32_t s = 0; s < nb; ++s) sorted[s] = init.pos[layout.order[s]];
    const GridView grid{init.grid, layout.cell_start.data(), layout.near.data()};
    size_t skipped = 0, found = 0;
    for (uint32_t i = 0; i < nf; ++i) {
      const Vec3 x = xyz(init.pos[i]);
      std::vector<uint32_t> got, want;
      grid.for_each_neighbor(
          nb, x, sorted.data(), radius * radius,
          [&](uint32_t j, const Vec4&, const Vec3&, float) { got.push_back(j); });
      for (uint32_t j = 0; j < nb; ++j)
        if (norm2(x - xyz(sorted[j])) < radius * radius) want.push_back(j);
      ASSERT_EQ(got, want) << "fluid point " << i << " reach " << reach;
      int cx, cy, cz;
      init.grid.cell_of(x, &cx, &cy, &cz);
      skipped += layout.near[init.grid.index(cx, cy, cz)] ? 0 : 1;
      found += want.size();
    }
    EXPECT_GT(skipped, nf / 2);  // most of the fluid is far from the wall layer
    EXPECT_GT(found, 1000u);
  }
}

// Two points just under the radius apart must land within reach of each other: with cells
// exactly radius / reach wide, cell_of's rounding put this pair two cells apart at reach 1.
TEST(CellGrid, RoundingAtTheRadiusKeepsPairsWithinReach) {
  const GridGeometry g = make_grid(Vec3{0, 0, 0}, Vec3{0.1f, 0.1f, 0.1f}, 0.004f, 1);
  const Vec3 a{0.05f, 0.00800000038f, 0.05f}, b{0.05f, 0.0120000001f, 0.05f};
  ASSERT_LT(norm2(a - b), 0.004f * 0.004f);
  int ax, ay, az, bx, by, bz;
  g.cell_of(a, &ax, &ay, &az);
  g.cell_of(b, &bx, &by, &bz);
  EXPECT_LE(by - ay, 1);
}

// The CUDA sweeps' occupancy rule picks the variant measured faster for each case: 8 at
// Table 1's 100k and on the Verlet sweep, 10 for the two-sweep step from 300k fluid.
TEST(SweepOccupancy, RuleFollowsTheMeasurements) {
  EXPECT_EQ(sweep_min_blocks_rule(100035, 0), 8);
  EXPECT_EQ(sweep_min_blocks_rule(299999, 0), 8);
  EXPECT_EQ(sweep_min_blocks_rule(300063, 0), 10);
  EXPECT_EQ(sweep_min_blocks_rule(1000020, 0), 10);
  EXPECT_EQ(sweep_min_blocks_rule(819975, 1), 8);  // the Verlet peer dam break
  EXPECT_EQ(sweep_min_blocks_rule(100000000, 1), 8);
}
