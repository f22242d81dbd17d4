// Index arithmetic at the sizes vesph targets (10^8 particles and more): a connection row of
// particle id at id * stride passes 2^32 slots from 2^32 / 30 = 143M particles at 30 slots
// (16 boundary slots: from 2^28 = 268M). The stages run on a handful of particles whose
// ids are that large, the id-indexed tables in sparse mappings (only touched pages cost
// memory), against the same particles with ids 0 and 1.
#include <gtest/gtest.h>
#include <sys/mman.h>

#include <cstdint>
#include <cstring>
#include <vector>

#include "vesph/sim/setup.h"
#include "vesph/sim/stages.h"
#include "water_params.h"

using namespace vesph;

namespace {

// n zero-filled T of address space, backed by memory only where written.
template <class T>
class Sparse {
 public:
  explicit Sparse(size_t n) : bytes_(n * sizeof(T)) {
    void* p = mmap(nullptr, bytes_, PROT_READ | PROT_WRITE,
                   MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
    ptr_ = p == MAP_FAILED ? nullptr : static_cast<T*>(p);
  }
  ~Sparse() {
    if (ptr_) munmap(ptr_, bytes_);
  }
  Sparse(const Sparse&) = delete;
  Sparse& operator=(const Sparse&) = delete;
  T* data() const { return ptr_; }
  T& operator[](size_t i) const { return ptr_[i]; }

 private:
  size_t bytes_;
  T* ptr_;
};

// Sorted index 0: a wall particle (id n_fluid), 1 and 2: fluid particles ids a and a + 1,
// connected to each other (stretched: 8 mm apart, rest length 5 mm), both within the
// connection radius of the wall.
struct Connected {
  static constexpr uint32_t kStride = 30;
  uint32_t a;
  size_t n_ids;  // a + 2 fluid ids and the wall's
  SphParams p;
  Sparse<uint32_t> partner, bpartner;
  Sparse<float> rest, brest;
  Sparse<uint8_t> count, bcount;
  Sparse<uint16_t> best;
  Sparse<int32_t> index_of_id;
  std::vector<Vec4> pos, velrho, vstar, pos_out, velrho_out;
  std::vector<uint32_t> id;
  std::vector<float> volume;
  BoundaryLayout walls;

  explicit Connected(uint32_t first_id)
      : a(first_id),
        n_ids(size_t(first_id) + 3),
        p(water()),
        partner(n_ids * kStride),
        bpartner(n_ids * kMaxBoundaryConnections),
        rest(n_ids * kStride),
        brest(n_ids * kMaxBoundaryConnections),
        count(n_ids),
        bcount(n_ids),
        best(n_ids),
        index_of_id(n_ids) {
    p.gravity = Vec3{0.0f, 0.0f, 0.0f};
    p.materials[0] = Material{0.1f, 0.0f, 0.0f, 0.0f, 0.0f, 0};  // no XSPH: no grid search
    p.stick = 1;
    p.n_fluid = a + 2;
    p.box_min = Vec3{-0.1f, -0.1f, -0.1f};
    p.box_max = Vec3{0.1f, 0.1f, 0.1f};
    pos = {Vec4{0.0f, 0.0f, -0.01f, -1.0f}, Vec4{0.0f, 0.0f, 0.0f, 0.0f},
           Vec4{0.008f, 0.0f, 0.0f, 0.0f}};
    velrho = {Vec4{0.0f, 0.0f, 0.0f, 1000.0f}, Vec4{-0.1f, 0.0f, 0.0f, 1000.0f},
              Vec4{0.1f, 0.0f, 0.0f, 1000.0f}};
    vstar = velrho;
    pos_out.resize(3);
    velrho_out.resize(3);
    volume.assign(3, p.mass / 1000.0f);
    id = {a + 2, a, a + 1};
    InitialState init;  // the wall's cell offsets, as a backend builds them
    init.params = p;
    init.params.n_fluid = 0;
    init.pos = {pos[0]};
    init.grid = make_grid(p.box_min, p.box_max, 2.0f * p.h, 1);
    walls = sort_boundary(init);
  }
  bool mapped() const {
    return partner.data() && bpartner.data() && rest.data() && brest.data() && count.data() &&
           bcount.data() && best.data() && index_of_id.data();
  }

  StepViews views() {
    for (uint32_t i = 0; i < 3; ++i) index_of_id[id[i]] = static_cast<int32_t>(i);
    StepViews s{};
    s.n_total = 3;
    s.n_boundary = 1;
    s.n_active = 3;
    s.pos = pos.data();
    s.velrho = velrho.data();
    s.id = id.data();
    s.index_of_id = index_of_id.data();
    s.vstar = vstar.data();
    s.vstar_volume = volume.data();
    s.pos_out = pos_out.data();
    s.velrho_out = velrho_out.data();
    s.conn = ConnectionView{partner.data(), rest.data(), count.data(), kStride};
    s.bconn = BoundaryConnectionView{bpartner.data(), brest.data(), bcount.data(), best.data()};
    return s;
  }

  // The stick rebuild, then the second sweep of both fluid particles; their new velocities.
  std::vector<Vec4> step() {
    for (uint32_t k = 0; k < 2; ++k) {  // a and a + 1, each the other's only connection
      partner[size_t(a + k) * kStride] = a + 1 - k;
      rest[size_t(a + k) * kStride] = 0.005f;
      count[a + k] = 1;
    }
    const StepViews s = views();
    const GridGeometry geo = make_grid(p.box_min, p.box_max, 2.0f * p.h, 1);
    const StepGrids grids{GridView{geo, nullptr}, GridView{geo, walls.cell_start.data()}};
    const WendlandC2 k = WendlandC2::make(p.h);
    for (uint32_t i = 1; i < 3; ++i) rebuild_boundary_connections(i, p, grids, s);
    for (uint32_t i = 1; i < 3; ++i) correct_particle(i, p, k, grids, s, 1e-4f);
    return {velrho_out[1], velrho_out[2]};
  }
};

void expect_same(const std::vector<Vec4>& got, const std::vector<Vec4>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (size_t i = 0; i < got.size(); ++i)
    EXPECT_EQ(std::memcmp(&got[i], &want[i], sizeof(Vec4)), 0)
        << "particle " << i << ": v = (" << got[i].x << ", " << got[i].y << ", " << got[i].z
        << "), expected (" << want[i].x << ", " << want[i].y << ", " << want[i].z << ")";
}

}  // namespace

// Fluid rows past slot 2^32: ids from 2^32 / 30 + 1 (143M particles) at 30 slots.
TEST(Sizes, ConnectionRowsPastSlot2To32) {
  Connected small(0);
  const std::vector<Vec4> want = small.step();
  ASSERT_GT(std::abs(want[0].x - small.velrho[1].x), 1e-3f);  // the connection pulls
  Connected big(uint32_t((uint64_t(1) << 32) / Connected::kStride + 1));
  if (!big.mapped()) GTEST_SKIP() << "no 55 GB of address space";
  expect_same(big.step(), want);
}

// Boundary rows past slot 2^32: ids from 2^28 (268M particles) at 16 slots.
TEST(Sizes, BoundaryRowsPastSlot2To32) {
  Connected small(0);
  const std::vector<Vec4> want = small.step();
  ASSERT_EQ(small.bcount[0], 1);  // the wall is within the connection radius of both
  ASSERT_EQ(small.bcount[1], 1);
  Connected big(uint32_t(1) << 28);
  if (!big.mapped()) GTEST_SKIP() << "no 100 GB of address space";
  expect_same(big.step(), want);
  EXPECT_EQ(big.bpartner[size_t(big.a) * kMaxBoundaryConnections], big.a + 2);
  EXPECT_EQ(big.bpartner[0], 0u);  // the row a 32-bit slot wraps to
}

// The initial connections' grid on a domain whose step grid fits: a box 1400 dp wide with
// h = 4 dp and connections within 1.05 dp. Cells of the radius would be 1336^3 = 2.4e9 (over
// the 2e9 cells make_grid takes: refused, though the step grid of h-wide cells has 4.4e7);
// cells of h find the same connections.
TEST(Sizes, InitialConnectionsOnAHugeDomainWithASmallRadius) {
  const float dp = 0.01f;
  InitialState s;
  s.params = water(dp);
  SphParams& p = s.params;
  p.h = 4.0f * dp;
  p.connection_radius = 1.05f * dp;
  p.box_min = Vec3{0.0f, 0.0f, 0.0f};
  p.box_max = Vec3{1400.0f * dp, 1400.0f * dp, 1400.0f * dp};
  // Three particles on a line dp apart, and one far away alone.
  s.pos = {Vec4{0.5f, 0.5f, 0.5f, 0.0f}, Vec4{0.5f + dp, 0.5f, 0.5f, 0.0f},
           Vec4{0.5f + 2.0f * dp, 0.5f, 0.5f, 0.0f}, Vec4{12.0f, 12.0f, 12.0f, 0.0f}};
  p.n_fluid = static_cast<uint32_t>(s.pos.size());
  set_material_flags(p);
  ASSERT_NO_THROW(build_connections(s, p.connection_radius));
  ASSERT_EQ(s.conn_count.size(), 4u);
  EXPECT_EQ(s.conn_count[0], 1);
  EXPECT_EQ(s.conn_count[1], 2);
  EXPECT_EQ(s.conn_count[2], 1);
  EXPECT_EQ(s.conn_count[3], 0);
  EXPECT_EQ(s.conn_partner[size_t(1) * s.conn_stride], 0u);
  EXPECT_EQ(s.conn_partner[size_t(1) * s.conn_stride + 1], 2u);
  EXPECT_NEAR(s.conn_rest[0], dp, 1e-6f);
}

// A connection radius on a lattice shell (dp; 2 dp, the default h at h_factor 2): every
// inside particle of a block is connected to the whole shell, in every direction. With
// float32 positions away from the origin, the strict r^2 < radius^2 connected 47% of the
// nearest neighbours at radius dp, as the rounding fell.
TEST(Connections, WholeShellsAtTheRadius) {
  const float dp = 0.01f;
  for (const auto& [q, shell] : {std::pair{1.0f, 6u}, std::pair{2.0f, 32u}}) {
    InitialState s;
    s.params = water(dp);
    SphParams& p = s.params;
    p.h = 2.0f * dp;
    p.connection_radius = q * dp;
    p.box_min = Vec3{0.0f, 0.0f, 0.0f};
    p.box_max = Vec3{1.0f, 1.0f, 1.0f};
    const int n = 9;  // 9^3 particles from (0.3137, 0.2719, 0.4421): inexact float32 positions
    for (int k = 0; k < n; ++k)
      for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i)
          s.pos.push_back(Vec4{0.3137f + i * dp, 0.2719f + j * dp, 0.4421f + k * dp, 0.0f});
    p.n_fluid = static_cast<uint32_t>(s.pos.size());
    set_material_flags(p);
    build_connections(s, p.connection_radius);
    int inside = 0;
    for (int k = 2; k < n - 2; ++k)
      for (int j = 2; j < n - 2; ++j)
        for (int i = 2; i < n - 2; ++i) {
          const uint32_t id = static_cast<uint32_t>(i + n * (j + n * k));
          EXPECT_EQ(s.conn_count[id], shell) << "radius " << q << " dp, particle " << id;
          ++inside;
        }
    EXPECT_EQ(inside, 125);
    EXPECT_EQ(s.conn_stride, shell);
  }
}
