"""Physics of the whole solver (CPU backend): conservation, rest, connections, the paper's
behaviours, determinism. Each test can fail; tolerances are stated with their reason."""

from __future__ import annotations

import numpy as np
import pytest

import vesph
from vesph.scene import scene_from_dict


def free_box_scene(velocity=(0.0, 0.0, 0.0), correction=0.01, n=8, dp=0.01, **extra):
    """A cube of n^3 fluid particles floating in a closed box: no walls, no gravity."""
    side = n * dp
    data = {
        "name": "free_box",
        "simulation": {"dp": dp, "end_time": 1.0, "output_interval": 0.0,
                       "gravity": [0.0, 0.0, 0.0]},
        "fluid": {"c0": 10.0, "correction": correction, "xsph_eps": 0.5,
                  "shapes": [{"type": "box", "min": [0.1, 0.1, 0.1],
                              "max": [0.1 + side, 0.1 + side, 0.1 + side],
                              "velocity": list(velocity)}]},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [0.3, 0.3, 0.3], "walls": []},
    }
    for key, value in extra.items():
        section, name = key.split("__")
        data[section][name] = value
    return scene_from_dict(data)


def drop(correction, stick, dp=0.03, t_end=0.9):
    """The sphere drop at test resolution; returns times, centre height, lowest particle."""
    scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"), overrides={
        "simulation.dp": dp, "fluid.correction": correction, "domain.stick": stick})
    sim = vesph.Simulation(scene, backend="cpu")
    rows = []
    for t in np.arange(0.02, t_end + 1e-9, 0.02):
        sim.advance_to(t)
        z = sim.positions()[:, 2]
        rows.append((sim.time, z.mean(), z.min(), z.max()))
    return np.array(rows), sim


def test_linear_momentum_conserved_without_walls_and_gravity():
    scene = free_box_scene(velocity=(0.2, -0.1, 0.05))
    sim = vesph.Simulation(scene, backend="cpu")
    v0 = sim.velocities().astype(np.float64)
    p0 = v0.sum(axis=0)
    scale = np.abs(v0).sum()
    sim.step(200)
    v = sim.velocities().astype(np.float64)
    assert sim.removed_count == 0
    # Pressure, XSPH and connection terms are antisymmetric: momentum is conserved up to
    # float32 round-off of N velocities (N ~ 512, relative ~1e-7 each).
    assert np.abs(v.sum(axis=0) - p0).max() < 1e-5 * scale


def test_momentum_conserved_with_internal_motion():
    # Two halves moving toward each other: strong pressure and connection forces.
    scene = free_box_scene(correction=0.05)
    scene2 = scene.with_overrides({"fluid.shapes.0.max": [0.14, 0.18, 0.18],
                                   "fluid.shapes.0.velocity": [0.5, 0.0, 0.0]})
    data = scene2.to_dict()
    data["fluid"]["shapes"].append({"type": "box", "min": [0.14, 0.1, 0.1],
                                    "max": [0.18, 0.18, 0.18], "velocity": [-0.5, 0.2, 0.0]})
    sim = vesph.Simulation(scene_from_dict(data), backend="cpu")
    v0 = sim.velocities().astype(np.float64)
    p0 = v0.sum(axis=0)
    scale = np.abs(v0).sum()
    sim.step(300)
    v = sim.velocities().astype(np.float64)
    assert np.abs(v - v0).max() > 0.05  # the halves really interacted
    assert np.abs(v.sum(axis=0) - p0).max() < 2e-5 * scale


@pytest.mark.parametrize("extra", [
    {},
    # The Verlet integrator (Newtonian: no XSPH, no connections) moves it exactly as well.
    {"correction": 0.0, "simulation__integrator": "verlet", "fluid__xsph_eps": 0.0},
], ids=["euler", "verlet"])
def test_uniform_motion_is_unchanged(extra):
    # Uniform v: v_ij = 0 for every pair, rho stays rho0, P = 0, XSPH sum and stretch 0.
    sim = vesph.Simulation(free_box_scene(velocity=(0.3, -0.2, 0.1), **extra), backend="cpu")
    x0 = sim.positions().astype(np.float64)
    sim.step(50)
    v = sim.velocities()
    np.testing.assert_allclose(v, np.tile([0.3, -0.2, 0.1], (len(v), 1)), atol=1e-6)
    np.testing.assert_allclose(sim.densities(), 1000.0, rtol=1e-6)
    shift = sim.positions() - x0
    np.testing.assert_allclose(shift, np.tile(np.array([0.3, -0.2, 0.1]) * sim.time,
                                              (len(v), 1)), atol=1e-5)


def test_connections_resist_stretching():
    # Two halves pulled apart: with connections they separate less than without.
    def spread(c, vx):
        scene = free_box_scene(correction=c, n=8)
        data = scene.to_dict()
        data["fluid"]["shapes"][0]["max"] = [0.14, 0.18, 0.18]
        data["fluid"]["shapes"][0]["velocity"] = [-vx, 0.0, 0.0]
        data["fluid"]["shapes"].append({"type": "box", "min": [0.14, 0.1, 0.1],
                                        "max": [0.18, 0.18, 0.18], "velocity": [vx, 0.0, 0.0]})
        data["fluid"]["xsph_eps"] = 0.0
        sim = vesph.Simulation(scene_from_dict(data), backend="cpu")
        sim.advance_to(0.05)
        return np.ptp(sim.positions()[:, 0])

    # Pulled apart: c = 0.05 holds the halves together much better than c = 0.
    # (That a compressed connection does not push is the C++ unit test
    # Connections.StretchedPullsCompressedDoesNot.)
    assert spread(0.05, 0.5) < spread(0.0, 0.5) - 0.01


def test_still_water_stays_at_rest_with_hydrostatic_pressure(scenes_dir):
    scene = vesph.load_scene(scenes_dir / "still_water.toml",
                             overrides={"simulation.dp": 0.01})
    sim = vesph.Simulation(scene, backend="cpu")
    sim.advance_to(0.3)
    x, v, p = sim.positions(), sim.velocities(), sim.pressures()
    g, rho0 = 9.81, 1000.0
    top = sim.initial.fluid_positions[:, 2].max() + sim.initial.dp / 2
    speed = np.linalg.norm(v, axis=1)
    # At rest: residual speeds small against the free-fall speed over the column sqrt(2 g H).
    assert np.percentile(speed, 95) < 0.02 * np.sqrt(2 * g * top)
    assert sim.removed_count == 0
    # Pressure: layer means against rho0 g (H - z), away from the free surface layer.
    z = x[:, 2]
    errs = []
    for z0 in np.arange(0.02, top - 0.04, 0.02):
        sel = np.abs(z - z0) < 0.01
        expected = rho0 * g * (top - z0)
        errs.append(abs(p[sel].mean() - expected) / (rho0 * g * top))
    assert max(errs) < 0.05, errs


@pytest.fixture(scope="module")
def drops():
    return {
        "c0.01": drop(0.01, False),
        "c0.0005": drop(0.0005, False),
        "stick": drop(0.01, True),
    }


def _after_landing(rows):
    """Index of the first impact (deepest centre of mass) and the floor contact height."""
    land = int(np.argmin(rows[: len(rows) * 2 // 3, 1]))
    return land, rows[land, 2]


def test_sphere_bounces_with_stick_off(drops):
    rows, sim = drops["c0.01"]
    land, contact = _after_landing(rows)
    dp = sim.initial.dp
    # After the impact the centre of mass rises again by more than 5 cm ...
    assert rows[land:, 1].max() > rows[land, 1] + 0.05
    # ... and the blob lifts off the floor (measured at dp = 0.03: 0.57 dp).
    assert rows[land:, 2].max() > contact + 0.4 * dp
    assert sim.removed_count == 0


def test_stiffer_gel_keeps_more_height(drops):
    stiff, soft = drops["c0.01"][0], drops["c0.0005"][0]
    late = slice(len(stiff) // 2, None)
    # Height of the blob (top particle) after landing: c = 0.01 stays taller than c = 0.0005.
    assert stiff[late, 3].mean() > soft[late, 3].mean() + 0.03


def test_sticky_sphere_stays_on_the_floor(drops):
    rows, sim = drops["stick"]
    free = drops["c0.01"][0]
    land, contact = _after_landing(rows)
    dp = sim.initial.dp
    # Its lowest particles stay on the floor (measured: within 0.1 dp of the contact) ...
    lift = rows[land:, 2].max() - contact
    assert lift < 0.2 * dp
    # ... where the same sphere without stick lifts off, and rebounds less high.
    assert free[land:, 2].max() - free[land, 2] > lift + 0.3 * dp
    assert rows[land:, 1].max() < free[land:, 1].max() - 0.01
    stats = sim.connection_stats()
    assert stats["stuck_particles"] > 0 and stats["boundary_connections"] > 0


def test_thread_count_does_not_change_results():
    scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"),
                             overrides={"simulation.dp": 0.03, "domain.stick": True})
    a = vesph.Simulation(scene, backend="cpu", threads=1)
    b = vesph.Simulation(scene, backend="cpu", threads=2)
    a.advance_to(0.25)
    b.advance_to(0.25)
    assert a.step_count == b.step_count
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())
    np.testing.assert_array_equal(a.densities(), b.densities())


def test_particles_leaving_the_domain_are_removed():
    # A box thrown at an open face leaves the domain: counted, never a crash.
    scene = free_box_scene(velocity=(3.0, 0.0, 0.0), n=4)
    sim = vesph.Simulation(scene, backend="cpu")
    n0 = sim.fluid_count
    lo, hi = sim.initial.box_min, sim.initial.box_max
    while sim.removed_count == 0 and sim.time < 0.15:
        sim.step()
        # A particle is out of the run (and out of every frame) from the step that moved it
        # out of the box, not only from the next step's sort.
        x = sim.positions()
        assert np.all((x >= lo) & (x <= hi)), sim.step_count
    assert sim.removed_count > 0
    sim.advance_to(0.15)
    assert sim.fluid_count + sim.removed_count == n0
    x = sim.positions()
    assert len(x) == sim.fluid_count == len(sim.ids())
    assert np.all(x[:, 0] <= 0.3 + 1e-6)
    sim.step(10)  # keeps running with the particles gone
    assert np.isfinite(sim.positions()).all()


def test_adaptive_time_step_follows_cfl():
    sim = vesph.Simulation(free_box_scene(), backend="cpu")
    h, c0 = sim.initial.h, sim.initial.c0
    sim.step(2)
    # At rest the acoustic bound rules: dt = CFL h / c0.
    assert sim.dt == pytest.approx(0.2 * h / c0, rel=1e-3)
    fixed = vesph.Simulation(free_box_scene(simulation__dt=1e-5), backend="cpu")
    fixed.step(3)
    assert fixed.time == pytest.approx(3e-5)


def runs_with_knob(monkeypatch, knob, value, scene, t_end):
    """Two CPU runs of `scene` to t_end: environment variable `knob` unset, then = value."""
    runs = []
    for setting in ("", value):
        monkeypatch.setenv(knob, setting)
        sim = vesph.Simulation(scene, backend="cpu", threads=2)
        sim.advance_to(t_end)
        runs.append(sim)
    return runs


@pytest.mark.parametrize("knob, value", [("VESPH_CPU_NEIGHBOR_LIST", "0"),
                                         ("VESPH_CPU_NEIGHBOR_LIST", "24"),
                                         ("VESPH_GRID_CLIP", "1"),
                                         ("VESPH_PRED_BY_ID", "0"),
                                         ("VESPH_CPU_SOA", "0"),
                                         ("VESPH_CPU_HUGE_PAGES", "0"),
                                         ("VESPH_CPU_AVX512", "0"),
                                         ("VESPH_CPU_COLLECT", "0"),
                                         ("VESPH_CPU_LANES", "0"),
                                         ("VESPH_GRID_REACH", "3")])
def test_executor_knobs_do_not_change_results(monkeypatch, knob, value):
    # Executor choices that must not change a bit: the CPU backend's second sweep replays
    # the first sweep's neighbour lists (default) — searching the grid again ("0") or
    # short rows that mostly overflow ("24": interior rows fall back to the search,
    # surface rows use the list) — and row clipping of the stencil (off by default on both
    # backends), and the connection loop reading partners' predicted positions
    # by id (default) or through index_of_id ("0"), the candidate test reading x, y, z
    # arrays (default; AVX-512VL mask compares where the CPU has them) or the (x, y, z, w)
    # records in the portable loop ("0"), the arrays in the portable loop
    # (VESPH_CPU_AVX512=0), the sweeps' arrays on huge pages (default) or not ("0"), the
    # first sweep's list collected before its pair loop (default) or recorded hit by hit
    # in the loop over each chunk's hits (VESPH_CPU_COLLECT=0), the fluid pairs of 8
    # particles in 8 lanes (default) or one particle at a time (VESPH_CPU_LANES=0). Cells of 2h/3 (the GPU's default
    # at h = 1.5 dp) find the same neighbours in another order: same physics, float rounding.
    scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"),
                             overrides={"simulation.dp": 0.03, "domain.stick": True})
    a, b = runs_with_knob(monkeypatch, knob, value, scene, 0.25)
    assert a.step_count == b.step_count
    if knob in ("VESPH_CPU_NEIGHBOR_LIST", "VESPH_PRED_BY_ID", "VESPH_CPU_SOA"):
        assert a.bytes_allocated != b.bytes_allocated  # the two runs did differ
    if knob == "VESPH_GRID_REACH":
        dx = np.linalg.norm(a.positions() - b.positions(), axis=1).max()
        assert 0.0 < dx < 1e-4 * a.initial.dp, dx  # another summation order, that is all
        np.testing.assert_allclose(a.densities(), b.densities(), rtol=1e-5)
        return
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())
    np.testing.assert_array_equal(a.densities(), b.densities())


@pytest.mark.parametrize("scene_name, overrides, t_end", [
    ("dam_break", {"simulation.dp": 0.01}, 0.15),  # Verlet: one sweep, walls, alpha, delta
    ("dam_break", {"simulation.dp": 0.01, "simulation.integrator": "euler",
                   "simulation.density_update": "symplectic"}, 0.15),
    ("gel_merge", {"simulation.dp": 0.02}, 0.5),  # merging counts near neighbours
    ("two_gels", {"simulation.dp": 0.02}, 0.3)])  # two materials
def test_cpu_lanes_give_the_same_bits(monkeypatch, scenes_dir, scene_name, overrides, t_end):
    # The CPU's 8-lane pair loops (cpu/fluid_lanes.h; VESPH_CPU_LANES=0: one particle at a
    # time) on the cases the sphere knob test does not reach: the Verlet step, the density
    # from v* in the second sweep, delta-SPH and artificial viscosity, merging's near
    # counts, two materials. Same pair templates, same order: the same bits.
    scene = vesph.load_scene(scenes_dir / f"{scene_name}.toml", overrides=overrides)
    a, b = runs_with_knob(monkeypatch, "VESPH_CPU_LANES", "0", scene, t_end)
    assert a.step_count == b.step_count > 20
    assert a.connection_stats() == b.connection_stats()
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())
    np.testing.assert_array_equal(a.densities(), b.densities())


@pytest.mark.parametrize("scene_name, dp, t_end", [("sphere_stick", 0.03, 0.25),
                                                   ("gel_merge", 0.02, 0.5)])
@pytest.mark.parametrize("row_length", ["", "20"])
def test_hit_mask_lists_give_the_same_bits(monkeypatch, scenes_dir, scene_name, dp, t_end,
                                           row_length):
    # VESPH_CPU_HIT_MASKS=1: the lists hold the first search's hit masks and the second
    # sweep (XSPH) and merging replay them over the same grid rows: the same neighbours in
    # the same order as the index lists, so the same bits; with 20 words a row ("20")
    # interior particles overflow and search again.
    scene = vesph.load_scene(scenes_dir / f"{scene_name}.toml",
                             overrides={"simulation.dp": dp})
    monkeypatch.setenv("VESPH_CPU_NEIGHBOR_LIST", row_length)
    runs = []
    for masks in ("0", "1"):
        monkeypatch.setenv("VESPH_CPU_HIT_MASKS", masks)
        sim = vesph.Simulation(scene, backend="cpu", threads=2)
        sim.advance_to(t_end)
        runs.append(sim)
    a, b = runs
    if not row_length:
        assert a.bytes_allocated > b.bytes_allocated  # the masks take less memory
    assert a.connection_stats() == b.connection_stats()
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())
    np.testing.assert_array_equal(a.densities(), b.densities())


def test_neighbor_lists_with_removals_and_threaded_sort(monkeypatch):
    # Over 65,536 fluid particles (the counting sort runs on threads) with particles
    # leaving through an open face (removed, sorted behind every cell): lists on and off
    # still give the same bits.
    scene = free_box_scene(velocity=(6.0, 0.0, 0.0), n=42, dp=0.004,
                           fluid__shapes=[{"type": "box", "min": [0.12, 0.05, 0.05],
                                           "max": [0.288, 0.218, 0.218],
                                           "velocity": [6.0, 0.0, 0.0]}])
    runs = []
    for setting in ("", "0"):
        monkeypatch.setenv("VESPH_CPU_NEIGHBOR_LIST", setting)
        sim = vesph.Simulation(scene, backend="cpu", threads=2)
        assert sim.fluid_count > 65536
        sim.advance_to(0.004)
        runs.append(sim)
    a, b = runs
    assert a.removed_count > 0 and a.removed_count == b.removed_count
    np.testing.assert_array_equal(a.ids(), b.ids())
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())


@pytest.mark.parametrize("value", ["0", "12"])
def test_merging_gives_the_same_bits_with_and_without_lists(monkeypatch, scenes_dir, value):
    # merge_select replays the neighbour lists on the CPU (filtered to the connection
    # radius) and skips particles whose near neighbours are all connected already: two gel
    # spheres that collide and join give the same bits with lists off ("0") or short rows
    # that overflow ("12") — and they did join.
    scene = vesph.load_scene(scenes_dir / "gel_merge.toml", overrides={"simulation.dp": 0.02})
    runs = []
    for setting in ("", value):
        monkeypatch.setenv("VESPH_CPU_NEIGHBOR_LIST", setting)
        sim = vesph.Simulation(scene, backend="cpu", threads=2)
        c0 = sim.connection_stats()["fluid_connections"]
        sim.advance_to(0.5)
        runs.append(sim)
    a, b = runs
    assert a.connection_stats()["fluid_connections"] > c0  # connections formed on contact
    assert a.connection_stats() == b.connection_stats()
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())


def test_predicted_positions_by_id_with_removals(monkeypatch, scenes_dir):
    # The connection loop reads a partner's predicted position by id; a partner that left
    # the box is marked there and skipped, as index_of_id's path skips it: a gel torn
    # apart until pieces leave the box gives the same bits either way.
    scene = vesph.load_scene(scenes_dir / "gel_tear.toml", overrides={"simulation.dp": 0.02})
    runs = []
    for setting in ("", "0"):
        monkeypatch.setenv("VESPH_PRED_BY_ID", setting)
        sim = vesph.Simulation(scene, backend="cpu", threads=2)
        sim.step(700)
        runs.append(sim)
    a, b = runs
    assert a.removed_count > 0 and a.removed_count == b.removed_count
    assert a.connection_stats() == b.connection_stats()
    np.testing.assert_array_equal(a.ids(), b.ids())
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())


def test_collapsed_time_step_is_reported():
    # A blow-up can show first as an adaptive step that shrinks without end (the a/dp = 80
    # dam break: 4e-7 s against 2.7e-5); health() reports it so a run stops instead of
    # crawling on. A fixed step is never reported.
    from vesph.simulation import time_step_collapse

    sim = vesph.Simulation(free_box_scene(), backend="cpu")
    sim.step(2)
    assert sim.health() is None
    acoustic = sim.initial.cfl * sim.initial.h / sim.initial.c0
    assert time_step_collapse(sim.initial, 0.5 * acoustic) is None
    reason = time_step_collapse(sim.initial, 0.005 * acoustic)
    assert reason is not None and "collapsed" in reason
    fixed = vesph.Simulation(free_box_scene(simulation__dt=1e-5), backend="cpu")
    assert time_step_collapse(fixed.initial, 1e-12) is None


def test_fixed_step_over_the_acoustic_limit_warns():
    from vesph.errors import VesphWarning
    from vesph.simulation import fixed_step_warning

    ok = vesph.Simulation(free_box_scene(simulation__dt=1e-5), backend="cpu")
    limit = ok.initial.h / ok.initial.c0
    assert 1e-5 < limit and fixed_step_warning(ok.initial) is None
    with pytest.warns(VesphWarning, match="acoustic limit") as caught:
        vesph.Simulation(free_box_scene(simulation__dt=3.0 * limit), backend="cpu")
    assert len(caught) == 1 and "is 3x the" in str(caught[0].message)


def test_positions_far_from_the_origin_warn():
    """float32 positions 1e6 m from the origin are 0.06 m apart: at dp = 0.05 lattice points
    coincided (216 particles at 150 places) and the run went on without a word."""
    from vesph.errors import VesphWarning
    from vesph.simulation import precision_warning

    far = {"domain.min": [1e6, 1e6, 0.0], "domain.max": [1e6 + 0.6, 1e6 + 0.6, 0.6],
           "fluid.shapes.0.center": [1e6 + 0.3, 1e6 + 0.3, 0.3]}
    path = vesph.scene.builtin_scene_path("sphere")
    with pytest.warns(VesphWarning, match="positions are float32: at 1e"):
        vesph.Simulation(vesph.load_scene(path, overrides={"simulation.dp": 0.05, **far}),
                         backend="cpu")
    near = vesph.Simulation(vesph.load_scene(path, overrides={"simulation.dp": 0.05}),
                            backend="cpu")
    assert precision_warning(near.initial) is None


def test_stick_without_walls_warns():
    from vesph.errors import VesphWarning
    from vesph.simulation import stick_warning

    path = vesph.scene.builtin_scene_path("sphere")
    with pytest.warns(VesphWarning, match="domain.stick is on but the scene has no walls"):
        vesph.Simulation(vesph.load_scene(path, overrides={
            "simulation.dp": 0.05, "domain.stick": True, "domain.walls": []}), backend="cpu")
    walls = vesph.Simulation(vesph.load_scene(path, overrides={
        "simulation.dp": 0.05, "domain.stick": True}), backend="cpu")
    assert walls.initial.stick and stick_warning(walls.initial) is None


def still_water(update, steps=1000):
    """Still water with no damping (XSPH and delta-SPH off, alpha 0.01) after `steps`."""
    scene = vesph.load_scene(vesph.scene.builtin_scene_path("still_water"), overrides={
        "simulation.output_interval": 0.0, "simulation.density_update": update,
        "fluid.xsph_eps": 0.0, "fluid.density_diffusion": 0.0,
        "fluid.artificial_viscosity": 0.01})
    sim = vesph.Simulation(scene, backend="cpu")
    sim.step(steps)
    return sim


def test_symplectic_density_update_keeps_still_water_still():
    # The seed's step integrates the pressure-density coupling with explicit Euler (drho/dt
    # from v, the force from rho, both of step n): an acoustic mode grows by about
    # (c k dt)^2 / 2 per step unless XSPH or delta-SPH damps it, and undamped still water
    # blows up (max |v| ~ 4 m/s after 500 steps at dp = 0.01). drho/dt from v* in the
    # second sweep makes it symplectic Euler: the water stays at rest, the hydrostatic
    # density kept.
    sim = still_water("symplectic", 1500)
    speed = np.linalg.norm(sim.velocities(), axis=1)
    assert speed.max() < 0.02, speed.max()
    rho = sim.densities()
    z = sim.positions()[:, 2]
    deep, shallow = z < 0.05, z > 0.15
    # Tait: rho ~ rho0 (1 + g (H - z) / c0^2), so the layers differ by rho0 g dz / c0^2.
    expected = 1000.0 * 9.81 * (z[shallow].mean() - z[deep].mean()) / sim.initial.c0**2
    assert rho[deep].mean() - rho[shallow].mean() == pytest.approx(expected, rel=0.15)


def test_symplectic_density_update_matches_the_seed_step_closely():
    # Both schemes integrate the same equations: in a smooth flow (the sphere in free fall,
    # before it lands) they differ by O(dt) in the density only. (After the impact they
    # part: the bounce is sensitive to how the impact pressure is integrated.)
    runs = []
    for update in ("seed", "symplectic"):
        scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"), overrides={
            "simulation.dp": 0.03, "simulation.density_update": update})
        sim = vesph.Simulation(scene, backend="cpu")
        sim.advance_to(0.1)
        runs.append(sim)
    a, b = runs
    assert a.step_count == b.step_count
    dx = np.linalg.norm(a.positions() - b.positions(), axis=1).max()
    assert 0.0 < dx < 1e-3 * a.initial.dp, dx  # different, and by little
    np.testing.assert_allclose(a.densities(), b.densities(), rtol=5e-4)


@pytest.mark.parametrize("knob, value", [("VESPH_CPU_NEIGHBOR_LIST", "0"),
                                         ("VESPH_GRID_CLIP", "1"), ("VESPH_CPU_SOA", "0")])
def test_symplectic_density_update_is_the_same_with_every_executor_choice(monkeypatch, knob,
                                                                          value):
    # Continuity from v* in the second sweep: replayed neighbour lists, a fresh search and
    # row clipping give the same bits.
    scene = vesph.load_scene(vesph.scene.builtin_scene_path("dam_break"), overrides={
        "simulation.dp": 0.01, "simulation.output_interval": 0.0,
        "simulation.integrator": "euler", "simulation.density_update": "symplectic"})
    a, b = runs_with_knob(monkeypatch, knob, value, scene, 0.05)
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.densities(), b.densities())  # walls' act through these


def test_grid_reach_defaults_per_backend(monkeypatch):
    # Cells of 2h/3 on the GPU where they measured faster (h <= 1.6 dp), h-wide cells on the
    # CPU and for wider kernels; VESPH_GRID_REACH overrides both.
    from vesph.initial import build_initial_state
    from vesph.simulation import grid_reach

    monkeypatch.delenv("VESPH_GRID_REACH", raising=False)
    path = vesph.scene.builtin_scene_path("sphere")
    gel = build_initial_state(vesph.load_scene(path, overrides={"simulation.dp": 0.04}))
    wide = build_initial_state(vesph.load_scene(path, overrides={"simulation.dp": 0.04,
                                                                 "simulation.h_factor": 2.0}))
    assert (grid_reach(gel, "cuda"), grid_reach(gel, "cpu")) == (3, 2)
    assert (grid_reach(wide, "cuda"), grid_reach(wide, "cpu")) == (2, 2)
    monkeypatch.setenv("VESPH_GRID_REACH", "1")
    assert (grid_reach(gel, "cuda"), grid_reach(gel, "cpu")) == (1, 1)
