// CUDA backend: the shared stages (sim/stages.h) run by one generic kernel per stage, the
// grid built with CUB's stable radix sort (so the permutation equals the CPU counting
// sort's), all state resident on the GPU. The time, step and dt live on the device: a step
// needs no host copy or sync; the host reads the control block once per batch of steps.
#include <cuda_runtime.h>
#include <thrust/iterator/reverse_iterator.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cub/device/device_radix_sort.cuh>
#include <cub/device/device_reduce.cuh>
#include <cub/device/device_scan.cuh>
#include <cuda/functional>
#include <string>
#include <vector>

#include "cuda/device_buffer.cuh"
#include "vesph/sim/backend.h"
#include "vesph/sim/moving_sort.h"
#include "vesph/sim/setup.h"
#include "vesph/sim/stages.h"

namespace vesph {
namespace {

constexpr int kBlock = 128;
constexpr int64_t kMaxBatch = 16;  // steps enqueued between two reads of the control block

// The run's clock, on the device.
struct DeviceControl {
  double time;
  double dt;
  long long step;
  double t_stop;      // steps are no-ops once time >= t_stop
  float min_bound;    // smallest per-particle dt bound of the current step
  uint32_t n_active;  // particles in the grid after the last sort
};

__device__ __forceinline__ bool running(const DeviceControl* c) { return c->time < c->t_stop; }

// The generic stage kernel: f(i) for i < n, skipped once the run reached t_stop.
template <class F>
__global__ void __launch_bounds__(kBlock) stage_kernel(uint32_t n, const DeviceControl* ctrl, F f) {
  if (!running(ctrl)) return;
  const uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < n) f(i);
}

// The same for the two neighbour sweeps, compiled to keep at least MinBlocks blocks of
// kBlock threads resident per SM (MinBlocks 8: at most 64 registers a thread).
template <int MinBlocks, class F>
__global__ void __launch_bounds__(kBlock, MinBlocks)
    sweep_kernel(uint32_t n, const DeviceControl* ctrl, F f) {
  if (!running(ctrl)) return;
  const uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < n) f(i);
}

__global__ void finish_step_kernel(DeviceControl* ctrl, SphParams p, TimeStepRule rule,
                                   const float* min_bound, const uint32_t* n_active) {
  if (!running(ctrl)) return;
  ctrl->time += ctrl->dt;
  ctrl->step += 1;
  ctrl->min_bound = *min_bound;
  ctrl->n_active = *n_active;
  ctrl->dt = next_time_step(p, rule, *min_bound);
}

// Stage 1c's sum: block b sums floating body b's particles' loads (force[k], at where[k],
// of the nm moving particles), thread t those of k = t, t + kBlock, ..., then a tree in
// shared memory (a fixed order: the same sums every run), and thread 0 advances the body
// over the step's dt.
__global__ void __launch_bounds__(kBlock)
    floating_bodies_kernel(const DeviceControl* ctrl, uint32_t nm, const Vec4* force,
                           const Vec4* couple, const Vec4* where, BodyMotion* bodies,
                           Vec3 gravity) {
  if (!running(ctrl)) return;
  BodyMotion& m = bodies[blockIdx.x];
  if (!m.floating) return;
  const int body = static_cast<int>(blockIdx.x) + 1;
  const Vec3 c = floating_center(m);
  BodyLoad load;
  for (uint32_t k = threadIdx.x; k < nm; k += kBlock)
    if (body_of(where[k]) == body) {
      add_body_load(&load, xyz(where[k]), c, xyz(force[k]));
      add_body_couple(&load, xyz(couple[k]));
    }
  __shared__ double sums[6][kBlock];
  for (int a = 0; a < 3; ++a) {
    sums[a][threadIdx.x] = load.f[a];
    sums[3 + a][threadIdx.x] = load.t[a];
  }
  __syncthreads();
  for (unsigned half = kBlock / 2; half > 0; half /= 2) {
    if (threadIdx.x < half)
      for (int a = 0; a < 6; ++a) sums[a][threadIdx.x] += sums[a][threadIdx.x + half];
    __syncthreads();
  }
  if (threadIdx.x == 0) {
    BodyLoad total;
    for (int a = 0; a < 3; ++a) {
      total.f[a] = sums[a][0];
      total.t[a] = sums[3 + a][0];
    }
    advance_floating(&m, total, gravity, ctrl->dt);
  }
}

// Stage 3c's sums per body (stuck_sums_): the stuck connections' count, then the momentum
// and its moment the body takes from them, each divided by the fluid particle's mass (m/s,
// m^2/s) in 64-bit fixed point (2^-40: 9e-13 m/s, up to 8e6 m/s), which integer atomics
// add in any order to the same sum.
constexpr int kStuckSums = 7;
static_assert(kMaxBodies <= kBlock, "the per-body kernels run one block, a thread a body");
constexpr double kStuckFixed = 1099511627776.0;  // 2^40
__device__ __forceinline__ unsigned long long stuck_fixed(float x, float mass) {
  return static_cast<unsigned long long>(llrint(double(x) / mass * kStuckFixed));
}

__global__ void set_stop_kernel(DeviceControl* ctrl, double t_stop) { ctrl->t_stop = t_stop; }
__global__ void set_dt_kernel(DeviceControl* ctrl, double dt) { ctrl->dt = dt; }

unsigned grid_blocks(uint32_t n) { return (n + kBlock - 1) / kBlock; }

int key_bits(uint32_t max_key) {
  int b = 1;
  while (b < 32 && (uint64_t(1) << b) <= max_key) ++b;
  return b;
}

class CudaBackend final : public Backend {
 public:
  CudaBackend(const InitialState& init, int device) : init_(init), device_(device) {
    // Unclipped by default: clipping measured slower on the H100 (e36a7ac: 2.151 vs 2.134 ms at
    // 1M) and its gap arrays take 56 B of local memory per thread (ptxas).
    init_.grid.clip = grid_clip_setting(0);
    int count = 0;
    VESPH_CUDA_CHECK(cudaGetDeviceCount(&count));
    if (device < 0 || device >= count)
      throw BackendError("CUDA device " + std::to_string(device) + " not found (" +
                         std::to_string(count) + " present)");
    VESPH_CUDA_CHECK(cudaSetDevice(device));
    cudaDeviceProp prop{};
    VESPH_CUDA_CHECK(cudaGetDeviceProperties(&prop, device));
    device_name_ = prop.name;
    // The sweeps' occupancy variant (results identical): 8 or 10 resident blocks of 128
    // threads per SM (<= 64 or <= 48 registers). 8 beat no bound (72 registers, 40%
    // occupancy) on the H100 at 1M, 2.071 vs 2.151 ms/step. 10 (ptxas: a few spills) wins
    // on the two-sweep step from 300k fluid up and loses below it and on the Verlet
    // sweep (H100, d5a44ef, interleaved: Table 1 300k 0.620 vs 0.666 ms, 1M 1.669 vs
    // 1.733; 100k 0.333 vs 0.317; the Verlet peer dam break 2.617 vs 2.486), so:
    // sweep_min_blocks_rule. VESPH_CUDA_MIN_BLOCKS=1, 8 or 10 forces one.
    const char* mb = std::getenv("VESPH_CUDA_MIN_BLOCKS");
    const int want = mb && mb[0] ? std::atoi(mb)
                                 : sweep_min_blocks_rule(init_.params.n_fluid, init_.params.verlet);
    sweep_min_blocks_ = want == 1 ? 1 : (want == 10 ? 10 : 8);
    // The first sweep's fluid neighbour lists, replayed by the second sweep and merging
    // (the CPU executor's option, interleaved for coalescing): VESPH_CUDA_NEIGHBOR_LIST.
    nlist_cap_ = neighbor_list_cap_setting(init_.params, "VESPH_CUDA_NEIGHBOR_LIST", false);
    check_memory();
    VESPH_CUDA_CHECK(cudaStreamCreateWithFlags(&stream_, cudaStreamNonBlocking));
    VESPH_CUDA_CHECK(cudaStreamCreateWithFlags(&copy_stream_, cudaStreamNonBlocking));
    VESPH_CUDA_CHECK(cudaEventCreateWithFlags(&state_ready_, cudaEventDisableTiming));
    VESPH_CUDA_CHECK(cudaEventCreateWithFlags(&copy_done_, cudaEventDisableTiming));
    VESPH_CUDA_CHECK(cudaEventRecord(copy_done_, copy_stream_));
    allocate_and_upload();
  }

  ~CudaBackend() override {
    if (stream_) cudaStreamSynchronize(stream_);
    if (state_ready_) cudaEventDestroy(state_ready_);
    if (copy_done_) cudaEventDestroy(copy_done_);
    if (copy_stream_) cudaStreamDestroy(copy_stream_);
    if (stream_) cudaStreamDestroy(stream_);
  }

  std::string name() const override { return "cuda"; }
  std::string device() const override { return device_name_; }

  void advance(double t_stop, int64_t max_steps) override {
    VESPH_CUDA_CHECK(cudaSetDevice(device_));
    set_stop_kernel<<<1, 1, 0, stream_>>>(ctrl_.data(), t_stop);
    VESPH_CUDA_CHECK(cudaGetLastError());
    int64_t remaining = max_steps;
    while (remaining > 0 && host_ctrl_[0].time < t_stop) {
      // Enqueue about as many steps as the remaining time needs (dt read last batch), so
      // few no-op steps run past t_stop.
      int64_t k = kMaxBatch;
      const double left = (t_stop - host_ctrl_[0].time) / host_ctrl_[0].dt;
      if (left < double(kMaxBatch)) k = std::max<int64_t>(1, static_cast<int64_t>(left * 0.9));
      k = std::min(k, remaining);
      for (int64_t s = 0; s < k; ++s) enqueue_step();
      read_control();
      remaining -= k;
    }
  }

  std::vector<double> timed_steps(int n) override {
    VESPH_CUDA_CHECK(cudaSetDevice(device_));
    set_stop_kernel<<<1, 1, 0, stream_>>>(ctrl_.data(), 1e300);
    VESPH_CUDA_CHECK(cudaGetLastError());
    std::vector<cudaEvent_t> ev(std::max(n, 0) + 1);
    for (auto& e : ev) VESPH_CUDA_CHECK(cudaEventCreate(&e));
    VESPH_CUDA_CHECK(cudaEventRecord(ev[0], stream_));
    for (int s = 0; s < n; ++s) {
      enqueue_step();
      VESPH_CUDA_CHECK(cudaEventRecord(ev[s + 1], stream_));
    }
    read_control();
    std::vector<double> ms(std::max(n, 0));
    for (int s = 0; s < n; ++s) {
      float m = 0.0f;
      VESPH_CUDA_CHECK(cudaEventElapsedTime(&m, ev[s], ev[s + 1]));
      ms[s] = m;
    }
    for (auto& e : ev) cudaEventDestroy(e);
    return ms;
  }

  StepState state() override {
    StepState s;
    s.time = host_ctrl_[0].time;
    s.dt = host_ctrl_[0].dt;
    s.step = host_ctrl_[0].step;
    s.n_active = host_ctrl_[0].n_active;
    return s;
  }

  // Copies the state out on the copy stream into pinned staging buffers.
  Snapshot snapshot() override {
    const uint32_t n = init_.n_total();
    VESPH_CUDA_CHECK(cudaEventRecord(state_ready_, stream_));
    VESPH_CUDA_CHECK(cudaStreamWaitEvent(copy_stream_, state_ready_, 0));
    copy_out(stage_pos_.data(), state_pos_.data(), n);
    copy_out(stage_velrho_.data(), state_velrho_.data(), n);
    copy_out(stage_ids_.data(), ids_.data(), n);
    VESPH_CUDA_CHECK(cudaEventRecord(copy_done_, copy_stream_));
    VESPH_CUDA_CHECK(cudaStreamSynchronize(copy_stream_));
    Snapshot out;
    out.pos.resize(n);
    out.velrho.resize(n);
    out.active.assign(n, 0);
    const uint32_t n_active = host_ctrl_[0].n_active;
    for (uint32_t i = 0; i < n; ++i) {
      const uint32_t id = stage_ids_[i];
      out.pos[id] = stage_pos_[i];
      out.velrho[id] = stage_velrho_[i];
      out.active[id] = i < n_active ? 1 : 0;
    }
    return out;
  }

  ConnectionStats connection_stats() override {
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
    std::vector<int32_t> where;
    std::vector<Vec4> pos;
    std::vector<uint32_t> partner;
    std::vector<float> rest;
    std::vector<uint8_t> count, bcount;
    download(where, index_of_id_);
    download(pos, state_pos_);
    download(partner, conn_partner_);
    download(rest, conn_rest_);
    download(count, conn_count_);
    if (init_.params.stick) download(bcount, bcount_);
    return count_connections(init_, where, host_ctrl_[0].n_active, pos, partner, rest, count,
                             bcount);
  }

  BackendState save_state() override {
    const uint32_t n = init_.n_total();
    BackendState s;
    s.step = state();
    s.ids.resize(n);
    s.pos.resize(n);
    s.velrho.resize(n);
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
    download(s.ids, ids_);
    download(s.pos, state_pos_);
    download(s.velrho, state_velrho_);
    if (init_.params.verlet) download(s.prev, state_prev_);
    s.floating = floating_states();
    download(s.conn_partner, conn_partner_);
    download(s.conn_rest, conn_rest_);
    download(s.conn_count, conn_count_);
    if (init_.params.stick) {
      download(s.bpartner, bpartner_);
      download(s.brest, brest_);
      download(s.bcount, bcount_);
      download(s.bbest, bbest_);
    }
    return s;
  }

  void load_state(const BackendState& s) override {
    check_state(init_, s);
    const uint32_t n = init_.n_total();
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
    ids_.upload(s.ids.data(), n, stream_);
    state_pos_.upload(s.pos.data(), n, stream_);
    state_velrho_.upload(s.velrho.data(), n, stream_);
    if (init_.params.verlet) state_prev_.upload(s.prev.data(), n, stream_);
    if (floating_) {
      load_floating_states(s.floating, &init_.bodies);
      bodies_.upload(init_.bodies.data(), init_.bodies.size(), stream_);
    }
    if (!s.conn_partner.empty()) {
      conn_partner_.upload(s.conn_partner.data(), s.conn_partner.size(), stream_);
      conn_rest_.upload(s.conn_rest.data(), s.conn_rest.size(), stream_);
    }
    if (!s.conn_count.empty())
      conn_count_.upload(s.conn_count.data(), s.conn_count.size(), stream_);
    if (init_.params.stick) {
      bpartner_.upload(s.bpartner.data(), s.bpartner.size(), stream_);
      brest_.upload(s.brest.data(), s.brest.size(), stream_);
      bcount_.upload(s.bcount.data(), s.bcount.size(), stream_);
      bbest_.upload(s.bbest.data(), s.bbest.size(), stream_);
    }
    std::vector<int32_t> index_of_id(n);
    for (uint32_t i = 0; i < n; ++i) index_of_id[s.ids[i]] = static_cast<int32_t>(i);
    index_of_id_.upload(index_of_id.data(), n, stream_);
    if (moving_) start_moving_order(s.ids);
    host_ctrl_[0] = DeviceControl{s.step.time, s.step.dt, s.step.step, 0.0, 0.0f, s.step.n_active};
    ctrl_.upload(host_ctrl_.data(), 1, stream_);
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
  }

  std::size_t bytes_allocated() const override { return allocated_; }

  std::vector<double> floating_states() override {
    if (!floating_) return {};
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
    std::vector<BodyMotion> bodies;
    download(bodies, bodies_);
    return vesph::floating_states(bodies);
  }

  // In stream order on the device, and in the host mirror that advance() batches by (the
  // constructor, load_state and advance leave the mirror equal to the device's): no sync,
  // no copy.
  void set_time_step(double dt) override {
    host_ctrl_[0].dt = dt;
    set_dt_kernel<<<1, 1, 0, stream_>>>(ctrl_.data(), dt);
    VESPH_CUDA_CHECK(cudaGetLastError());
  }

  // The neighbour sweeps' launch, in the occupancy variant chosen (sweep_min_blocks_).
  template <class F>
  void launch_sweep(uint32_t n, const DeviceControl* ctrl, F f) {
    if (sweep_min_blocks_ == 8)
      sweep_kernel<8><<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, f);
    else if (sweep_min_blocks_ == 10)
      sweep_kernel<10><<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, f);
    else
      sweep_kernel<1><<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, f);
  }

  void enqueue_step() {
    if (nlist_cap_ > 0)
      enqueue_step_with<true>();
    else
      enqueue_step_with<false>();
  }

  // Public only because nvcc's extended lambdas need a public enclosing function.
  // kList: sweep 1 records the fluid neighbours, sweep 2 and merging replay them.
  template <bool kList>
  void enqueue_step_with() {
    const uint32_t n = init_.n_total();
    const uint32_t nb = n_boundary_;
    const uint32_t nf = n - nb;
    const SphParams p = init_.params;
    const GridGeometry geo = init_.grid;
    const WendlandC2 k = WendlandC2::make(p.h);
    const DeviceControl* ctrl = ctrl_.data();
    const uint32_t n_cells = n_cells_;

    // 0. Moving bodies: the boundary's order this step (moving_sort.h: only the moving
    // particles sorted, then merged with the static ones), its cell offsets, and its near
    // flags: the static walls' plus the cells each body's box reaches.
    const bool moving = moving_ && n_moving_ > 0;  // (no particle of a body: as if static)
    if (moving) {
      const uint32_t nm = n_moving_, ns = nb - nm;
      const Vec4* state_pos = state_pos_.data();
      const int32_t* index_of_id = index_of_id_.data();
      uint32_t* mid = mid_.data();
      uint32_t* mid_new = mid_new_.data();
      uint32_t* mkey = mkey_.data();
      const uint32_t* mkey_sorted = mkey_sorted_.data();
      const uint32_t* mperm = mperm_.data();
      const uint32_t* skey = skey_.data();
      const uint32_t* sid = sid_.data();
      uint32_t* bperm = bperm_.data();
      uint32_t* bkey = bkey_.data();
      uint32_t* bstart = boundary_start_.data();
      uint8_t* near = boundary_near_.data();
      stage_kernel<<<grid_blocks(nm), kBlock, 0, stream_>>>(nm, ctrl, [=] __device__(uint32_t k) {
        mkey[k] = boundary_cell_key(geo, state_pos[index_of_id[nf + mid[k]]]);
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
      size_t tb = temp_bytes_;
      VESPH_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(
          temp_.data(), tb, mkey_.data(), mkey_sorted_.data(), iota_.data(), mperm_.data(), nm, 0,
          key_bits(n_cells), stream_));
      stage_kernel<<<grid_blocks(nm), kBlock, 0, stream_>>>(
          nm, ctrl, [=] __device__(uint32_t j) { mid_new[j] = mid[mperm[j]]; });
      VESPH_CUDA_CHECK(cudaGetLastError());
      if (ns > 0) {  // (no static walls: every boundary particle moves)
        stage_kernel<<<grid_blocks(ns), kBlock, 0, stream_>>>(ns, ctrl, [=] __device__(uint32_t a) {
          const uint32_t out = merged_static_position(a, skey, mkey_sorted, nm);
          bperm[out] = static_cast<uint32_t>(index_of_id[nf + sid[a]]);
          bkey[out] = skey[a];
        });
        VESPH_CUDA_CHECK(cudaGetLastError());
      }
      // The moving particles' place in the merged order, then the cell offsets from the
      // merged keys, and the near flags: the static walls', and the cells each body's box
      // at this time reaches.
      stage_kernel<<<grid_blocks(nm), kBlock, 0, stream_>>>(nm, ctrl, [=] __device__(uint32_t j) {
        const uint32_t out = merged_moving_position(j, mkey_sorted, skey, ns);
        bperm[out] = static_cast<uint32_t>(index_of_id[nf + mid_new[j]]);
        bkey[out] = mkey_sorted[j];
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
      enqueue_cell_starts(bkey, nb, 0, bstart, ctrl);
      const int n_bodies = static_cast<int>(init_.bodies.size());
      const BodyMotion* bodies = bodies_.data();
      const Vec3* box_lo = box_lo_.data();
      const Vec3* box_hi = box_hi_.data();
      CellBox* boxes = cell_boxes_.data();
      const uint8_t* static_near = static_near_.data();
      stage_kernel<<<1, kBlock, 0, stream_>>>(n_bodies, ctrl, [=] __device__(uint32_t k) {
        boxes[k] = body_cell_box(bodies[k], box_lo[k], box_hi[k], ctrl->time, geo);
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
      stage_kernel<<<grid_blocks(n_cells), kBlock, 0, stream_>>>(
          n_cells, ctrl, [=] __device__(uint32_t c) {
            near[c] = moving_near(c, static_near, boxes, n_bodies, geo);
          });
      VESPH_CUDA_CHECK(cudaGetLastError());
      stage_kernel<<<grid_blocks(nm), kBlock, 0, stream_>>>(
          nm, ctrl, [=] __device__(uint32_t j) { mid[j] = mid_new[j]; });
      VESPH_CUDA_CHECK(cudaGetLastError());
    }
    // 1. Cell keys, stable radix sort, reorder and cell offsets.
    {
      const Vec4* state_pos = state_pos_.data();
      uint32_t* keys = keys_.data();
      stage_kernel<<<grid_blocks(nf), kBlock, 0, stream_>>>(
          nf, ctrl, [=] __device__(uint32_t f) { keys[f] = cell_key(p, geo, state_pos[nb + f]); });
      VESPH_CUDA_CHECK(cudaGetLastError());
      size_t tb = temp_bytes_;
      VESPH_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(
          temp_.data(), tb, keys_.data(), keys_sorted_.data(), iota_.data(), perm_.data(), nf, 0,
          key_bits(n_cells), stream_));
    }
    {
      const uint32_t* perm = perm_.data();
      const uint32_t* bperm = bperm_.data();
      const uint32_t* sk = keys_sorted_.data();
      const Vec4* state_pos = state_pos_.data();
      const Vec4* state_velrho = state_velrho_.data();
      const Vec4* state_prev = state_prev_.data();
      const uint32_t* ids = ids_.data();
      Vec4* pos = pos_.data();
      Vec4* velrho = velrho_.data();
      Vec4* prev = prev_.data();
      const bool verlet = p.verlet != 0;
      float* p_over_rho2 = p_over_rho2_.data();
      uint32_t* ids_sorted = ids_sorted_.data();
      int32_t* index_of_id = index_of_id_.data();
      uint32_t* cell_start = cell_start_.data();
      stage_kernel<<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, [=] __device__(uint32_t i) {
        const uint32_t from = i < nb ? (moving ? bperm[i] : i) : nb + perm[i - nb];
        pos[i] = state_pos[from];
        const Vec4 vr = state_velrho[from];
        velrho[i] = vr;
        if (verlet) prev[i] = state_prev[from];
        p_over_rho2[i] = pressure_over_rho2(p, vr.w);
        const uint32_t id = ids[from];
        ids_sorted[i] = id;
        index_of_id[id] = static_cast<int32_t>(i);
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
      // cell_start[c] = nb + first sorted fluid index with key >= c, c in [0, n_cells + 1].
      enqueue_cell_starts(sk, nf, nb, cell_start, ctrl);
    }

    StepViews v{};
    v.n_total = n;
    v.n_boundary = nb;
    v.pos = pos_.data();
    v.velrho = velrho_.data();
    v.id = ids_sorted_.data();
    v.p_over_rho2 = p_over_rho2_.data();
    v.index_of_id = index_of_id_.data();
    v.vstar = vstar_.data();
    v.dt_bound = dt_bound_.data();
    v.pred_by_id = pred_by_id_.size() ? pred_by_id_.data() : nullptr;
    v.vstar_volume = vstar_volume_.data();
    v.pos_out = state_pos_.data();
    v.velrho_out = state_velrho_.data();
    if (p.verlet) {
      v.prev = prev_.data();
      v.prev_out = state_prev_.data();
    }
    if (moving) {
      v.bodies = bodies_.data();
      v.body_ref = body_ref_.data();
    }
    v.conn =
        ConnectionView{conn_partner_.data(), conn_rest_.data(),
                       init_.conn_count.empty() ? nullptr : conn_count_.data(), init_.conn_stride};
    v.bconn =
        BoundaryConnectionView{bpartner_.data(), brest_.data(), bcount_.data(), bbest_.data()};
    v.merge =
        MergeView{free_slots_.data(), wanted_.data(), near_connected_.data(), merge_near_.data()};
    if (kList)
      v.nlist = NeighborListView{nlist_index_.data(), nlist_count_.data(), nlist_cap_, 1, nf};
    const StepGrids grids{GridView{geo, cell_start_.data()},
                          GridView{geo, boundary_start_.data(), boundary_near_.data()}};
    const uint32_t* n_active_ptr = cell_start_.data() + n_cells;

    // 1b. The walls from the fluid around them (simulation.boundary = "adami").
    if (p.wall_extrapolated && nb > 0) {
      if (walls_carry_noslip_velocity(p)) v.wall_v = wall_v_.data();
      Vec4* velrho = velrho_.data();
      float* p_over_rho2 = p_over_rho2_.data();
      const StepViews vw = v;
      stage_kernel<<<grid_blocks(nb), kBlock, 0, stream_>>>(nb, ctrl, [=] __device__(uint32_t i) {
        update_wall(i, p, k, grids.fluid, vw, ctrl->time, velrho, p_over_rho2);
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
    }

    // 1c. The floating bodies moved by the forces on their particles.
    if (floating_ && moving) {
      const uint32_t nm = n_moving_;
      const uint32_t* mid = mid_.data();
      const int32_t* index_of_id = index_of_id_.data();
      const BodyMotion* bodies = bodies_.data();
      Vec4* force = floating_force_.data();
      Vec4* couple = floating_couple_.data();
      Vec4* where = floating_where_.data();
      const StepViews vf = v;
      stage_kernel<<<grid_blocks(nm), kBlock, 0, stream_>>>(nm, ctrl, [=] __device__(uint32_t m) {
        const uint32_t i = static_cast<uint32_t>(index_of_id[nf + mid[m]]);
        const Vec4 pos_i = vf.pos[i];
        Vec3 moment{0.0f, 0.0f, 0.0f};
        force[m] = bodies[body_of(pos_i) - 1].floating
                       ? make_vec4(floating_force(i, p, k, grids, vf, &moment))
                       : Vec4{0.0f, 0.0f, 0.0f, 0.0f};
        couple[m] = make_vec4(moment);
        where[m] = pos_i;
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
      floating_bodies_kernel<<<static_cast<unsigned>(init_.bodies.size()), kBlock, 0, stream_>>>(
          ctrl, nm, force, couple, where, bodies_.data(), p.gravity);
      VESPH_CUDA_CHECK(cudaGetLastError());
    }

    // 2-3. Density, forces, v*, per-particle dt bounds (and stick rebuilds).
    if (p.verlet) {
      // The whole step in one sweep, which writes state_*: after the last frame's copy.
      VESPH_CUDA_CHECK(cudaStreamWaitEvent(stream_, copy_done_, 0));
      uint32_t* ids = ids_.data();
      const uint32_t* ids_sorted = ids_sorted_.data();
      launch_sweep(n, ctrl, [=] __device__(uint32_t i) {
        StepViews s = v;
        s.n_active = *n_active_ptr;
        s.verlet_euler = verlet_euler_step(p, ctrl->step);
        s.time_next = ctrl->time + ctrl->dt;
        interact_particle<kList, false, true>(i, p, k, grids, s, static_cast<float>(ctrl->dt));
        ids[i] = ids_sorted[i];
      });
    } else if (p.merging)  // counts each particle's near neighbours for merging as well
      launch_sweep(n, ctrl, [=] __device__(uint32_t i) {
        StepViews s = v;
        s.n_active = *n_active_ptr;
        interact_particle<kList, true>(i, p, k, grids, s, static_cast<float>(ctrl->dt));
      });
    else
      launch_sweep(n, ctrl, [=] __device__(uint32_t i) {
        StepViews s = v;
        s.n_active = *n_active_ptr;
        interact_particle<kList, false>(i, p, k, grids, s, static_cast<float>(ctrl->dt));
      });
    VESPH_CUDA_CHECK(cudaGetLastError());
    if (p.stick) {
      stage_kernel<<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, [=] __device__(uint32_t i) {
        StepViews s = v;
        s.n_active = *n_active_ptr;
        rebuild_boundary_connections(i, p, grids, s);
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
      if (floating_ && moving && !p.verlet) enqueue_stuck_pull(n, ctrl, p, v, n_active_ptr);
    }
    size_t tb = temp_bytes_;
    VESPH_CUDA_CHECK(
        cub::DeviceReduce::Min(temp_.data(), tb, dt_bound_.data(), min_bound_.data(), n, stream_));
    // Frames read state_* on the copy stream: don't overwrite them before that copy ends.
    if (!p.verlet) VESPH_CUDA_CHECK(cudaStreamWaitEvent(stream_, copy_done_, 0));
    // 4-5. XSPH, connections, position update; the ids follow into the state order.
    if (!p.verlet) {
      uint32_t* ids = ids_.data();
      const uint32_t* ids_sorted = ids_sorted_.data();
      launch_sweep(n, ctrl, [=] __device__(uint32_t i) {
        StepViews s = v;
        s.n_active = *n_active_ptr;
        s.time_next = ctrl->time + ctrl->dt;
        correct_particle<kList>(i, p, k, grids, s, static_cast<float>(ctrl->dt));
        ids[i] = ids_sorted[i];
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
    }
    // 6. Merging: requests, then the mutual ones connect.
    if (p.merging) {
      stage_kernel<<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, [=] __device__(uint32_t i) {
        StepViews s = v;
        s.n_active = *n_active_ptr;
        merge_select<kList>(i, p, grids, s);
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
      stage_kernel<<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, [=] __device__(uint32_t i) {
        StepViews s = v;
        s.n_active = *n_active_ptr;
        merge_apply(i, s);
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
    }
    finish_step_kernel<<<1, 1, 0, stream_>>>(ctrl_.data(), p, init_.time_step, min_bound_.data(),
                                             n_active_ptr);
    VESPH_CUDA_CHECK(cudaGetLastError());
  }

  // (Public only for nvcc's extended lambdas, as enqueue_step_with.)
  // Stage 3c (stick on, floating bodies; the CPU's pull_floating_bodies): each body's
  // pulling stuck connections counted (their shares in stuck_pull), then the momentum and
  // moment they take from the fluid this step summed (kStuckSums) and given to the body
  // (apply_stuck_impulse), before stage 4-5 places its particles.
  void enqueue_stuck_pull(uint32_t n, const DeviceControl* ctrl, const SphParams& p,
                          const StepViews& v, const uint32_t* n_active_ptr) {
    long long* sums = stuck_sums_.data();
    unsigned long long* usums = reinterpret_cast<unsigned long long*>(sums);
    BodyMotion* bodies = bodies_.data();
    const uint32_t n_bodies = static_cast<uint32_t>(init_.bodies.size());
    VESPH_CUDA_CHECK(cudaMemsetAsync(sums, 0, stuck_sums_.bytes(), stream_));
    stage_kernel<<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, [=] __device__(uint32_t i) {
      StepViews s = v;
      s.n_active = *n_active_ptr;
      count_floating_pulls(i, p, s, static_cast<float>(ctrl->dt),
                           [&](int body) { atomicAdd(usums + kStuckSums * (body - 1), 1ull); });
    });
    VESPH_CUDA_CHECK(cudaGetLastError());
    stage_kernel<<<1, kBlock, 0, stream_>>>(n_bodies, ctrl, [=] __device__(uint32_t b) {
      bodies[b].stuck = static_cast<float>(sums[kStuckSums * b]);
    });
    VESPH_CUDA_CHECK(cudaGetLastError());
    stage_kernel<<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, [=] __device__(uint32_t i) {
      StepViews s = v;
      s.n_active = *n_active_ptr;
      stuck_momenta(i, p, s, static_cast<float>(ctrl->dt),
                    [&](int body, const Vec3& j, const Vec3& h) {
                      unsigned long long* out = usums + kStuckSums * (body - 1) + 1;
                      const float q[6] = {j.x, j.y, j.z, h.x, h.y, h.z};
                      for (int a = 0; a < 6; ++a) atomicAdd(out + a, stuck_fixed(q[a], p.mass));
                    });
    });
    VESPH_CUDA_CHECK(cudaGetLastError());
    stage_kernel<<<1, kBlock, 0, stream_>>>(n_bodies, ctrl, [=] __device__(uint32_t b) {
      const long long* sb = sums + kStuckSums * b;
      if (sb[0] == 0) return;
      BodyLoad pull;
      const double unit = double(p.mass) / kStuckFixed;
      for (int a = 0; a < 3; ++a) {
        pull.f[a] = double(sb[1 + a]) * unit;
        pull.t[a] = double(sb[4 + a]) * unit;
      }
      apply_stuck_impulse(&bodies[b], pull, ctrl->dt);
    });
    VESPH_CUDA_CHECK(cudaGetLastError());
  }

  // start[c] = base + the first index of the sorted keys[0, n) with key >= c, for c in
  // [0, n_cells + 1]: each run's first index scattered to its cell (first_, else base + n),
  // then a suffix minimum (CUB's scan, reversed) fills the empty cells. A binary search per
  // cell cost 142 us on the dam break's 10.3M cells at 1M fluid (H200, ncu); these 90 us.
  void enqueue_cell_starts(const uint32_t* keys, uint32_t n, uint32_t base, uint32_t* start,
                           const DeviceControl* ctrl) {
    const uint32_t m = n_cells_ + 2;
    uint32_t* first = first_.data();
    stage_kernel<<<grid_blocks(m), kBlock, 0, stream_>>>(
        m, ctrl, [=] __device__(uint32_t c) { first[c] = base + n; });
    VESPH_CUDA_CHECK(cudaGetLastError());
    if (n > 0) {
      stage_kernel<<<grid_blocks(n), kBlock, 0, stream_>>>(n, ctrl, [=] __device__(uint32_t i) {
        if (i == 0 || keys[i] != keys[i - 1]) first[keys[i]] = base + i;
      });
      VESPH_CUDA_CHECK(cudaGetLastError());
    }
    size_t tb = temp_bytes_;
    VESPH_CUDA_CHECK(cub::DeviceScan::InclusiveScan(
        temp_.data(), tb, thrust::make_reverse_iterator(first + m),
        thrust::make_reverse_iterator(start + m), cuda::minimum<uint32_t>{}, m, stream_));
  }

 private:
  template <class T>
  static void download(std::vector<T>& host, const DeviceBuffer<T>& dev) {
    host.resize(dev.size());
    VESPH_CUDA_CHECK(cudaMemcpy(host.data(), dev.data(), dev.bytes(), cudaMemcpyDeviceToHost));
  }

  template <class T>
  void copy_out(T* host, const T* dev, uint32_t n) {
    VESPH_CUDA_CHECK(
        cudaMemcpyAsync(host, dev, size_t(n) * sizeof(T), cudaMemcpyDeviceToHost, copy_stream_));
  }

  std::size_t cub_temp_bytes(uint32_t n) const {
    size_t sort_bytes = 0, reduce_bytes = 0;
    VESPH_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(
        nullptr, sort_bytes, static_cast<const uint32_t*>(nullptr), static_cast<uint32_t*>(nullptr),
        static_cast<const uint32_t*>(nullptr), static_cast<uint32_t*>(nullptr), n, 0, 32));
    VESPH_CUDA_CHECK(cub::DeviceReduce::Min(nullptr, reduce_bytes,
                                            static_cast<const float*>(nullptr),
                                            static_cast<float*>(nullptr), n));
    size_t scan_bytes = 0;
    const uint32_t m = init_.grid.n_cells() + 2;
    VESPH_CUDA_CHECK(cub::DeviceScan::InclusiveScan(
        nullptr, scan_bytes, thrust::make_reverse_iterator(static_cast<uint32_t*>(nullptr) + m),
        thrust::make_reverse_iterator(static_cast<uint32_t*>(nullptr) + m),
        cuda::minimum<uint32_t>{}, m));
    return std::max({sort_bytes, reduce_bytes, scan_bytes});
  }

  // Refuses, before allocating, a run that cannot fit in the GPU's free memory.
  void check_memory() {
    const uint32_t n = init_.n_total();
    // Particles, then per cell the fluid and boundary cell offsets, their scratch and the
    // boundary's near flags (twice with moving bodies: the static walls' too).
    const size_t per_cell = 4 + 4 + 4 + 1 + (init_.bodies.empty() ? 0 : 1);
    const size_t need = bytes_per_particle(init_) * size_t(n) +
                        size_t(init_.grid.n_cells() + 2) * per_cell + cub_temp_bytes(n) +
                        (walls_carry_noslip_velocity(init_.params)
                             ? sizeof(Vec4) * size_t(n - init_.params.n_fluid)
                             : 0) +
                        (64u << 20);
    size_t free_b = 0, total_b = 0;
    VESPH_CUDA_CHECK(cudaMemGetInfo(&free_b, &total_b));
    // The lists are a speed-up, not a need: dropped when they would not fit as well.
    if (need + neighbor_list_bytes(init_.params, nlist_cap_) > free_b) nlist_cap_ = 0;
    if (need > free_b) {
      char msg[256];
      std::snprintf(msg, sizeof msg,
                    "the run needs %.2f GiB of GPU memory for %u particles; %s has %.2f GiB "
                    "free of %.2f GiB",
                    need / 1073741824.0, n, device_name_.c_str(), free_b / 1073741824.0,
                    total_b / 1073741824.0);
      throw BackendError(msg);
    }
  }

  template <class T>
  void alloc(DeviceBuffer<T>& b, size_t n) {
    b.resize(n);
    allocated_ += b.bytes();
  }

  void allocate_and_upload() {
    const uint32_t n = init_.n_total();
    const uint32_t nf = init_.params.n_fluid;
    n_boundary_ = n - nf;
    n_cells_ = init_.grid.n_cells();
    alloc(state_pos_, n);
    alloc(state_velrho_, n);
    alloc(ids_, n);
    alloc(pos_, n);
    alloc(velrho_, n);
    if (init_.params.verlet) {
      alloc(state_prev_, n);
      alloc(prev_, n);
    }
    alloc(ids_sorted_, n);
    if (!init_.params.verlet) {  // v* and its m / rho feed the second sweep, which Verlet has not
      alloc(vstar_, n);
      alloc(vstar_volume_, n);
    }
    alloc(dt_bound_, n);
    alloc(p_over_rho2_, n);
    if (walls_carry_noslip_velocity(init_.params)) alloc(wall_v_, n_boundary_);
    if (pred_by_id_setting(init_)) alloc(pred_by_id_, nf);
    if (nlist_cap_ > 0) {  // every row is written by sweep 1 before it is read
      alloc(nlist_index_, size_t(nf) * nlist_cap_);
      alloc(nlist_count_, nf);
    }
    if (init_.params.merging) {
      alloc(free_slots_, n);
      alloc(wanted_, n);
      alloc(near_connected_, n);
      alloc(merge_near_, nf);
    }
    alloc(keys_, nf);
    alloc(keys_sorted_, nf);
    alloc(iota_, std::max(nf, n_boundary_));  // (the moving boundary's sort too)
    alloc(perm_, nf);
    alloc(index_of_id_, n);
    alloc(cell_start_, size_t(n_cells_) + 2);
    alloc(first_, size_t(n_cells_) + 2);
    alloc(boundary_start_, size_t(n_cells_) + 2);
    alloc(boundary_near_, size_t(n_cells_));
    moving_ = !init_.bodies.empty();
    if (moving_) {
      alloc(bperm_, n_boundary_);
      alloc(static_near_, size_t(n_cells_));
      alloc(bodies_, init_.bodies.size());
      alloc(body_ref_, n_boundary_);
      alloc(bkey_, n_boundary_);
      alloc(box_lo_, init_.bodies.size());
      alloc(box_hi_, init_.bodies.size());
      alloc(cell_boxes_, init_.bodies.size());
    }
    floating_ = any_floating(init_.bodies);
    if (floating_ && init_.params.stick) alloc(stuck_sums_, kStuckSums * init_.bodies.size());
    alloc(min_bound_, 1);
    alloc(ctrl_, 1);
    alloc(conn_partner_, init_.conn_partner.size());
    alloc(conn_rest_, init_.conn_rest.size());
    alloc(conn_count_, init_.conn_count.size());
    if (init_.params.stick) {
      alloc(bpartner_, size_t(nf) * kMaxBoundaryConnections);
      alloc(brest_, size_t(nf) * kMaxBoundaryConnections);
      alloc(bcount_, nf);
      alloc(bbest_, nf);
    }
    temp_bytes_ = cub_temp_bytes(n);
    alloc(temp_, temp_bytes_);
    stage_pos_.resize(n);
    stage_velrho_.resize(n);
    stage_ids_.resize(n);
    host_ctrl_.resize(1);

    const BoundaryLayout layout = sort_boundary(init_);
    std::vector<uint32_t> ids;
    std::vector<Vec4> pos, velrho, prev;
    initial_layout(init_, layout, ids, pos, velrho, init_.params.verlet ? &prev : nullptr);
    std::vector<int32_t> index_of_id(n);
    for (uint32_t i = 0; i < n; ++i) index_of_id[ids[i]] = static_cast<int32_t>(i);
    std::vector<uint32_t> iota(std::max(nf, n_boundary_));
    for (uint32_t f = 0; f < iota.size(); ++f) iota[f] = f;
    state_pos_.upload(pos.data(), n, stream_);
    state_velrho_.upload(velrho.data(), n, stream_);
    if (init_.params.verlet) state_prev_.upload(prev.data(), n, stream_);
    ids_.upload(ids.data(), n, stream_);
    iota_.upload(iota.data(), iota.size(), stream_);
    index_of_id_.upload(index_of_id.data(), n, stream_);
    boundary_start_.upload(layout.cell_start.data(), layout.cell_start.size(), stream_);
    boundary_near_.upload(layout.near.data(), layout.near.size(), stream_);
    if (moving_) {
      static_near_.upload(layout.static_near.data(), layout.static_near.size(), stream_);
      bodies_.upload(init_.bodies.data(), init_.bodies.size(), stream_);
      body_ref_.upload(init_.body_ref.data(), n_boundary_, stream_);
      start_moving_order(ids);
    }
    if (!init_.conn_partner.empty()) {
      conn_partner_.upload(init_.conn_partner.data(), init_.conn_partner.size(), stream_);
      conn_rest_.upload(init_.conn_rest.data(), init_.conn_rest.size(), stream_);
    }
    if (!init_.conn_count.empty())
      conn_count_.upload(init_.conn_count.data(), init_.conn_count.size(), stream_);
    if (init_.params.stick) {
      VESPH_CUDA_CHECK(cudaMemsetAsync(bcount_.data(), 0, bcount_.bytes(), stream_));
      VESPH_CUDA_CHECK(cudaMemsetAsync(bbest_.data(), 0, bbest_.bytes(), stream_));
    }
    host_ctrl_[0] = DeviceControl{init_.first_time,
                                  initial_time_step(init_.params, init_.time_step),
                                  init_.first_step,
                                  0.0,
                                  0.0f,
                                  n};
    ctrl_.upload(host_ctrl_.data(), 1, stream_);
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
  }

  // The moving particles' order and the static tables of moving_sort.h from a state's
  // order (at the start and after a load_state). Synchronous (uploads of locals).
  void start_moving_order(const std::vector<uint32_t>& state_ids) {
    const MovingSortTables t = moving_sort_tables(init_, state_ids);
    n_moving_ = static_cast<uint32_t>(t.mid.size());
    if (floating_ && floating_force_.size() != t.mid.size()) {
      alloc(floating_force_, t.mid.size());
      alloc(floating_couple_, t.mid.size());
      alloc(floating_where_, t.mid.size());
    }
    auto upload = [&](DeviceBuffer<uint32_t>& b, const std::vector<uint32_t>& v) {
      if (b.size() != v.size()) alloc(b, v.size());
      b.upload(v.data(), v.size(), stream_);
    };
    upload(skey_, t.skey);
    upload(sid_, t.sid);
    upload(mid_, t.mid);
    box_lo_.upload(t.box_lo.data(), t.box_lo.size(), stream_);
    box_hi_.upload(t.box_hi.data(), t.box_hi.size(), stream_);
    if (mid_new_.size() != t.mid.size()) {
      alloc(mid_new_, t.mid.size());
      alloc(mkey_, t.mid.size());
      alloc(mkey_sorted_, t.mid.size());
      alloc(mperm_, t.mid.size());
    }
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
  }

  void read_control() {
    VESPH_CUDA_CHECK(cudaMemcpyAsync(host_ctrl_.data(), ctrl_.data(), sizeof(DeviceControl),
                                     cudaMemcpyDeviceToHost, stream_));
    VESPH_CUDA_CHECK(cudaStreamSynchronize(stream_));
  }

  InitialState init_;
  int device_ = 0;
  std::string device_name_;
  cudaStream_t stream_ = nullptr, copy_stream_ = nullptr;
  cudaEvent_t state_ready_ = nullptr, copy_done_ = nullptr;
  uint32_t n_cells_ = 0;
  int sweep_min_blocks_ = 8;
  uint32_t nlist_cap_ = 0;
  DeviceBuffer<uint32_t> nlist_index_;
  DeviceBuffer<uint16_t> nlist_count_;
  size_t temp_bytes_ = 0;
  size_t allocated_ = 0;
  DeviceBuffer<Vec4> state_pos_, state_velrho_, pos_, velrho_, vstar_, pred_by_id_;
  DeviceBuffer<Vec4> state_prev_, prev_;  // Verlet: the previous step's v, rho
  DeviceBuffer<Vec4> wall_v_;  // walls' no-slip velocities (update_wall), by sorted index
  DeviceBuffer<uint32_t> ids_, ids_sorted_, keys_, keys_sorted_, iota_, perm_, cell_start_, first_,
      boundary_start_;
  uint32_t n_boundary_ = 0;
  // Moving bodies: the boundary's sort each step, the static walls' near flags, the motions.
  bool moving_ = false;
  uint32_t n_moving_ = 0;
  DeviceBuffer<uint32_t> bperm_, bkey_, skey_, sid_, mid_, mid_new_, mkey_, mkey_sorted_, mperm_;
  DeviceBuffer<Vec3> box_lo_, box_hi_;
  DeviceBuffer<CellBox> cell_boxes_;
  DeviceBuffer<uint8_t> static_near_;
  DeviceBuffer<BodyMotion> bodies_;  // (a floating body's state advances in it)
  bool floating_ = false;
  // Stage 1c, by moving particle: the forces, the contact friction's couples, the positions.
  DeviceBuffer<Vec4> floating_force_, floating_couple_, floating_where_;
  DeviceBuffer<long long> stuck_sums_;  // stage 3c, kStuckSums per body
  DeviceBuffer<Vec4> body_ref_;
  DeviceBuffer<int32_t> index_of_id_, wanted_;
  DeviceBuffer<uint8_t> free_slots_, near_connected_, boundary_near_;
  DeviceBuffer<uint16_t> merge_near_;
  DeviceBuffer<float> dt_bound_, min_bound_, p_over_rho2_, vstar_volume_;
  DeviceBuffer<DeviceControl> ctrl_;
  DeviceBuffer<uint32_t> conn_partner_;
  DeviceBuffer<float> conn_rest_;
  DeviceBuffer<uint8_t> conn_count_;
  DeviceBuffer<uint32_t> bpartner_;
  DeviceBuffer<float> brest_;
  DeviceBuffer<uint8_t> bcount_;
  DeviceBuffer<uint16_t> bbest_;
  DeviceBuffer<unsigned char> temp_;
  PinnedBuffer<Vec4> stage_pos_, stage_velrho_;
  PinnedBuffer<uint32_t> stage_ids_;
  PinnedBuffer<DeviceControl> host_ctrl_;
};

}  // namespace

bool cuda_compiled() { return true; }

int cuda_device_count() {
  int n = 0;
  if (cudaGetDeviceCount(&n) != cudaSuccess) {
    cudaGetLastError();  // clear the sticky "no driver" error
    return 0;
  }
  return n;
}

std::string cuda_device_error() {
  int n = 0;
  const cudaError_t err = cudaGetDeviceCount(&n);
  if (err == cudaSuccess) return n > 0 ? "" : "no CUDA device";
  cudaGetLastError();
  // Without libcuda at all (a machine with no NVIDIA driver) the runtime says its driver is
  // "insufficient", which would send the user to upgrade a driver they do not have.
  int driver = 0;
  if (err == cudaErrorInsufficientDriver && cudaDriverGetVersion(&driver) == cudaSuccess &&
      driver == 0) {
    return "no NVIDIA driver found";
  }
  return std::string(cudaGetErrorName(err)) + ": " + cudaGetErrorString(err);
}

std::string cuda_device_name(int device) {
  cudaDeviceProp prop{};
  if (cudaGetDeviceProperties(&prop, device) != cudaSuccess) return "";
  return prop.name;
}

std::unique_ptr<Backend> make_cuda_backend(const InitialState& init, int device) {
  return std::make_unique<CudaBackend>(init, device);
}

}  // namespace vesph
