// CPU backend: an OpenMP executor of the shared stages (sim/stages.h). Every sweep writes
// only particle i, and the sort is a stable counting sort, so results do not depend on
// the number of threads.
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <memory>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "cpu/counting_sort.h"
#include "cpu/fluid_lanes.h"
#include "cpu/huge_pages.h"
#include "vesph/sim/backend.h"
#include "vesph/sim/moving_sort.h"
#include "vesph/sim/setup.h"
#include "vesph/sim/stages.h"

namespace vesph {
namespace {

// The neighbour lists: sweep 1 records each fluid particle's fluid neighbours, sweep 2
// and merging replay them instead of searching the grid again. A row holds an index per
// neighbour (1.5x the neighbours at rest, 4/3 pi (2h / dp)^3, plus 16: ~750 B per
// particle at h = 1.5 dp), or with VESPH_CPU_HIT_MASKS=1 the search's hit masks (a 32-bit
// word per chunk of up to 32 candidates of a grid row: rows x ceil(2 x the candidates of
// a row at rest / 32) + 16 words, ~260 B), replayed over the same grid rows: the same
// neighbours in the same order, a third of the memory traffic, more work per row (on two
// cores 4-7% slower; whether it pays where memory bounds the step, 16 cores at 1M, is
// the device script's `cpumasks` stage). Rows that overflow fall back to searching the
// grid. VESPH_CPU_NEIGHBOR_LIST=0 searches in both sweeps (the lists' A/B knob); a value
// N > 1 sets the row length (tests use a short one to exercise the overflow path).
bool hit_masks_setting() {
  const char* e = std::getenv("VESPH_CPU_HIT_MASKS");
  return e && e[0] == '1';
}

uint32_t neighbor_list_cap(const SphParams& p, const GridGeometry& geo, bool hit_masks) {
  uint32_t mask_words = 0;  // 0: the index lists' default row length
  if (hit_masks) {
    const double side = double(geo.cell) / double(p.dp);  // cells are cubes
    const double row_at_rest = (2.0 * geo.reach + 1.0) * side * side * side;
    const double rows = (2.0 * geo.reach + 1.0) * (2.0 * geo.reach + 1.0);
    mask_words =
        static_cast<uint32_t>(std::min(65000.0, rows * std::ceil(2.0 * row_at_rest / 32.0) + 16.0));
  }
  const uint32_t cap = neighbor_list_cap_setting(p, "VESPH_CPU_NEIGHBOR_LIST", true, mask_words);
  // A speed-up, not a need: off when the lists would take over half the memory available
  // now (available, not installed: ranks sharing a node each see what the others left).
  const long pages = sysconf(_SC_AVPHYS_PAGES), page = sysconf(_SC_PAGE_SIZE);
  const double list_bytes = double(neighbor_list_bytes(p, cap));
  if (pages > 0 && page > 0 && list_bytes > 0.5 * double(pages) * double(page)) return 0;
  return cap;
}

// fn(i) for i in [0, n) on `threads` threads. Which thread runs i never changes a result:
// every i writes only its own outputs.
template <class Fn>
void parallel_for(int threads, uint32_t n, Fn&& fn) {
#pragma omp parallel for schedule(dynamic, 512) num_threads(threads)
  for (int64_t i = 0; i < static_cast<int64_t>(n); ++i) fn(static_cast<uint32_t>(i));
}

// fn(i0, m) for the blocks [i0, i0 + m) of 8 particles covering [0, n) (m < 8 only for the
// last), on `threads` threads: the CPU's 8-lane sweeps (fluid_lanes.h).
template <class Fn>
void parallel_for_blocks8(int threads, uint32_t n, Fn&& fn) {
  const int64_t blocks = (int64_t(n) + 7) / 8;
#pragma omp parallel for schedule(dynamic, 64) num_threads(threads)
  for (int64_t b = 0; b < blocks; ++b) {
    const uint32_t i0 = static_cast<uint32_t>(b) * 8;
    fn(i0, n - i0 < 8 ? n - i0 : 8u);
  }
}

#if defined(VESPH_CPU_LANES)
// Whether sorted particle i takes a lane: fluid in the run (walls and removed particles
// take the one-particle path).
bool lane_particle(uint32_t i, const StepViews& v) {
  return i >= v.n_boundary && i < v.n_active && is_fluid(v.pos[i]);
}
#endif

// Wall time per stage of the step, summed over steps (Backend::stage_times): a lap ends a
// stage that ran (one steady-clock read, ~20 ns, between stages that take milliseconds);
// stages that did not run since the last take are left out.
class StageClock {
 public:
  enum Stage {
    kSort,
    kReorder,
    kWalls,
    kBodies,
    kSweep1,
    kStick,
    kMinBound,
    kSweep2,
    kMerge,
    kCount
  };
  void start() { t_ = std::chrono::steady_clock::now(); }
  void lap(Stage s) {
    const auto now = std::chrono::steady_clock::now();
    ms_[s] += std::chrono::duration<double, std::milli>(now - t_).count();
    ran_[s] = true;
    t_ = now;
  }
  std::vector<std::pair<std::string, double>> take() {
    static constexpr const char* kNames[kCount] = {"bin + sort",
                                                   "reorder",
                                                   "walls from the fluid",
                                                   "floating bodies",
                                                   "sweep 1 (density, forces)",
                                                   "boundary connections",
                                                   "step bound",
                                                   "sweep 2 (XSPH, connections, positions)",
                                                   "merging"};
    std::vector<std::pair<std::string, double>> out;
    for (int s = 0; s < kCount; ++s)
      if (ran_[s]) out.emplace_back(kNames[s], ms_[s]);
    ms_ = {};
    ran_ = {};
    return out;
  }

 private:
  std::chrono::steady_clock::time_point t_;
  std::array<double, kCount> ms_{};
  std::array<bool, kCount> ran_{};
};

class CpuBackend final : public Backend {
 public:
  CpuBackend(const InitialState& init, int threads) : init_(init) {
    init_.grid.clip = grid_clip_setting(0);
#ifdef _OPENMP
    threads_ = threads > 0 ? threads : omp_get_max_threads();
#else
    (void)threads;
    threads_ = 1;
#endif
    const uint32_t n = init.n_total();
    n_boundary_ = n - init.params.n_fluid;
    BoundaryLayout layout = sort_boundary(init);
    boundary_start_ = std::move(layout.cell_start);
    boundary_near_ = std::move(layout.near);
    static_near_ = std::move(layout.static_near);
    moving_ = !init.bodies.empty();
    floating_ = any_floating(init.bodies);
    initial_layout(init, layout, ids_, state_pos_, state_velrho_,
                   init.params.verlet ? &state_prev_ : nullptr);
    pos_.resize(n);
    velrho_.resize(n);
    if (init.params.verlet) prev_.resize(n);
    ids_tmp_.resize(n);
    if (!init.params.verlet) {  // v* and its m / rho feed the second sweep, which Verlet has not
      vstar_.resize(n);
      vstar_volume_.resize(n);
    }
    p_over_rho2_.resize(n);
    if (walls_carry_noslip_velocity(init.params)) wall_v_.resize(n_boundary_);
    if (init.params.merging) {
      free_slots_.assign(n, 0);
      wanted_.assign(n, -1);
      near_connected_.assign(n, 0);
      merge_near_.assign(init.params.n_fluid, 0);
    }
    dt_bound_.resize(n);
    if (env_switch_on("VESPH_CPU_SOA")) soa_.resize(3 * size_t(n));
    soa_masks_ = env_switch_on("VESPH_CPU_AVX512");
    collect_hits_ = env_switch_on("VESPH_CPU_COLLECT");
    lanes_ = env_switch_on("VESPH_CPU_LANES");
    if (pred_by_id_setting(init)) pred_by_id_.resize(init.params.n_fluid);
    keys_.resize(init.params.n_fluid);
    // The second sweep replays the first sweep's fluid neighbours (XSPH) instead of
    // searching again: about a quarter of the candidates a search tests are neighbours.
    hit_masks_ = hit_masks_setting();
    nlist_cap_ = neighbor_list_cap(init.params, init_.grid, hit_masks_);
    scratch_cap_ = neighbor_row_length(init.params);
    if (nlist_cap_ > 0) {
      // Not zero-filled: every row is written before it is read, and the first sweep's
      // threads touch the pages (a serial fill cost ~65 ms at 268k particles, paid on
      // every step by a decomposed run's rank-local solver).
      nlist_index_ = make_huge_array<uint32_t>(size_t(init.params.n_fluid) * nlist_cap_);
      nlist_count_.reset(new uint16_t[init.params.n_fluid]);
    }
    index_of_id_.assign(n, -1);
    for (uint32_t i = 0; i < n; ++i) index_of_id_[ids_[i]] = static_cast<int32_t>(i);
    if (moving_) start_moving_order();
    const uint32_t n_fluid = init.params.n_fluid;
    if (init.params.stick) {
      bpartner_.assign(size_t(n_fluid) * kMaxBoundaryConnections, 0u);
      brest_.assign(size_t(n_fluid) * kMaxBoundaryConnections, 0.0f);
      bcount_.assign(n_fluid, 0);
      bbest_.assign(n_fluid, 0);
    }
    kernel_ = WendlandC2::make(init.params.h);
    st_.dt = initial_time_step(init.params, init.time_step);
    st_.step = init.first_step;
    st_.time = init.first_time;
    st_.n_active = n;
  }

  std::string name() const override { return "cpu"; }
  std::string device() const override {
    return std::to_string(threads_) + " OpenMP thread" + (threads_ == 1 ? "" : "s");
  }

  void advance(double t_stop, int64_t max_steps) override {
    for (int64_t s = 0; s < max_steps && st_.time < t_stop; ++s) step();
  }

  std::vector<double> timed_steps(int n) override {
    std::vector<double> ms(std::max(n, 0));
    for (auto& m : ms) {
      const auto t0 = std::chrono::steady_clock::now();
      step();
      m = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    }
    return ms;
  }

  StepState state() override { return st_; }
  void set_time_step(double dt) override { st_.dt = dt; }

  Snapshot snapshot() override {
    const uint32_t n = init_.n_total();
    Snapshot out;
    out.pos.resize(n);
    out.velrho.resize(n);
    out.active.assign(n, 0);
    // The state lives in state_* in the order of ids_ (the last step's sort).
    for (uint32_t i = 0; i < n; ++i) {
      const uint32_t id = ids_[i];
      out.pos[id] = state_pos_[i];
      out.velrho[id] = state_velrho_[i];
      out.active[id] = i < st_.n_active ? 1 : 0;
    }
    return out;
  }

  ConnectionStats connection_stats() override {
    return count_connections(init_, index_of_id_, st_.n_active, state_pos_, init_.conn_partner,
                             init_.conn_rest, init_.conn_count, bcount_);
  }

  BackendState save_state() override {
    return BackendState{st_,
                        ids_,
                        state_pos_,
                        state_velrho_,
                        init_.conn_partner,
                        init_.conn_rest,
                        init_.conn_count,
                        bpartner_,
                        brest_,
                        bcount_,
                        bbest_,
                        state_prev_,
                        vesph::floating_states(init_.bodies)};
  }

  void load_state(const BackendState& s) override {
    check_state(init_, s);
    st_ = s.step;
    ids_ = s.ids;
    state_pos_ = s.pos;
    state_velrho_ = s.velrho;
    init_.conn_partner = s.conn_partner;
    init_.conn_rest = s.conn_rest;
    init_.conn_count = s.conn_count;
    bpartner_ = s.bpartner;
    brest_ = s.brest;
    bcount_ = s.bcount;
    bbest_ = s.bbest;
    if (init_.params.verlet) state_prev_ = s.prev;  // check_state: present and sized
    load_floating_states(s.floating, &init_.bodies);
    for (uint32_t i = 0; i < ids_.size(); ++i) index_of_id_[ids_[i]] = static_cast<int32_t>(i);
    if (moving_) start_moving_order();
  }

  std::vector<std::pair<std::string, double>> stage_times() override { return clock_.take(); }

  std::vector<double> floating_states() override { return vesph::floating_states(init_.bodies); }

  std::size_t bytes_allocated() const override {
    auto b = [](const auto& v) { return v.capacity() * sizeof(v[0]); };
    return b(state_pos_) + b(state_velrho_) + b(ids_) + b(pos_) + b(velrho_) + b(ids_tmp_) +
           b(vstar_) + b(vstar_volume_) + b(free_slots_) + b(wanted_) + b(near_connected_) +
           b(dt_bound_) + b(p_over_rho2_) + b(keys_) + b(index_of_id_) + b(perm_) +
           b(fluid_start_) + b(pred_by_id_) + b(init_.conn_partner) + b(init_.conn_rest) +
           b(init_.conn_count) + b(bpartner_) + b(brest_) + b(bcount_) + b(bbest_) +
           b(boundary_start_) + b(boundary_near_) + b(static_near_) + b(mkey_) + b(mperm_) +
           b(mkey_sorted_) + b(mid_new_) + b(bperm_) + b(msort_.skey) + b(msort_.sid) +
           b(msort_.sstart) + b(msort_.mid) + b(init_.body_ref) +
           neighbor_list_bytes(init_.params, nlist_cap_) + b(merge_near_) + b(soa_) +
           b(state_prev_) + b(prev_) + b(wall_v_);
  }

 private:
  void step() {
    const SphParams& p = init_.params;
    const GridGeometry& geo = init_.grid;
    const uint32_t n = init_.n_total();
    const float dt = static_cast<float>(st_.dt);

    // 1. Bin the fluid by cell and reorder every array: boundary first (in a fixed order
    // unless a body moves: then the moving particles sorted and merged into it).
    const uint32_t nb = n_boundary_;
    clock_.start();
    if (moving_) sort_moving_boundary();
    parallel_for(threads_, n - nb,
                 [&](uint32_t f) { keys_[f] = cell_key(p, geo, state_pos_[nb + f]); });
    sorter_.sort(keys_, geo.n_cells(), perm_, fluid_start_, threads_, nb);
    clock_.lap(StageClock::kSort);
    parallel_for(threads_, n, [&](uint32_t i) {
      const uint32_t from = i < nb ? (moving_ ? bperm_[i] : i) : nb + perm_[i - nb];
      pos_[i] = state_pos_[from];
      if (!soa_.empty()) {
        soa_[i] = pos_[i].x;
        soa_[n + i] = pos_[i].y;
        soa_[2 * size_t(n) + i] = pos_[i].z;
      }
      velrho_[i] = state_velrho_[from];
      if (!prev_.empty()) prev_[i] = state_prev_[from];
      p_over_rho2_[i] = pressure_over_rho2(p, velrho_[i].w);
      ids_tmp_[i] = ids_[from];
      index_of_id_[ids_[from]] = static_cast<int32_t>(i);
    });
    ids_.swap(ids_tmp_);
    st_.n_active = fluid_start_[geo.n_cells()];
    clock_.lap(StageClock::kReorder);

    StepViews v;
    v.n_total = n;
    v.n_boundary = nb;
    v.n_active = st_.n_active;
    v.pos = pos_.data();
    v.velrho = velrho_.data();
    v.id = ids_.data();
    v.p_over_rho2 = p_over_rho2_.data();
    v.index_of_id = index_of_id_.data();
    v.vstar = vstar_.data();
    v.vstar_volume = vstar_volume_.data();
    v.dt_bound = dt_bound_.data();
    v.pred_by_id = pred_by_id_.empty() ? nullptr : pred_by_id_.data();
    v.pos_out = state_pos_.data();
    v.velrho_out = state_velrho_.data();
    if (p.verlet) {
      v.prev = prev_.data();
      v.prev_out = state_prev_.data();
      v.verlet_euler = verlet_euler_step(p, st_.step);
    }
    if (moving_) {
      v.bodies = init_.bodies.data();
      v.body_ref = init_.body_ref.data();
    }
    v.time_next = st_.time + st_.dt;
    v.conn = ConnectionView{init_.conn_partner.data(), init_.conn_rest.data(),
                            init_.conn_count.empty() ? nullptr : init_.conn_count.data(),
                            init_.conn_stride};
    v.bconn =
        BoundaryConnectionView{bpartner_.data(), brest_.data(), bcount_.data(), bbest_.data()};
    v.merge =
        MergeView{free_slots_.data(), wanted_.data(), near_connected_.data(), merge_near_.data()};
    StepGrids grids{GridView{geo, fluid_start_.data()},
                    GridView{geo, boundary_start_.data(), boundary_near_.data()}};
    if (!soa_.empty()) {
      grids.fluid.soa = grids.boundary.soa = soa_.data();
      grids.fluid.soa_n = grids.boundary.soa_n = n;
      grids.fluid.soa_masks = grids.boundary.soa_masks = soa_masks_;
      grids.fluid.collect_hits = collect_hits_;
    }
    if (p.wall_extrapolated) {  // 1b. the walls from the fluid around them (Adami et al.)
      if (!wall_v_.empty()) v.wall_v = wall_v_.data();
      const double t = st_.time;
      parallel_for(threads_, nb, [&](uint32_t i) {
        update_wall(i, p, kernel_, grids.fluid, v, t, velrho_.data(), p_over_rho2_.data());
      });
      clock_.lap(StageClock::kWalls);
    }
    if (floating_) {  // 1c. the floating bodies moved by the forces on their particles
      advance_floating_bodies(p, grids, v, st_.dt);
      clock_.lap(StageClock::kBodies);
    }
    float min_bound;
    if (nlist_cap_ > 0) {
      v.nlist = NeighborListView{nlist_index_.get(), nlist_count_.get(), nlist_cap_, nlist_cap_, 1,
                                 hit_masks_,         kernel_.support2};
      min_bound = sweeps<true>(p, grids, v, dt);
    } else {
      min_bound = sweeps<false>(p, grids, v, dt);
    }

    st_.time += st_.dt;
    st_.step += 1;
    st_.dt = next_time_step(init_.params, init_.time_step, min_bound);
  }

  // Stage 1c: each floating body's particles' forces (stages.h, floating_force), summed
  // into its load in the moving particles' order, then the body advanced over dt.
  void advance_floating_bodies(const SphParams& p, const StepGrids& grids, const StepViews& v,
                               double dt) {
    const uint32_t nf = p.n_fluid;
    const uint32_t nm = static_cast<uint32_t>(msort_.mid.size());
    const uint32_t* mid = msort_.mid.data();
    floating_force_.resize(nm);
    floating_couple_.resize(nm);
    parallel_for(threads_, nm, [&](uint32_t k) {
      const uint32_t i = static_cast<uint32_t>(index_of_id_[nf + mid[k]]);
      floating_couple_[k] = Vec3{0.0f, 0.0f, 0.0f};
      floating_force_[k] = init_.bodies[body_of(pos_[i]) - 1].floating
                               ? floating_force(i, p, kernel_, grids, v, &floating_couple_[k])
                               : Vec3{0.0f, 0.0f, 0.0f};
    });
    std::vector<BodyLoad> loads(init_.bodies.size());
    for (uint32_t k = 0; k < nm; ++k) {
      const Vec4 pos = pos_[index_of_id_[nf + mid[k]]];
      const int b = body_of(pos) - 1;
      if (init_.bodies[b].floating) {
        add_body_load(&loads[b], xyz(pos), floating_center(init_.bodies[b]), floating_force_[k]);
        add_body_couple(&loads[b], floating_couple_[k]);
      }
    }
    for (size_t b = 0; b < loads.size(); ++b)
      if (init_.bodies[b].floating) advance_floating(&init_.bodies[b], loads[b], p.gravity, dt);
  }

  // Stage 3c (stick on): each floating body's pulling stuck connections counted (their
  // shares in stuck_pull), then the momentum they take from the fluid this step summed in
  // the sorted order and given to the body (apply_stuck_impulse), before stage 4-5 places its
  // particles.
  void pull_floating_bodies(const SphParams& p, const StepViews& v, float dt) {
    std::vector<uint32_t> count(init_.bodies.size(), 0);
    for (uint32_t i = v.n_boundary; i < v.n_active; ++i)
      count_floating_pulls(i, p, v, dt, [&](int body) { ++count[body - 1]; });
    for (size_t b = 0; b < count.size(); ++b) init_.bodies[b].stuck = float(count[b]);
    std::vector<BodyLoad> pull(init_.bodies.size());
    for (uint32_t i = v.n_boundary; i < v.n_active; ++i)
      stuck_momenta(i, p, v, dt, [&](int body, const Vec3& j, const Vec3& h) {
        BodyLoad& l = pull[body - 1];
        const double jd[3] = {j.x, j.y, j.z}, hd[3] = {h.x, h.y, h.z};
        for (int a = 0; a < 3; ++a) {
          l.f[a] += jd[a];
          l.t[a] += hd[a];
        }
      });
    for (size_t b = 0; b < count.size(); ++b)
      if (count[b] > 0) apply_stuck_impulse(&init_.bodies[b], pull[b], st_.dt);
  }

  // The moving particles' order (moving_sort.h) from the state's, at the start and after a
  // load_state.
  void start_moving_order() {
    msort_ = moving_sort_tables(init_, ids_);
    const size_t nm = msort_.mid.size();
    mkey_.resize(nm);
    mperm_.resize(nm);
    mkey_sorted_.resize(nm);
    mid_new_.resize(nm);
    bperm_.resize(n_boundary_);
  }

  // Step 1 with moving bodies: the boundary's order this step (bperm_, the state index each
  // sorted index takes), its cell starts and near flags (moving_sort.h).
  void sort_moving_boundary() {
    const GridGeometry& geo = init_.grid;
    const uint32_t nf = init_.params.n_fluid;
    const uint32_t nm = static_cast<uint32_t>(msort_.mid.size());
    const uint32_t ns = static_cast<uint32_t>(msort_.sid.size());
    const uint32_t* mid = msort_.mid.data();
    parallel_for(threads_, nm, [&](uint32_t k) {
      mkey_[k] = boundary_cell_key(geo, state_pos_[index_of_id_[nf + mid[k]]]);
    });
    std::iota(mperm_.begin(), mperm_.end(), 0u);
    std::stable_sort(mperm_.begin(), mperm_.end(),
                     [&](uint32_t a, uint32_t b) { return mkey_[a] < mkey_[b]; });
    for (uint32_t j = 0; j < nm; ++j) {
      mkey_sorted_[j] = mkey_[mperm_[j]];
      mid_new_[j] = mid[mperm_[j]];
    }
    const uint32_t* skey = msort_.skey.data();
    parallel_for(threads_, ns, [&](uint32_t a) {
      bperm_[merged_static_position(a, skey, mkey_sorted_.data(), nm)] =
          static_cast<uint32_t>(index_of_id_[nf + msort_.sid[a]]);
    });
    parallel_for(threads_, nm, [&](uint32_t j) {
      bperm_[merged_moving_position(j, mkey_sorted_.data(), skey, ns)] =
          static_cast<uint32_t>(index_of_id_[nf + mid_new_[j]]);
    });
    parallel_for(threads_, geo.n_cells() + 2, [&](uint32_t c) {
      boundary_start_[c] = merged_cell_start(c, msort_.sstart.data(), mkey_sorted_.data(), nm);
    });
    // Near flags: the static walls', and every cell a body's box at this time reaches.
    const int n_bodies = static_cast<int>(init_.bodies.size());
    CellBox boxes[kMaxBodies];
    for (int k = 0; k < n_bodies; ++k)
      boxes[k] = body_cell_box(init_.bodies[k], msort_.box_lo[k], msort_.box_hi[k], st_.time, geo);
    parallel_for(threads_, geo.n_cells(), [&](uint32_t c) {
      boundary_near_[c] = moving_near(c, static_near_.data(), boxes, n_bodies, geo);
    });
    msort_.mid.swap(mid_new_);
  }

  // Stage 2-3 over every particle. With the 8-lane search (simd8.h), blocks of 8: their
  // lists collected first (into the index lists, or scratch rows), then their fluid pairs
  // in 8 lanes (fluid_lanes.h), then each particle's boundary pairs and the rest of the
  // stage from those sums.
  template <bool kLists, bool kCountNear, bool kVerlet>
  void sweep1(const SphParams& p, const StepGrids& grids, const StepViews& v, float dt) {
    const uint32_t n = init_.n_total();
#if defined(VESPH_CPU_LANES)
    // Without lists (the Verlet step keeps none: one sweep), each thread collects into 8
    // scratch rows of the lists' default length.
    if (lanes_ && (!kLists || !v.nlist.hit_masks) && grids.fluid.collects()) {
      const uint32_t cap = kLists ? v.nlist.cap : scratch_cap_;
      parallel_for_blocks8(threads_, n, [&](uint32_t i0, uint32_t m) {
        thread_local std::vector<uint32_t> scratch;
        if (!kLists && scratch.size() < 8 * size_t(cap)) scratch.resize(8 * size_t(cap));
        auto row_of = [&](uint32_t i) VESPH_LAMBDA_INLINE {
          return kLists ? v.nlist.index + size_t(i - v.n_boundary) * v.nlist.row_stride
                        : scratch.data() + size_t(i - i0) * cap;
        };
        uint32_t listed[8] = {};
        FluidSums sums[8];
        uint32_t lanes = 0;
        for (uint32_t l = 0; l < m; ++l) {
          const uint32_t i = i0 + l;
          if (!lane_particle(i, v)) continue;
          listed[l] = grids.fluid.collect(i, xyz(v.pos[i]), kernel_.support2, row_of(i), cap);
          if (listed[l] <= cap) lanes |= 1u << l;
        }
        if (lanes) {
          const uint32_t first = static_cast<uint32_t>(__builtin_ctz(lanes));
          const BlockRows rows{row_of(i0 + first), kLists ? v.nlist.row_stride : cap};
          fluid_sums8<kCountNear>(i0, lanes, listed, rows, p, kernel_, v, sums);
        }
        for (uint32_t l = 0; l < m; ++l)
          interact_particle<kLists, kCountNear, kVerlet>(i0 + l, p, kernel_, grids, v, dt,
                                                         (lanes >> l) & 1u ? &sums[l] : nullptr);
      });
      return;
    }
#endif
    parallel_for(threads_, n, [&](uint32_t i) {
      interact_particle<kLists, kCountNear, kVerlet>(i, p, kernel_, grids, v, dt);
    });
  }

  // Stage 4-5 over every particle. With index lists, blocks of 8 particles: the sums over
  // their listed fluid neighbours in 8 lanes (fluid_lanes.h), then each particle's rest.
  template <bool kLists>
  void sweep2(const SphParams& p, const StepGrids& grids, const StepViews& v, float dt) {
    const uint32_t n = init_.n_total();
#if defined(VESPH_CPU_LANES)
    if (kLists && lanes_ && !v.nlist.hit_masks) {
      parallel_for_blocks8(threads_, n, [&](uint32_t i0, uint32_t m) {
        uint32_t listed[8] = {};
        XsphSums sums[8];
        uint32_t lanes = 0;
        bool with_xsph = false;  // does any lane's material smooth (else its sum is not read)
        for (uint32_t l = 0; l < m; ++l) {
          const uint32_t i = i0 + l;
          if (!lane_particle(i, v)) continue;
          listed[l] = v.nlist.count[i - v.n_boundary];
          if (listed[l] > v.nlist.cap) continue;
          lanes |= 1u << l;
          with_xsph = with_xsph || p.materials[material_of(v.pos[i])].xsph_eps > 0.0f;
        }
        if (lanes && (with_xsph || p.symplectic_density))
          xsph_sums8(i0, lanes, listed, with_xsph, p, kernel_, v, sums);
        else
          lanes = 0;  // nothing to sum: correct_particle skips its loop too
        for (uint32_t l = 0; l < m; ++l)
          correct_particle<kLists>(i0 + l, p, kernel_, grids, v, dt,
                                   (lanes >> l) & 1u ? &sums[l] : nullptr);
      });
      return;
    }
#endif
    parallel_for(threads_, n,
                 [&](uint32_t i) { correct_particle<kLists>(i, p, kernel_, grids, v, dt); });
  }

  // Stages 2-6 of a step; kLists: sweep 1 records the neighbour lists that sweep 2 and
  // merging replay. Returns the smallest particle step bound.
  template <bool kLists>
  float sweeps(const SphParams& p, const StepGrids& grids, const StepViews& v, float dt) {
    const uint32_t n = init_.n_total();
    // 2-3. Density, forces, v*, and the particles' step bounds.
    if (p.verlet)  // the whole step: writes the next state
      sweep1<kLists, false, true>(p, grids, v, dt);
    else if (p.merging)  // counts each particle's near neighbours for merging as well
      sweep1<kLists, true, false>(p, grids, v, dt);
    else
      sweep1<kLists, false, false>(p, grids, v, dt);
    clock_.lap(StageClock::kSweep1);
    if (p.stick) {
      parallel_for(threads_, n, [&](uint32_t i) { rebuild_boundary_connections(i, p, grids, v); });
      if (floating_ && !p.verlet) pull_floating_bodies(p, v, dt);  // 3c. the stuck fluid's pull
      clock_.lap(StageClock::kStick);
    }
    float min_bound = std::numeric_limits<float>::max();
#pragma omp parallel for reduction(min : min_bound) schedule(static) num_threads(threads_)
    for (int64_t i = 0; i < static_cast<int64_t>(st_.n_active); ++i)
      min_bound = std::min(min_bound, dt_bound_[i]);
    clock_.lap(StageClock::kMinBound);
    // 4-5. XSPH, connection correction, position update (Verlet: done in sweep 1).
    if (!p.verlet) {
      sweep2<kLists>(p, grids, v, dt);
      clock_.lap(StageClock::kSweep2);
    }
    // 6. Merging: requests, then the mutual ones connect.
    if (p.merging) {
      parallel_for(threads_, n, [&](uint32_t i) { merge_select<kLists>(i, p, grids, v); });
      parallel_for(threads_, n, [&](uint32_t i) { merge_apply(i, v); });
      clock_.lap(StageClock::kMerge);
    }
    return min_bound;
  }

  InitialState init_;
  int threads_ = 1;
  WendlandC2 kernel_{};
  StepState st_;
  CountingSort sorter_;
  StageClock clock_;
  // State after a step, in the order of ids_.
  std::vector<Vec4> state_pos_, state_velrho_;
  std::vector<Vec4> state_prev_;  // Verlet: the previous step's v, rho (state)
  std::vector<uint32_t> ids_;
  // This step's sorted copies and temporaries: the arrays the sweeps gather neighbours
  // from sit on huge pages (huge_pages.h).
  HugeVector<Vec4> pos_, velrho_, vstar_, pred_by_id_, prev_;
  std::vector<Vec4> wall_v_;  // walls' no-slip velocities (update_wall), by sorted index
  std::vector<uint32_t> ids_tmp_, keys_, perm_, fluid_start_, boundary_start_;
  uint32_t n_boundary_ = 0;
  // Moving bodies: the boundary's cell keys and sort order of this step, and the near
  // flags of the static walls.
  bool moving_ = false;
  bool floating_ = false;
  std::vector<Vec3> floating_force_;   // stage 1c: by moving particle (msort_.mid's order)
  std::vector<Vec3> floating_couple_;  // (the contact friction's moments about them)
  MovingSortTables msort_;
  std::vector<uint32_t> mkey_, mperm_, mkey_sorted_, mid_new_, bperm_;
  std::vector<uint8_t> static_near_;
  HugeVector<float> dt_bound_, p_over_rho2_, vstar_volume_;
  // The sorted positions as x, y, z arrays for the candidate test (VESPH_CPU_SOA=0: off).
  HugeVector<float> soa_;
  bool soa_masks_ = true;     // VESPH_CPU_AVX512=0: the portable candidate loop on soa_
  bool collect_hits_ = true;  // VESPH_CPU_COLLECT=0: sweep 1's hit loop per chunk
  bool lanes_ = true;         // VESPH_CPU_LANES=0: the sweeps' fluid pairs one particle at a time
  std::vector<int32_t> index_of_id_, wanted_;
  std::vector<uint8_t> free_slots_, near_connected_, boundary_near_;
  std::vector<uint16_t> merge_near_;
  // Boundary connections by fluid id (stick).
  std::vector<uint32_t> bpartner_;
  std::vector<float> brest_;
  std::vector<uint8_t> bcount_;
  std::vector<uint16_t> bbest_;
  // Fluid neighbour lists (first sweep -> second sweep's XSPH), by sorted index - n_boundary.
  uint32_t nlist_cap_ = 0;
  uint32_t scratch_cap_ = 0;  // the 8-lane sweep's scratch rows where there are no lists
  bool hit_masks_ = false;
  HugeArray<uint32_t> nlist_index_;
  std::unique_ptr<uint16_t[]> nlist_count_;
};

}  // namespace

const char* cpu_lane_isa() {
#if defined(VESPH_SIMD8_AVX512)
  return "AVX-512VL";
#elif defined(VESPH_CPU_LANES)
  return "AVX2";
#else
  return "";
#endif
}

std::unique_ptr<Backend> make_cpu_backend(const InitialState& init, int threads) {
  return std::make_unique<CpuBackend>(init, threads);
}

}  // namespace vesph
