// The backend interface: what the Simulation facade needs from an executor. Free of CUDA
// types so the CPU-only build never sees nvcc; the CUDA backend hides behind it (pimpl).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "vesph/core/vec.h"
#include "vesph/neighbors/cell_grid.h"
#include "vesph/physics/body_motion.h"
#include "vesph/physics/sph_params.h"
#include "vesph/physics/time_step.h"

namespace vesph {

// Bad input to the core (wrong sizes, impossible parameters): Python ValueError.
class InputError : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

// A backend that cannot run (no GPU, CUDA failure, out of memory): Python RuntimeError.
class BackendError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Everything a backend starts from, host side, indexed by particle id (fluid ids first).
struct InitialState {
  SphParams params;
  GridGeometry grid;
  TimeStepRule time_step{0.0, 0.2};
  std::vector<Vec4> pos;     // x, material index (fluid) or -1 (boundary)
  std::vector<Vec4> velrho;  // v, rho
  // Fluid-fluid connections by fluid id, `conn_stride` slots each.
  uint32_t conn_stride = 0;
  std::vector<uint32_t> conn_partner;
  std::vector<float> conn_rest;
  std::vector<uint8_t> conn_count;
  // Verlet: the previous step's v, rho by id (empty: velrho, a fresh start), and the step
  // count the run starts at (a rank-local solver continues the decomposed run's count, so
  // the Euler steps fall on the same steps).
  std::vector<Vec4> prev;
  int64_t first_step = 0;
  double first_time = 0.0;  // the time the run starts at (a rank-local solver's: the run's)
  // Moving bodies (body_motion.h): body k >= 1's motion at bodies[k - 1] (its particles'
  // pos.w = body_tag(k)), and by boundary index (id - n_fluid) the particle's position at
  // t = 0, x0 (empty when no body moves). Their boundary particles are sorted into the
  // boundary grid again every step.
  std::vector<BodyMotion> bodies;
  std::vector<Vec4> body_ref;

  uint32_t n_total() const { return static_cast<uint32_t>(pos.size()); }
};

// Where the run stands; cheap to read.
struct StepState {
  double time = 0.0;
  double dt = 0.0;  // the step the next advance will take
  int64_t step = 0;
  uint32_t n_active = 0;  // particles still in the run (fluid + boundary)
};

// State by particle id, for output and tests.
struct Snapshot {
  std::vector<Vec4> pos;
  std::vector<Vec4> velrho;
  std::vector<uint8_t> active;  // 0: removed (left the box)
};

// Everything that changes during a run, in the backend's own order, for checkpoints: a
// backend restored from it continues exactly (bitwise on the CPU) as if never stopped.
struct BackendState {
  StepState step;
  std::vector<uint32_t> ids;  // particle id at each index of the state order
  std::vector<Vec4> pos, velrho;
  // Fluid connections by id (they change when connections break, yield or merge).
  std::vector<uint32_t> conn_partner;
  std::vector<float> conn_rest;
  std::vector<uint8_t> conn_count;
  // Boundary connections by fluid id (stick only; empty otherwise).
  std::vector<uint32_t> bpartner;
  std::vector<float> brest;
  std::vector<uint8_t> bcount;
  std::vector<uint16_t> bbest;
  // Verlet only (empty otherwise): the previous step's v, rho, in the order of ids.
  std::vector<Vec4> prev;
  // Floating bodies (empty when none floats): kFloatingStateSize numbers a body, every body
  // of InitialState::bodies in order (zeros for a body that does not float).
  std::vector<double> floating;
};

struct ConnectionStats {
  uint64_t fluid_connections = 0;     // fluid-fluid connections (each pair counted twice)
  uint64_t boundary_connections = 0;  // fluid-boundary connections in use
  uint64_t stuck_particles = 0;       // fluid particles with at least one boundary connection
};

class Backend {
 public:
  virtual ~Backend() = default;
  virtual std::string name() const = 0;    // "cpu" or "cuda"
  virtual std::string device() const = 0;  // e.g. "16 OpenMP threads", "NVIDIA H100 80GB HBM3"
  // Steps while time < t_stop, at most max_steps steps.
  virtual void advance(double t_stop, int64_t max_steps) = 0;
  // Runs n steps and returns each one's duration (ms): CUDA events on the GPU, a steady
  // clock on the CPU. For benchmarks.
  virtual std::vector<double> timed_steps(int n) = 0;
  virtual StepState state() = 0;
  // Replaces the step the next advance takes (a decomposed run sets the ranks' minimum).
  virtual void set_time_step(double dt) = 0;
  virtual Snapshot snapshot() = 0;
  virtual ConnectionStats connection_stats() = 0;
  virtual BackendState save_state() = 0;
  virtual void load_state(const BackendState& state) = 0;
  virtual std::size_t bytes_allocated() const = 0;
  // The floating bodies' states now (BackendState::floating's layout; empty: none floats).
  virtual std::vector<double> floating_states() = 0;
  // Wall time (ms) of each stage the steps ran, summed since the last call (which starts
  // the sums again), in step order. Empty where the backend does not time its stages (the
  // GPU's step is asynchronous: time it with Nsight Systems).
  virtual std::vector<std::pair<std::string, double>> stage_times() { return {}; }
};

std::unique_ptr<Backend> make_cpu_backend(const InitialState& init, int threads);
// The instruction set of the CPU backend's 8-lane loops as built: "AVX-512VL", "AVX2" or ""
// (none: the one-particle loops everywhere).
const char* cpu_lane_isa();
bool cuda_compiled();
int cuda_device_count();  // 0 when not compiled or no GPU
// Why no CUDA device is usable, as the runtime names it ("cudaErrorNoDevice: no CUDA-capable
// device is detected"), or "no NVIDIA driver found"; "" when at least one is.
std::string cuda_device_error();
std::string cuda_device_name(int device);
std::unique_ptr<Backend> make_cuda_backend(const InitialState& init, int device);

// Counts of connections alive between particles still in the run: in the first n_active of
// the state order (pos, by index) and, for fluid, inside the box (a particle this step moved
// out leaves the run at the next step's sort; the snapshot and the frames leave it out now).
ConnectionStats count_connections(const InitialState& init, const std::vector<int32_t>& index_of_id,
                                  uint32_t n_active, const std::vector<Vec4>& pos,
                                  const std::vector<uint32_t>& conn_partner,
                                  const std::vector<float>& conn_rest,
                                  const std::vector<uint8_t>& conn_count,
                                  const std::vector<uint8_t>& bcount);

// Whether any of the bodies floats.
bool any_floating(const std::vector<BodyMotion>& bodies);
// The floating bodies' states (BackendState::floating), and their load back.
std::vector<double> floating_states(const std::vector<BodyMotion>& bodies);
void load_floating_states(const std::vector<double>& states, std::vector<BodyMotion>* bodies);

// Throws InputError unless `state` fits `init` (sizes, a permutation of the ids).
void check_state(const InitialState& init, const BackendState& state);

// Bytes a backend allocates per particle for this state (for memory checks before a run).
std::size_t bytes_per_particle(const InitialState& init);

}  // namespace vesph
