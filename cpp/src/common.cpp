// Parts of a run shared by every backend: grid geometry, initial connections, time step.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "cpu/counting_sort.h"
#include "vesph/neighbors/cell_grid.h"
#include "vesph/physics/connections_takahashi2016.h"
#include "vesph/sim/backend.h"
#include "vesph/sim/particle_views.h"
#include "vesph/sim/setup.h"

namespace vesph {

int grid_clip_setting(int backend_default) {
  const char* clip = std::getenv("VESPH_GRID_CLIP");
  if (!clip || !clip[0]) return backend_default;
  return clip[0] == '0' ? 0 : 1;
}

bool env_switch_on(const char* name) {
  const char* e = std::getenv(name);
  return !(e && e[0] == '0');
}

bool pred_by_id_setting(const InitialState& init) {
  return init.conn_stride > 0 && !init.conn_count.empty() && env_switch_on("VESPH_PRED_BY_ID");
}

uint32_t neighbor_list_cap_setting(const SphParams& p, const char* env, bool default_on,
                                   uint32_t default_cap) {
  if (p.verlet) return 0;  // one sweep per step: nothing would replay the lists
  const char* e = std::getenv(env);
  if (e && e[0]) {
    char* end = nullptr;
    const long v = std::strtol(e, &end, 10);
    if (end != e && v == 0) return 0;
    if (end != e && v > 1) return static_cast<uint32_t>(std::min(v, 65000L));
    if (end != e && v == 1) default_on = true;  // else not a number: the default
  }
  if (!default_on) return 0;
  if (default_cap > 0) return default_cap;
  return neighbor_row_length(p);
}

uint32_t neighbor_row_length(const SphParams& p) {
  const double q = 2.0 * double(p.h) / double(p.dp);
  const double at_rest = 4.0 / 3.0 * 3.14159265358979 * q * q * q;
  return static_cast<uint32_t>(std::min(65000.0, std::ceil(1.5 * at_rest) + 16.0));
}

std::size_t neighbor_list_bytes(const SphParams& p, uint32_t cap) {
  return cap ? std::size_t(p.n_fluid) * (std::size_t(cap) * sizeof(uint32_t) + sizeof(uint16_t))
             : 0;
}

GridGeometry make_grid(const Vec3& box_min, const Vec3& box_max, float radius, int reach) {
  if (!(radius > 0.0f)) throw InputError("grid cell size must be > 0");
  if (reach < 1 || reach > 3) throw InputError("grid reach must be 1, 2 or 3");
  // A hair wider than radius / reach: cell_of's rounding can put two points just under the
  // radius apart reach + 1 cells apart with exact cells (e.g. 0.00800000038 and
  // 0.0120000001 at radius 0.004, reach 1); 2^-20 wider keeps every pair within reach.
  const float cell = radius / static_cast<float>(reach) * (1.0f + 1.0f / 1048576.0f);
  GridGeometry g;
  g.reach = reach;
  g.clip = 0;  // the whole stencil; each backend sets its own (grid_clip_setting)
  g.cell = cell;
  g.inv_cell = 1.0f / cell;
  // One cell of margin on every side keeps clamped particles in real cells.
  g.origin = Vec3{box_min.x - cell, box_min.y - cell, box_min.z - cell};
  // Counted in double first: a huge domain's cell counts do not fit an int.
  auto cells = [&](float lo, float hi) { return std::ceil(double(hi - lo) / cell) + 2.0; };
  const double cx = cells(box_min.x, box_max.x), cy = cells(box_min.y, box_max.y),
               cz = cells(box_min.z, box_max.z);
  const double n = cx * cy * cz;
  if (!(n <= kMaxGridCells)) {
    char count[32], most[32];
    std::snprintf(count, sizeof count, n < 1e15 ? "%.0f" : "%.3g", n);
    std::snprintf(most, sizeof most, "%.0f", kMaxGridCells);
    throw InputError(std::string("the neighbour grid would have ") + count + " cells (at most " +
                     most +
                     "): the domain is too large for this particle spacing "
                     "(domain.min, domain.max, simulation.dp)");
  }
  g.nx = static_cast<int>(cx);
  g.ny = static_cast<int>(cy);
  g.nz = static_cast<int>(cz);
  return g;
}

void build_connections(InitialState& init, float radius) {
  const SphParams& p = init.params;
  bool any = false;
  for (int m = 0; m < p.n_materials; ++m)
    any = any || p.materials[m].correction > 0.0f || p.materials[m].merge;
  const uint32_t n_fluid = p.n_fluid;
  init.conn_stride = 0;
  init.conn_partner.clear();
  init.conn_rest.clear();
  init.conn_count.assign(any ? n_fluid : 0, 0);
  if (!any || n_fluid == 0) return;

  // Pairs at the radius are connected (kConnectionRadiusSlack): a lattice shell at it (dp,
  // 2 dp: the default radius h at h_factor 2) was connected about half (47% at dp), unevenly
  // by direction, as float32 rounding of the positions fell.
  radius *= 1.0f + kConnectionRadiusSlack;
  // Bin the fluid by cells at least `radius` wide and gather the 27-cell neighbourhood. At
  // least h wide: cells of a radius under h (down to dp) had up to 8x the step grid's cells
  // (cells of h at reach 2), so a domain whose step grid fits was refused here. The rows
  // are the same whatever the cells (sorted by partner below).
  const GridGeometry geo = make_grid(p.box_min, p.box_max, std::max(radius, p.h));
  std::vector<uint32_t> keys(n_fluid), perm, start;
  std::vector<Vec4> sorted(n_fluid);
  for (uint32_t i = 0; i < n_fluid; ++i) {
    int cx, cy, cz;
    geo.cell_of(xyz(init.pos[i]), &cx, &cy, &cz);
    keys[i] = geo.index(cx, cy, cz);
  }
  CountingSort().sort(keys, geo.n_cells(), perm, start);
  for (uint32_t s = 0; s < n_fluid; ++s) sorted[s] = init.pos[perm[s]];
  const GridView grid{geo, start.data()};
  const float r2max = radius * radius;

  // Two passes over the same neighbour query: count (for the stride), then fill, so a
  // run of 10^8 particles needs no per-particle allocation.
  std::vector<uint32_t> count(n_fluid, 0);
#pragma omp parallel for schedule(dynamic, 4096)
  for (int64_t s = 0; s < static_cast<int64_t>(n_fluid); ++s) {
    uint32_t c = 0;
    grid.for_each_neighbor(static_cast<uint32_t>(s), xyz(sorted[s]), sorted.data(), r2max,
                           [&](uint32_t, const Vec4&, const Vec3&, float) { ++c; });
    count[perm[s]] = c;
  }
  uint32_t stride = 0;
  for (uint32_t c : count) stride = std::max(stride, c);
  if (p.merging) stride += kMergeSpareSlots;  // room for connections made on contact
  if (stride > kMaxConnectionSlots)
    throw InputError("fluid.connection_radius gives " + std::to_string(stride) +
                     " connections per particle (at most " + std::to_string(kMaxConnectionSlots) +
                     ")");
  init.conn_stride = stride;
  init.conn_partner.assign(size_t(n_fluid) * stride, 0u);
  init.conn_rest.assign(size_t(n_fluid) * stride, 0.0f);
#pragma omp parallel for schedule(dynamic, 4096)
  for (int64_t s = 0; s < static_cast<int64_t>(n_fluid); ++s) {
    const uint32_t id = perm[s];
    uint32_t* row = &init.conn_partner[size_t(id) * stride];
    uint32_t c = 0;
    grid.for_each_neighbor(
        static_cast<uint32_t>(s), xyz(sorted[s]), sorted.data(), r2max,
        [&](uint32_t j, const Vec4&, const Vec3&, float) { row[c++] = perm[j]; });
    std::sort(row, row + c);  // by partner id: the same order whatever the grid
    init.conn_count[id] = static_cast<uint8_t>(c);
    for (uint32_t k = 0; k < c; ++k)
      init.conn_rest[size_t(id) * stride + k] = norm(xyz(init.pos[id]) - xyz(init.pos[row[k]]));
  }
}

namespace {

// Marks near[c] = 1 for every cell c of the stencil around x's cell (the cells whose
// queries can reach a particle at x): GridView::near of the walls.
void mark_stencil(const GridGeometry& geo, const Vec3& x, uint8_t* near) {
  int cx, cy, cz;
  geo.cell_of(x, &cx, &cy, &cz);
  const int R = geo.reach;
  for (int z = std::max(cz - R, 0); z <= std::min(cz + R, geo.nz - 1); ++z)
    for (int y = std::max(cy - R, 0); y <= std::min(cy + R, geo.ny - 1); ++y)
      for (int xx = std::max(cx - R, 0); xx <= std::min(cx + R, geo.nx - 1); ++xx)
        near[geo.index(xx, y, z)] = 1;
}

}  // namespace

BoundaryLayout sort_boundary(const InitialState& init) {
  const GridGeometry& geo = init.grid;
  const uint32_t nf = init.params.n_fluid, nb = init.n_total() - nf;
  check_bodies(init);
  std::vector<uint32_t> keys(nb), perm;
  for (uint32_t b = 0; b < nb; ++b) keys[b] = boundary_cell_key(geo, init.pos[nf + b]);
  BoundaryLayout out;
  CountingSort().sort(keys, geo.n_cells(), perm, out.cell_start);
  out.order.resize(nb);
  for (uint32_t s = 0; s < nb; ++s) out.order[s] = nf + perm[s];
  // Cells whose (2 reach + 1)^3 stencil holds a boundary particle; with moving bodies also
  // those of the static walls alone (the part that a step's re-sort starts from).
  out.near.assign(geo.n_cells(), 0);
  if (!init.bodies.empty()) out.static_near.assign(geo.n_cells(), 0);
  for (uint32_t b = 0; b < nb; ++b) {
    const Vec4& x = init.pos[nf + b];
    mark_stencil(geo, xyz(x), out.near.data());
    if (!out.static_near.empty() && body_of(x) == 0)
      mark_stencil(geo, xyz(x), out.static_near.data());
  }
  return out;
}

void check_bodies(const InitialState& init) {
  const uint32_t nf = init.params.n_fluid, nb = init.n_total() - nf;
  const size_t n_bodies = init.bodies.size();
  if (n_bodies > static_cast<size_t>(kMaxBodies))
    throw InputError("at most " + std::to_string(kMaxBodies) + " moving bodies");
  if (n_bodies > 0 && init.body_ref.size() != nb)
    throw InputError("body_ref must hold every boundary particle's start position");
  for (const BodyMotion& m : init.bodies)
    if (m.n_keys < 0 || m.n_keys > kMaxBodyKeys)
      throw InputError("a body's keyframes must number 0 to " + std::to_string(kMaxBodyKeys));
  for (uint32_t b = 0; b < nb; ++b) {
    const int body = body_of(init.pos[nf + b]);
    if (body < 0 || static_cast<size_t>(body) > n_bodies)
      throw InputError("a boundary particle's body index is out of range");
  }
}

MovingSortTables moving_sort_tables(const InitialState& init,
                                    const std::vector<uint32_t>& state_ids) {
  const GridGeometry& geo = init.grid;
  const uint32_t nf = init.params.n_fluid, nb = init.n_total() - nf;
  MovingSortTables t;
  std::vector<uint32_t> count(size_t(geo.n_cells()) + 2, 0u);
  for (uint32_t i = 0; i < nb; ++i) {
    const uint32_t id = state_ids[i];
    if (id < nf) throw InputError("a state's first n_boundary indices must hold the boundary");
    const Vec4& x = init.pos[id];
    if (body_of(x) != 0) {
      t.mid.push_back(id - nf);
      continue;
    }
    const uint32_t key = boundary_cell_key(geo, x);
    if (!t.skey.empty() && key < t.skey.back())
      throw InputError("a state's static walls are not in their sorted order");
    t.skey.push_back(key);
    t.sid.push_back(id - nf);
    ++count[key + 1];
  }
  t.sstart.resize(count.size());
  uint32_t sum = 0;
  for (size_t c = 0; c < count.size(); ++c) t.sstart[c] = sum += count[c];
  t.box_lo.assign(init.bodies.size(), Vec3{1e30f, 1e30f, 1e30f});
  t.box_hi.assign(init.bodies.size(), Vec3{-1e30f, -1e30f, -1e30f});
  for (uint32_t b = 0; b < nb && !init.body_ref.empty(); ++b) {
    const int body = body_of(init.pos[nf + b]);
    if (body == 0) continue;
    const Vec4& x = init.body_ref[b];
    Vec3& lo = t.box_lo[body - 1];
    Vec3& hi = t.box_hi[body - 1];
    lo = Vec3{std::min(lo.x, x.x), std::min(lo.y, x.y), std::min(lo.z, x.z)};
    hi = Vec3{std::max(hi.x, x.x), std::max(hi.y, x.y), std::max(hi.z, x.z)};
  }
  return t;
}

void place_bodies(InitialState& init, double t) {
  const uint32_t nf = init.params.n_fluid, nb = init.n_total() - nf;
  check_bodies(init);
  for (uint32_t b = 0; b < nb; ++b) {
    Vec4& x = init.pos[nf + b];
    const int body = body_of(x);
    if (body == 0) continue;
    const BodyPoint p = body_point(init.bodies[body - 1], xyz(init.body_ref[b]), t);
    x = make_vec4(p.x, x.w);
    init.velrho[nf + b] = make_vec4(p.v, init.velrho[nf + b].w);
  }
}

void initial_layout(const InitialState& init, const BoundaryLayout& layout,
                    std::vector<uint32_t>& ids, std::vector<Vec4>& pos, std::vector<Vec4>& velrho,
                    std::vector<Vec4>* prev) {
  const uint32_t n = init.n_total(), nf = init.params.n_fluid, nb = n - nf;
  ids.resize(n);
  pos.resize(n);
  velrho.resize(n);
  // v^{-1} = v^0 on a fresh start (its first step is an Euler step).
  const std::vector<Vec4>& prev_by_id = init.prev.empty() ? init.velrho : init.prev;
  if (prev) prev->resize(n);
  for (uint32_t i = 0; i < n; ++i) {
    ids[i] = i < nb ? layout.order[i] : i - nb;
    pos[i] = init.pos[ids[i]];
    velrho[i] = init.velrho[ids[i]];
    if (prev) (*prev)[i] = prev_by_id[ids[i]];
  }
}

ConnectionStats count_connections(const InitialState& init, const std::vector<int32_t>& index_of_id,
                                  uint32_t n_active, const std::vector<Vec4>& pos,
                                  const std::vector<uint32_t>& conn_partner,
                                  const std::vector<float>& conn_rest,
                                  const std::vector<uint8_t>& conn_count,
                                  const std::vector<uint8_t>& bcount) {
  const SphParams& p = init.params;
  auto active = [&](uint32_t id) {
    const uint32_t i = static_cast<uint32_t>(index_of_id[id]);
    return i < n_active && (id >= p.n_fluid || inside_box(xyz(pos[i]), p.box_min, p.box_max));
  };
  ConnectionStats c;
  const size_t stride = init.conn_stride;
  for (uint32_t id = 0; id < conn_count.size(); ++id) {
    if (!active(id)) continue;
    for (uint32_t k = 0; k < conn_count[id]; ++k)
      c.fluid_connections +=
          conn_rest[id * stride + k] >= 0.0f && active(conn_partner[id * stride + k]) ? 1 : 0;
  }
  for (uint32_t id = 0; id < bcount.size(); ++id) {  // by id; a removed particle's row stays
    if (!active(id)) continue;
    c.boundary_connections += bcount[id];
    c.stuck_particles += bcount[id] > 0 ? 1 : 0;
  }
  return c;
}

bool any_floating(const std::vector<BodyMotion>& bodies) {
  for (const BodyMotion& m : bodies)
    if (m.floating) return true;
  return false;
}

std::vector<double> floating_states(const std::vector<BodyMotion>& bodies) {
  if (!any_floating(bodies)) return {};
  std::vector<double> out(bodies.size() * kFloatingStateSize, 0.0);
  for (size_t b = 0; b < bodies.size(); ++b)
    if (bodies[b].floating) floating_state_of(bodies[b], &out[b * kFloatingStateSize]);
  return out;
}

void load_floating_states(const std::vector<double>& states, std::vector<BodyMotion>* bodies) {
  for (size_t b = 0; b < bodies->size(); ++b)
    if ((*bodies)[b].floating) set_floating_state(&(*bodies)[b], &states[b * kFloatingStateSize]);
}

void check_state(const InitialState& init, const BackendState& st) {
  const uint32_t n = init.n_total(), nf = init.params.n_fluid;
  const size_t nb_conn = init.params.stick ? size_t(nf) * kMaxBoundaryConnections : 0;
  if (st.ids.size() != n || st.pos.size() != n || st.velrho.size() != n)
    throw InputError("checkpoint holds " + std::to_string(st.ids.size()) + " ids, " +
                     std::to_string(st.pos.size()) + " positions and " +
                     std::to_string(st.velrho.size()) + " velocities; the scene has " +
                     std::to_string(n) + " particles");
  if (st.step.n_active > n || st.step.n_active < n - nf)
    throw InputError("checkpoint's count of particles in the run is not in the scene's range");
  if (st.conn_partner.size() != init.conn_partner.size() ||
      st.conn_rest.size() != init.conn_rest.size() ||
      st.conn_count.size() != init.conn_count.size())
    throw InputError("checkpoint connections do not match the scene");
  if (st.bpartner.size() != nb_conn || st.brest.size() != nb_conn ||
      st.bcount.size() != (init.params.stick ? nf : 0) ||
      st.bbest.size() != (init.params.stick ? nf : 0))
    throw InputError("checkpoint boundary connections do not match the scene's stick setting");
  if (st.prev.size() != (init.params.verlet ? n : 0))
    throw InputError(init.params.verlet
                         ? "checkpoint has no previous-step state for the Verlet integrator"
                         : "checkpoint holds Verlet state, the scene's integrator is not Verlet");
  if (st.floating.size() !=
      (any_floating(init.bodies) ? init.bodies.size() * kFloatingStateSize : 0))
    throw InputError("checkpoint's floating bodies do not match the scene's");
  for (double x : st.floating)
    if (!std::isfinite(x)) throw InputError("checkpoint's floating body state is not finite");
  if (!(std::isfinite(st.step.time) && std::isfinite(st.step.dt) && st.step.dt > 0.0))
    throw InputError("checkpoint's time is not finite or its time step not a finite number > 0");
  // Indices the step follows unchecked: a wrong one would read out of bounds.
  const size_t stride = init.conn_stride;
  for (uint32_t id = 0; id < st.conn_count.size(); ++id) {
    if (st.conn_count[id] > stride)
      throw InputError("checkpoint holds more connections per particle than its slots");
    for (uint32_t k = 0; k < st.conn_count[id]; ++k) {
      if (st.conn_partner[id * stride + k] >= nf)
        throw InputError("checkpoint holds a connection to a particle that is not fluid");
      if (!std::isfinite(st.conn_rest[id * stride + k]))
        throw InputError("checkpoint holds a non-finite rest length");
    }
  }
  for (uint32_t id = 0; id < st.bcount.size(); ++id) {
    if (st.bcount[id] > kMaxBoundaryConnections)
      throw InputError("checkpoint holds more wall connections per particle than its slots");
    for (uint32_t k = 0; k < st.bcount[id]; ++k) {
      const uint32_t b = st.bpartner[size_t(id) * kMaxBoundaryConnections + k];
      if (b < nf || b >= n)
        throw InputError("checkpoint holds a wall connection to a particle that is not a wall");
      if (!std::isfinite(st.brest[size_t(id) * kMaxBoundaryConnections + k]))
        throw InputError("checkpoint holds a non-finite rest length");
    }
  }
  std::vector<uint8_t> seen(n, 0);
  for (uint32_t i = 0; i < n; ++i) {
    if (st.ids[i] >= n || seen[st.ids[i]]) throw InputError("checkpoint ids are not a permutation");
    seen[st.ids[i]] = 1;
    // Walls never move and keep their index range.
    if ((i < n - nf) != (st.ids[i] >= nf))
      throw InputError("checkpoint layout does not match the scene's boundary");
    if (st.ids[i] < nf && !(st.pos[i].w >= 0.0f && st.pos[i].w < float(init.params.n_materials)))
      throw InputError("checkpoint holds a material that is not the scene's (particle id " +
                       std::to_string(st.ids[i]) + ")");
    // Particles in the run (walls, then the fluid still in the domain) are finite: a NaN
    // would only show as a blow-up frames later.
    if (i < st.step.n_active) {
      const Vec4 &x = st.pos[i], &v = st.velrho[i];
      if (!(std::isfinite(x.x) && std::isfinite(x.y) && std::isfinite(x.z) && std::isfinite(v.x) &&
            std::isfinite(v.y) && std::isfinite(v.z) && std::isfinite(v.w) && v.w > 0.0f))
        throw InputError(
            "checkpoint holds a non-finite position or velocity, or a density not > 0 "
            "(particle id " +
            std::to_string(st.ids[i]) + ")");
    }
  }
}

std::size_t bytes_per_particle(const InitialState& init) {
  // Double-buffered pos, velrho, id; v*, its m / rho, dt bound, P/rho^2, index_of_id, key,
  // permutation.
  std::size_t b = 2 * (16 + 16 + 4) + 16 + 4 + 4 + 4 + 4 + 4 + 4;
  // Verlet: the previous step's v, rho (state and sorted), and no v* or its m / rho.
  if (init.params.verlet) b = b + 2 * 16 - (16 + 4);
  const double fluid_share =
      init.n_total() ? double(init.params.n_fluid) / double(init.n_total()) : 1.0;
  std::size_t conn = init.conn_stride * (4 + 4) + 1 + (init.params.merging ? 1 + 4 + 1 + 2 : 0) +
                     (pred_by_id_setting(init) ? 16 : 0);  // pred_by_id
  if (init.params.stick) conn += kMaxBoundaryConnections * (4 + 4) + 1 + 2;
  // Moving bodies: per boundary particle its start position, and its keys and order in
  // the step's sort.
  const std::size_t moving = init.bodies.empty() ? 0 : 16 + 4 * 4;
  return b + static_cast<std::size_t>(std::ceil(conn * fluid_share) +
                                      std::ceil(moving * (1.0 - fluid_share)));
}

}  // namespace vesph
