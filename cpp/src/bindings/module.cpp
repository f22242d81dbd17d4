// Python bindings (nanobind): vesph._core. The Python package builds the initial state
// (scene, lattice, walls); this module turns it into a backend and exposes the run.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "vesph/neighbors/cell_grid.h"
#include "vesph/physics/eos_tait.h"
#include "vesph/sim/backend.h"
#include "vesph/sim/setup.h"

namespace nb = nanobind;
using namespace nb::literals;

namespace vesph {
namespace {

using Points = nb::ndarray<const float, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;
using Scalars = nb::ndarray<const float, nb::shape<-1>, nb::c_contig, nb::device::cpu>;
using Indices = nb::ndarray<const int32_t, nb::shape<-1>, nb::c_contig, nb::device::cpu>;

template <class T>
nb::ndarray<nb::numpy, T> to_numpy(std::vector<T>&& data, std::initializer_list<size_t> shape) {
  auto* heap = new std::vector<T>(std::move(data));
  nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::ndarray<nb::numpy, T>(heap->data(), shape, owner);
}

std::vector<float> flatten(const std::vector<Vec4>& v) {
  std::vector<float> out(4 * v.size());
  std::memcpy(out.data(), v.data(), out.size() * sizeof(float));
  return out;
}

std::vector<Vec4> vec4_of(const std::vector<float>& v) {
  if (v.size() % 4) throw InputError("expected an (N, 4) array");
  std::vector<Vec4> out(v.size() / 4);
  std::memcpy(out.data(), v.data(), v.size() * sizeof(float));
  return out;
}

// A contiguous numpy array of exactly T, copied.
template <class T>
std::vector<T> array_of(nb::handle h) {
  auto a = nb::cast<nb::ndarray<const T, nb::c_contig, nb::device::cpu>>(h);
  const T* p = a.data();
  return std::vector<T>(p, p + a.size());
}

Vec3 vec3_of(const std::vector<float>& v, const char* what) {
  if (v.size() != 3) throw InputError(std::string(what) + " must have 3 components");
  return Vec3{v[0], v[1], v[2]};
}

// A floating body's numbers after the 16: -1 (the mark), mass, inertia 6 (xx yy zz xy xz
// yz about the centre, which is its centre of mass), rotates (0 or 1), velocity 3,
// angular velocity 3 at the start, its contacts' friction coefficient.
constexpr size_t kFloatingNumbers = 32;

BodyMotion floating_of(const std::vector<double>& m) {
  if (m.size() != kFloatingNumbers)
    throw InputError("a floating body has " + std::to_string(kFloatingNumbers) + " numbers");
  BodyMotion b;
  b.center = Vec3{float(m[0]), float(m[1]), float(m[2])};
  b.floating = 1;
  b.mass = m[17];
  for (int k = 0; k < 6; ++k) b.inertia[k] = m[18 + k];
  b.rotates = m[24] != 0.0 ? 1 : 0;
  for (int k = 0; k < 3; ++k) {
    b.v[k] = m[25 + k];
    b.w[k] = b.rotates ? m[28 + k] : 0.0;
  }
  b.friction = static_cast<float>(m[31]);
  for (double x : m)
    if (!std::isfinite(x)) throw InputError("a floating body's numbers must be finite");
  if (!(b.mass > 0.0)) throw InputError("a floating body's mass must be > 0");
  if (!(b.friction >= 0.0f)) throw InputError("a floating body's friction must be >= 0");
  const double* I = b.inertia;  // positive definite: its leading minors > 0
  const double m2 = I[0] * I[1] - I[3] * I[3];
  const double m3 = I[0] * (I[1] * I[2] - I[5] * I[5]) - I[3] * (I[3] * I[2] - I[5] * I[4]) +
                    I[4] * (I[3] * I[5] - I[1] * I[4]);
  if (b.rotates && !(I[0] > 0.0 && m2 > 0.0 && m3 > 0.0))
    throw InputError("a floating body's inertia must be positive definite");
  return b;
}

// bodies[k - 1] = (centre 3, velocity 3, omega 3, amplitude 3, frequency, phase, start,
// stop): body k's motion (body_motion.h); a keyframed path follows them: linear (0 or 1),
// the number of keys n, then n keys of (time, d 3, dd 3, theta 3, dtheta 3); a floating
// body's follow them as floating_of reads them.
std::vector<BodyMotion> bodies_of(const std::vector<std::vector<double>>& bodies) {
  std::vector<BodyMotion> out;
  for (const auto& m : bodies) {
    for (double x : m)
      if (std::isnan(x)) throw InputError("a body's motion has a NaN");
    if (m.size() > 16 && m[16] == -1.0) {
      out.push_back(floating_of(m));
      continue;
    }
    // The key count: a whole number in [1, kMaxBodyKeys] (checked before the cast).
    const double count = m.size() >= 18 ? m[17] : 0.0;
    if (m.size() >= 18 && !(count >= 1.0 && count <= kMaxBodyKeys && count == std::floor(count)))
      throw InputError("a body's keyframes must number 1 to " + std::to_string(kMaxBodyKeys));
    const size_t n_keys = static_cast<size_t>(count);
    if (m.size() != 16 && m.size() != 18 + 13 * n_keys)
      throw InputError("a body's motion has 16 numbers, or 18 + 13 per keyframe");
    auto v3 = [&](int k) { return Vec3{float(m[k]), float(m[k + 1]), float(m[k + 2])}; };
    BodyMotion b;
    b.center = v3(0);
    b.velocity = v3(3);
    b.omega = v3(6);
    b.amplitude = v3(9);
    b.frequency = float(m[12]);
    b.phase = float(m[13]);
    b.start = m[14];
    b.stop = m[15];
    if (!(b.stop > b.start)) throw InputError("a body's motion must stop after it starts");
    b.n_keys = static_cast<int>(n_keys);
    b.linear = n_keys > 0 && m[16] != 0.0 ? 1 : 0;
    for (size_t k = 0; k < n_keys; ++k) {
      const double* q = &m[18 + 13 * k];
      auto q3 = [&](int j) { return Vec3{float(q[j]), float(q[j + 1]), float(q[j + 2])}; };
      BodyKey& key = b.keys[k];
      key.time = q[0];
      key.d = q3(1);
      key.dd = q3(4);
      key.theta = q3(7);
      key.dtheta = q3(10);
      if (!std::isfinite(key.time) || (k > 0 && !(key.time > b.keys[k - 1].time)))
        throw InputError("a body's keyframe times must be finite and increasing");
    }
    out.push_back(b);
  }
  return out;
}

// The motions of body_points(_at), with every particle's body checked against them.
std::vector<BodyMotion> motions_of(Indices body, size_t n,
                                   const std::vector<std::vector<double>>& bodies) {
  if (body.shape(0) != n) throw InputError("body must give every boundary particle's body");
  std::vector<BodyMotion> motions = bodies_of(bodies);
  for (size_t b = 0; b < n; ++b)
    if (body(b) < 0 || static_cast<size_t>(body(b)) > motions.size())
      throw InputError("body index out of range");
  return motions;
}

// Where the moving bodies put boundary particles at time t, and their velocities, into
// x, v (3 floats each a particle): ref[b] is particle b's position at t = 0, body[b] its
// body (0: static, kept where it is, at rest).
void place_points(Points ref, Indices body, const std::vector<BodyMotion>& motions, double t,
                  float* x, float* v) {
  for (size_t b = 0; b < ref.shape(0); ++b) {
    const Vec3 x0{ref(b, 0), ref(b, 1), ref(b, 2)};
    const int32_t k = body(b);
    const BodyPoint q =
        k == 0 ? BodyPoint{x0, Vec3{0.0f, 0.0f, 0.0f}} : body_point(motions[k - 1], x0, t);
    std::memcpy(x + 3 * b, &q.x, 3 * sizeof(float));
    std::memcpy(v + 3 * b, &q.v, 3 * sizeof(float));
  }
}

using PointsAndVelocities = std::pair<nb::ndarray<nb::numpy, float>, nb::ndarray<nb::numpy, float>>;

// (positions, velocities) (M, 3) at time t.
PointsAndVelocities body_points(Points ref, Indices body,
                                const std::vector<std::vector<double>>& bodies, double t) {
  const size_t n = ref.shape(0);
  const std::vector<BodyMotion> motions = motions_of(body, n, bodies);
  std::vector<float> x(3 * n), v(3 * n);
  place_points(ref, body, motions, t, x.data(), v.data());
  return {to_numpy(std::move(x), {n, 3}), to_numpy(std::move(v), {n, 3})};
}

// (positions, velocities) (T, M, 3) at each of the times, the motions read once.
PointsAndVelocities body_points_at(Points ref, Indices body,
                                   const std::vector<std::vector<double>>& bodies,
                                   const std::vector<double>& times) {
  const size_t n = ref.shape(0), n_t = times.size();
  const std::vector<BodyMotion> motions = motions_of(body, n, bodies);
  std::vector<float> x(3 * n * n_t), v(3 * n * n_t);
  for (size_t i = 0; i < n_t; ++i)
    place_points(ref, body, motions, times[i], x.data() + 3 * n * i, v.data() + 3 * n * i);
  return {to_numpy(std::move(x), {n_t, n, 3}), to_numpy(std::move(v), {n_t, n, 3})};
}

class Solver {
 public:
  Solver(Points fluid_pos, Points fluid_vel, Scalars fluid_rho, Indices fluid_material,
         Points boundary_pos, Scalars boundary_rho,
         std::vector<std::tuple<float, float, float, float, float, bool>> materials, float dp,
         float h, float rho0, float c0, std::vector<float> gravity, float alpha, float delta,
         float connection_radius, float dt_ref, bool stick, std::vector<float> box_min,
         std::vector<float> box_max, double dt_fixed, double cfl, const std::string& backend,
         int threads, int device, int grid_reach, std::optional<nb::dict> local,
         bool symplectic_density, int verlet_steps, float viscosity,
         std::optional<Indices> boundary_body, std::vector<std::vector<double>> bodies,
         bool wall_extrapolated) {
    const size_t nf = fluid_pos.shape(0), nb_ = boundary_pos.shape(0);
    if (fluid_vel.shape(0) != nf || fluid_rho.shape(0) != nf || fluid_material.shape(0) != nf)
      throw InputError("fluid arrays must all have the same length");
    if (nf == 0) throw InputError("the scene has no fluid particles");
    if (boundary_rho.shape(0) != nb_) throw InputError("boundary arrays must have the same length");
    if (nf + nb_ >= (1ull << 31)) throw InputError("at most 2^31 particles");
    if (materials.empty() || materials.size() > kMaxMaterials)
      throw InputError("between 1 and " + std::to_string(kMaxMaterials) + " materials");
    if (!(dp > 0) || !(h > 0) || !(rho0 > 0) || !(c0 > 0) || !(cfl > 0))
      throw InputError("dp, h, rho0, c0 and cfl must be > 0");
    if (connection_radius > 2.0f * h)
      throw InputError("fluid.connection_radius must be at most 2h (the kernel support)");

    InitialState& s = init_;
    SphParams& p = s.params;
    p = SphParams{};
    p.dp = dp;
    p.h = h;
    p.mass = rho0 * dp * dp * dp;
    p.rho0 = rho0;
    p.c0 = c0;
    p.B = c0 * c0 * rho0 / 7.0f;
    p.gravity = vec3_of(gravity, "gravity");
    p.alpha = alpha;
    p.delta = delta;
    if (!(viscosity >= 0.0f) || !std::isfinite(viscosity))
      throw InputError("fluid.viscosity must be a finite number >= 0");
    p.nu = viscosity;
    p.symplectic_density = symplectic_density ? 1 : 0;
    p.wall_extrapolated = wall_extrapolated ? 1 : 0;
    if (verlet_steps < 0) throw InputError("verlet_steps must be >= 0 (0: the Euler step)");
    p.verlet = verlet_steps > 0 ? 1 : 0;
    p.verlet_steps = verlet_steps > 0 ? verlet_steps : 40;
    p.connection_radius = connection_radius > 0 ? connection_radius : h;
    p.dt_ref = dt_ref;
    p.stick = stick ? 1 : 0;
    p.n_materials = static_cast<int>(materials.size());
    for (size_t m = 0; m < materials.size(); ++m) {
      const auto& t = materials[m];
      p.materials[m] = Material{std::get<0>(t), std::get<1>(t), std::get<2>(t),
                                std::get<3>(t), std::get<4>(t), std::get<5>(t) ? 1 : 0};
    }
    set_material_flags(p);
    if (p.verlet) {  // a one-sweep step: nothing may need the second sweep
      bool second_sweep = p.symplectic_density || p.stick || p.merging || p.nu > 0.0f;
      for (int m = 0; m < p.n_materials; ++m)
        second_sweep =
            second_sweep || p.materials[m].xsph_eps > 0.0f || p.materials[m].correction > 0.0f;
      if (second_sweep)
        throw InputError(
            "the Verlet integrator is for Newtonian fluid: no XSPH, connections, stick, merging, "
            "viscosity (its leapfrog is unstable for it) or symplectic density");
    }
    p.n_fluid = static_cast<uint32_t>(nf);
    p.n_owned = p.n_fluid;
    p.box_min = vec3_of(box_min, "box_min");
    p.box_max = vec3_of(box_max, "box_max");
    s.time_step = TimeStepRule{dt_fixed, cfl};

    s.pos.resize(nf + nb_);
    s.velrho.resize(nf + nb_);
    for (size_t i = 0; i < nf; ++i) {
      const int32_t m = fluid_material(i);
      if (m < 0 || m >= p.n_materials) throw InputError("fluid material index out of range");
      s.pos[i] = Vec4{fluid_pos(i, 0), fluid_pos(i, 1), fluid_pos(i, 2), float(m)};
      s.velrho[i] = Vec4{fluid_vel(i, 0), fluid_vel(i, 1), fluid_vel(i, 2), fluid_rho(i)};
    }
    for (size_t b = 0; b < nb_; ++b) {
      s.pos[nf + b] = Vec4{boundary_pos(b, 0), boundary_pos(b, 1), boundary_pos(b, 2), -1.0f};
      s.velrho[nf + b] = Vec4{0.0f, 0.0f, 0.0f, std::max(boundary_rho(b), rho0)};
    }
    // A rank-local solver starts at the decomposed run's time ("time"; 0 by default).
    s.first_time = local && local->contains("time") ? nb::cast<double>((*local)["time"]) : 0.0;
    if (!std::isfinite(s.first_time)) throw InputError("local time must be finite");
    // Moving bodies: body k >= 1 of boundary particle b is boundary_body[b] (0: static);
    // boundary_pos holds their positions at t = 0 (a rank-local solver's too: it places
    // them at its start time).
    if (!bodies.empty()) {
      if (!boundary_body || boundary_body->shape(0) != nb_)
        throw InputError("boundary_body must give every boundary particle's body");
      s.bodies = bodies_of(bodies);
      s.body_ref.resize(nb_);
      for (size_t b = 0; b < nb_; ++b) {
        const int32_t body = (*boundary_body)(b);
        if (body < 0 || static_cast<size_t>(body) > bodies.size())
          throw InputError("boundary_body index out of range");
        Vec4& x = s.pos[nf + b];
        x.w = body_tag(body);
        s.body_ref[b] = make_vec4(xyz(x));
      }
      place_bodies(s, s.first_time);
    }
    // The grid covers the box and every boundary particle.
    Vec3 lo = p.box_min, hi = p.box_max;
    for (size_t b = 0; b < nb_; ++b) {
      const Vec4& x = s.pos[nf + b];
      lo = Vec3{std::min(lo.x, x.x), std::min(lo.y, x.y), std::min(lo.z, x.z)};
      hi = Vec3{std::max(hi.x, x.x), std::max(hi.y, x.y), std::max(hi.z, x.z)};
    }
    if (local) {
      apply_local(*local, lo, hi);
    } else {
      build_connections(s, p.connection_radius);
    }
    s.grid = make_grid(lo, hi, 2.0f * h, grid_reach);

    if (backend == "cpu") {
      backend_ = make_cpu_backend(s, threads);
    } else if (backend == "cuda") {
      backend_ = make_cuda_backend(s, device);
    } else {
      throw InputError("backend must be 'cpu' or 'cuda', got '" + backend + "'");
    }
  }

  void advance(double t_stop, int64_t max_steps) {
    nb::gil_scoped_release release;
    backend_->advance(t_stop, max_steps);
  }

  std::vector<double> timed_steps(int n) {
    nb::gil_scoped_release release;
    return backend_->timed_steps(n);
  }

  std::vector<std::pair<std::string, double>> stage_times() { return backend_->stage_times(); }

  nb::dict state() {
    const StepState st = backend_->state();
    nb::dict d;
    d["time"] = st.time;
    d["dt"] = st.dt;
    d["step"] = st.step;
    d["n_active"] = st.n_active;
    return d;
  }

  // Arrays of every particle by id: position, velocity, density, pressure, active flag.
  // A fluid particle that this step moved out of the box (or to NaN) is reported inactive
  // now: the next step's sort takes it out of the run (cell_key), so a frame never shows it.
  nb::dict snapshot() {
    Snapshot snap = backend_->snapshot();
    const size_t n = snap.pos.size();
    const SphParams& p = init_.params;
    for (size_t i = 0; i < p.n_fluid && i < n; ++i)
      if (snap.active[i] && !inside_box(xyz(snap.pos[i]), p.box_min, p.box_max)) snap.active[i] = 0;
    std::vector<float> x(3 * n), v(3 * n), rho(n), press(n);
    std::vector<uint8_t> active(std::move(snap.active));
    for (size_t i = 0; i < n; ++i) {
      const Vec4& a = snap.pos[i];
      const Vec4& b = snap.velrho[i];
      x[3 * i] = a.x, x[3 * i + 1] = a.y, x[3 * i + 2] = a.z;
      v[3 * i] = b.x, v[3 * i + 1] = b.y, v[3 * i + 2] = b.z;
      rho[i] = b.w;
      press[i] = tait_pressure(init_.params, b.w);
    }
    nb::dict d;
    d["position"] = to_numpy(std::move(x), {n, 3});
    d["velocity"] = to_numpy(std::move(v), {n, 3});
    d["density"] = to_numpy(std::move(rho), {n});
    d["pressure"] = to_numpy(std::move(press), {n});
    d["active"] = to_numpy(std::move(active), {n});
    return d;
  }

  // The run's full mutable state (checkpoints): numpy arrays in the backend's order.
  nb::dict save_state() {
    BackendState st = backend_->save_state();
    const size_t n = st.ids.size();
    nb::dict d;
    d["time"] = st.step.time;
    d["dt"] = st.step.dt;
    d["step"] = st.step.step;
    d["n_active"] = st.step.n_active;
    d["ids"] = to_numpy(std::move(st.ids), {n});
    d["pos"] = to_numpy(flatten(st.pos), {n, 4});
    d["velrho"] = to_numpy(flatten(st.velrho), {n, 4});
    const size_t nc_slots = st.conn_partner.size(), nc_ids = st.conn_count.size();
    d["conn_partner"] = to_numpy(std::move(st.conn_partner), {nc_slots});
    d["conn_rest"] = to_numpy(std::move(st.conn_rest), {nc_slots});
    d["conn_count"] = to_numpy(std::move(st.conn_count), {nc_ids});
    const size_t nb = st.bpartner.size();
    d["bpartner"] = to_numpy(std::move(st.bpartner), {nb});
    d["brest"] = to_numpy(std::move(st.brest), {nb});
    const size_t nc = st.bcount.size();
    d["bcount"] = to_numpy(std::move(st.bcount), {nc});
    d["bbest"] = to_numpy(std::move(st.bbest), {nc});
    if (!st.prev.empty()) d["prev"] = to_numpy(flatten(st.prev), {n, 4});
    if (!st.floating.empty()) {
      const size_t nbodies = st.floating.size() / kFloatingStateSize;
      d["floating"] = to_numpy(std::move(st.floating), {nbodies, size_t(kFloatingStateSize)});
    }
    return d;
  }

  // Each body's floating state (n_bodies, kFloatingStateSize): its centre's translation 3,
  // rotation quaternion 4 (w x y z), velocity 3, angular velocity 3, accelerations 3 + 3
  // (zeros for a body that does not float; (0, 19) when none does).
  nb::ndarray<nb::numpy, double> floating_states() {
    std::vector<double> st = backend_->floating_states();
    const size_t n = st.size() / kFloatingStateSize;
    return to_numpy(std::move(st), {n, size_t(kFloatingStateSize)});
  }

  void load_state(nb::dict d) {
    BackendState st;
    st.step.time = nb::cast<double>(d["time"]);
    st.step.dt = nb::cast<double>(d["dt"]);
    st.step.step = nb::cast<int64_t>(d["step"]);
    st.step.n_active = nb::cast<uint32_t>(d["n_active"]);
    st.ids = array_of<uint32_t>(d["ids"]);
    st.pos = vec4_of(array_of<float>(d["pos"]));
    st.velrho = vec4_of(array_of<float>(d["velrho"]));
    st.conn_partner = array_of<uint32_t>(d["conn_partner"]);
    st.conn_rest = array_of<float>(d["conn_rest"]);
    st.conn_count = array_of<uint8_t>(d["conn_count"]);
    st.bpartner = array_of<uint32_t>(d["bpartner"]);
    st.brest = array_of<float>(d["brest"]);
    st.bcount = array_of<uint8_t>(d["bcount"]);
    st.bbest = array_of<uint16_t>(d["bbest"]);
    if (d.contains("prev")) st.prev = vec4_of(array_of<float>(d["prev"]));
    if (d.contains("floating")) st.floating = array_of<double>(d["floating"]);
    backend_->load_state(st);
  }

  nb::dict connection_stats() {
    const ConnectionStats c = backend_->connection_stats();
    nb::dict d;
    d["fluid_connections"] = c.fluid_connections;
    d["boundary_connections"] = c.boundary_connections;
    d["stuck_particles"] = c.stuck_particles;
    d["connections_per_particle"] = init_.conn_stride;
    return d;
  }

  void set_time_step(double dt) {
    if (!(dt > 0.0)) throw InputError("the time step must be > 0");
    backend_->set_time_step(dt);
  }

  std::string backend_name() const { return backend_->name(); }
  std::string device() const { return backend_->device(); }
  size_t bytes_allocated() const { return backend_->bytes_allocated(); }
  uint32_t n_fluid() const { return init_.params.n_fluid; }
  uint32_t n_boundary() const { return init_.n_total() - init_.params.n_fluid; }
  float c0() const { return init_.params.c0; }
  size_t bytes_per_particle() const { return vesph::bytes_per_particle(init_); }

 private:
  // A rank-local solver of a decomposed run (vesph.distributed): connections given, not
  // built (conn_partner/conn_rest [n_fluid * conn_stride], conn_count [n_fluid]), the grid
  // over grid_min..grid_max (particles beyond it clamp into its edge cells, which keeps the
  // search exact), and fluid ids >= n_owned are ghosts that do not bound the time step.
  // Verlet: `prev` [n_total, 4] (the previous step's v, rho by id, walls after the fluid)
  // and `step` (the decomposed run's step count).
  void apply_local(nb::dict d, Vec3& lo, Vec3& hi) {
    InitialState& s = init_;
    const uint32_t nf = s.params.n_fluid;
    const int64_t n_owned = nb::cast<int64_t>(d["n_owned"]);
    if (n_owned < 0 || n_owned > nf) throw InputError("n_owned must be in [0, n_fluid]");
    s.params.n_owned = static_cast<uint32_t>(n_owned);
    lo = vec3_of(nb::cast<std::vector<float>>(d["grid_min"]), "grid_min");
    hi = vec3_of(nb::cast<std::vector<float>>(d["grid_max"]), "grid_max");
    const int64_t stride = nb::cast<int64_t>(d["conn_stride"]);
    if (stride < 0 || stride > 255) throw InputError("conn_stride must be in [0, 255]");
    s.conn_stride = static_cast<uint32_t>(stride);
    s.conn_partner = array_of<uint32_t>(d["conn_partner"]);
    s.conn_rest = array_of<float>(d["conn_rest"]);
    s.conn_count = array_of<uint8_t>(d["conn_count"]);
    const size_t slots = size_t(nf) * s.conn_stride;
    if (s.conn_partner.size() != slots || s.conn_rest.size() != slots ||
        (s.conn_count.size() != nf && !s.conn_count.empty()))
      throw InputError("local connection arrays do not match n_fluid * conn_stride");
    for (uint32_t i = 0; i < s.conn_count.size(); ++i) {
      if (s.conn_count[i] > s.conn_stride) throw InputError("conn_count above conn_stride");
      for (uint32_t c = 0; c < s.conn_count[i]; ++c)
        if (s.conn_partner[size_t(i) * s.conn_stride + c] >= nf)
          throw InputError("a local connection partner is not a fluid id");
    }
    if (s.params.verlet) {
      s.prev = vec4_of(array_of<float>(d["prev"]));
      if (s.prev.size() != s.n_total())
        throw InputError("local prev must hold n_fluid + n_boundary rows of (v, rho)");
      s.first_step = nb::cast<int64_t>(d["step"]);
    }
  }

  InitialState init_;
  std::unique_ptr<Backend> backend_;
};

int openmp_threads() {
#ifdef _OPENMP
  return omp_get_max_threads();
#else
  return 1;
#endif
}

}  // namespace
}  // namespace vesph

NB_MODULE(_core, m) {
  using namespace vesph;
  m.doc() = "vesph core: viscoelastic SPH solver backends";
  nb::register_exception_translator([](const std::exception_ptr& p, void*) {
    try {
      std::rethrow_exception(p);
    } catch (const InputError& e) {
      PyErr_SetString(PyExc_ValueError, e.what());
    } catch (const BackendError& e) {
      PyErr_SetString(PyExc_RuntimeError, e.what());
    }
  });
  nb::class_<Solver>(m, "Solver")
      .def(nb::init<Points, Points, Scalars, Indices, Points, Scalars,
                    std::vector<std::tuple<float, float, float, float, float, bool>>, float, float,
                    float, float, std::vector<float>, float, float, float, float, bool,
                    std::vector<float>, std::vector<float>, double, double, const std::string&, int,
                    int, int, std::optional<nb::dict>, bool, int, float, std::optional<Indices>,
                    std::vector<std::vector<double>>, bool>(),
           "fluid_pos"_a, "fluid_vel"_a, "fluid_rho"_a, "fluid_material"_a, "boundary_pos"_a,
           "boundary_rho"_a, "materials"_a, "dp"_a, "h"_a, "rho0"_a, "c0"_a, "gravity"_a, "alpha"_a,
           "delta"_a, "connection_radius"_a, "dt_ref"_a, "stick"_a, "box_min"_a, "box_max"_a,
           "dt_fixed"_a, "cfl"_a, "backend"_a = "cpu", "threads"_a = 0, "device"_a = 0,
           "grid_reach"_a = 1, "local"_a = nb::none(), "symplectic_density"_a = false,
           "verlet_steps"_a = 0, "viscosity"_a = 0.0f, "boundary_body"_a = nb::none(),
           "bodies"_a = std::vector<std::vector<double>>{}, "wall_extrapolated"_a = false)
      .def("set_time_step", &Solver::set_time_step, "dt"_a,
           "Replace the step the next advance takes (s).")
      .def("advance", &Solver::advance, "t_stop"_a, "max_steps"_a,
           "Step while time < t_stop, at most max_steps steps (releases the GIL).")
      .def("timed_steps", &Solver::timed_steps, "n"_a,
           "Run n steps; each one's duration in ms (CUDA events on the GPU).")
      .def("stage_times", &Solver::stage_times,
           "(stage, ms) pairs: the wall time of each stage run since the last call, which "
           "starts the sums again; empty on the GPU (its step is asynchronous).")
      .def("state", &Solver::state)
      .def("snapshot", &Solver::snapshot)
      .def("connection_stats", &Solver::connection_stats)
      .def("save_state", &Solver::save_state)
      .def("load_state", &Solver::load_state, "state"_a)
      .def("floating_states", &Solver::floating_states,
           "Each body's floating state (n_bodies, 19): translation of its centre of mass 3, "
           "rotation quaternion 4 (w x y z), velocity 3, angular velocity 3, acceleration 3, "
           "angular acceleration 3; zeros for a body that does not float.")
      .def_prop_ro("backend", &Solver::backend_name)
      .def_prop_ro("device", &Solver::device)
      .def_prop_ro("bytes_allocated", &Solver::bytes_allocated)
      .def_prop_ro("n_fluid", &Solver::n_fluid)
      .def_prop_ro("n_boundary", &Solver::n_boundary)
      .def_prop_ro("c0", &Solver::c0)
      .def_prop_ro("bytes_per_particle", &Solver::bytes_per_particle);
  m.attr("max_boundary_connections") = kMaxBoundaryConnections;
  m.attr("merge_spare_slots") = kMergeSpareSlots;
  m.attr("connection_radius_slack") = kConnectionRadiusSlack;
  m.attr("max_connection_slots") = kMaxConnectionSlots;
  m.attr("max_grid_cells") = kMaxGridCells;
  m.attr("max_body_keys") = kMaxBodyKeys;
  m.attr("viscous_step_factor") = kViscousStepFactor;
  m.def("cuda_compiled", &cuda_compiled);
  m.def("cuda_device_count", &cuda_device_count);
  m.def("cuda_device_error", &cuda_device_error);
  m.def("cuda_device_name", &cuda_device_name, "device"_a = 0);
  m.def("openmp_threads", &openmp_threads);
  m.def("cpu_lane_isa", [] { return std::string(cpu_lane_isa()); });
  m.def("body_points", &body_points, "ref"_a, "body"_a, "bodies"_a, "t"_a,
        "(positions, velocities) (M, 3) of boundary particles at time t: ref their positions "
        "at t = 0, body their bodies (0: static), bodies the motions as Solver takes them.");
  m.def("body_points_at", &body_points_at, "ref"_a, "body"_a, "bodies"_a, "times"_a,
        "As body_points at each of the times: (positions, velocities) (T, M, 3).");
}
