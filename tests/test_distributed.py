"""Domain decomposition over MPI ranks (vesph.distributed, docs/DISTRIBUTED.md).

Ranks run as subprocesses, `mpiexec -n K python tests/test_distributed.py SPEC`: this file
is also the worker. Each case compares K = 1, 2, 3 CPU ranks with a plain single-rank
`Simulation` of the same scene: the same particles to round-off, every id exactly once.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
BIN = Path(sys.executable).parent
MPIEXEC = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")
# Round-off bound on positions (m) after the steps below; measured: 0 to 3e-8 m
# (docs/DISTRIBUTED.md). A missing neighbour or connection moves particles by >1e-4 m.
TOLERANCE = 1e-6


def _mpi_ready() -> str | None:
    try:
        import mpi4py  # noqa: F401
    except ImportError:
        return "mpi4py is not installed (make test installs it: pip install 'vesph[mpi]')"
    if MPIEXEC is None:
        return "no mpiexec found (pip install mpich puts one beside python)"
    return None


pytestmark = pytest.mark.skipif(_mpi_ready() is not None, reason=str(_mpi_ready()))

# The dam break: walls, boundary densities, fluid flowing across the slab cuts.
DAM = {"scene": "dam_break", "set": {"simulation.dp": 0.0125, "simulation.integrator": "euler",
                                    "simulation.density_update": "symplectic"},
       "steps": 160, "every": 40}
# The dam break as shipped, with the Verlet integrator: its previous-step state travels too.
DAM_VERLET = {**DAM, "set": {**DAM["set"], "simulation.integrator": "verlet",
                             "simulation.density_update": "seed"}}
# The dam break's water on Adami's walls with a viscosity: the walls near a cut take their
# pressure and no-slip velocity from owned and ghost fluid alike.
DAM_ADAMI = {**DAM, "set": {**DAM["set"], "simulation.boundary": "adami",
                            "fluid.viscosity": 1e-3}}
# Two gel bars sliding past each other along the cut axis at +-1 m/s: their particles
# cross the cuts (which stay put, balanced by count) and carry their connections along.
SHEAR = {"scene": "gel_tear", "set": {
    "simulation.dp": 0.01, "fluid.break_stretch": 0.0,
    "fluid.shapes.0.min": [0.2, 0.2, 0.2], "fluid.shapes.0.max": [0.5, 0.26, 0.26],
    "fluid.shapes.0.velocity": [1.0, 0.0, 0.0],
    "fluid.shapes.1.min": [0.2, 0.28, 0.2], "fluid.shapes.1.max": [0.5, 0.34, 0.26],
    "fluid.shapes.1.velocity": [-1.0, 0.0, 0.0]}, "steps": 60, "every": 20}
# A gel bar pulled apart at its middle, where the cut of 2 and 3 ranks falls: connections
# across the border must pull the halves back (breaking off so that they all stay).
BAR = {"scene": "gel_tear", "set": {"simulation.dp": 0.01, "fluid.break_stretch": 0.0,
                                    "fluid.correction": 0.01}, "steps": 60, "every": 20}
# A stuck sphere landing on the floor: wall connections by boundary index across ranks.
STICK = {"scene": "sphere_stick",
         "set": {"simulation.dp": 0.02, "fluid.shapes.0.radius": 0.1,
                 "fluid.shapes.0.center": [0.3, 0.3, 0.104],
                 "fluid.shapes.0.velocity": [0.0, 0.0, -0.5]}, "steps": 60, "every": 20}

# A stuck gel ball landing on a ball obstacle the cuts run through: the obstacle's
# particles are boundary particles (halo, densities, wall connections) like the walls'.
ON_OBSTACLE = {"data": {
    "name": "on_obstacle", "simulation": {"dp": 0.02, "end_time": 1.0, "output_interval": 0.0},
    "fluid": {"correction": 0.01, "shapes": [{"type": "sphere", "center": [0.3, 0.3, 0.27],
                                              "radius": 0.08, "velocity": [0.0, 0.0, -0.5]}]},
    "domain": {"stick": True, "obstacles": [{"type": "sphere", "center": [0.3, 0.3, 0.1],
                                             "radius": 0.1}]}},
    "steps": 60, "every": 20}


# A rod pushed along the tank through water at rest, across the cut of 2 ranks (x = 0.2),
# swaying in y: a moving body's particles change owner and halo as it goes; on dynamic walls
# (their densities travel with them) and on Adami's (from the fluid around them, with the
# body's acceleration).
ROD = {"data": {
    "name": "rod", "simulation": {"dp": 0.0125, "end_time": 1.0, "output_interval": 0.0,
                                  "density_update": "symplectic"},
    "fluid": {"correction": 0.0, "xsph_eps": 0.0, "artificial_viscosity": 0.02,
              "density_diffusion": 0.1, "hydrostatic_init": True,
              "shapes": [{"type": "box", "min": [0.0, 0.0, 0.0], "max": [0.4, 0.1, 0.1]}]},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [0.4, 0.1, 0.2],
               "walls": ["z-", "x-", "x+", "y-", "y+"],
               "obstacles": [{"type": "box", "min": [0.15, 0.03, 0.03], "max": [0.19, 0.07, 0.25],
                              "motion": {"velocity": [1.5, 0.0, 0.0], "amplitude": [0.0, 0.01, 0.0],
                                         "frequency": 20.0}}]}},
    "set": {}, "steps": 160, "every": 40}


# A gel cube thrown at the open face x = 0.3 of a box without walls (cut along x): it
# crosses the cut, then leaves the box over some 20 steps.
LEAVE = {"data": {
    "name": "leave", "simulation": {"dp": 0.01, "end_time": 1.0, "output_interval": 0.0,
                                    "gravity": [0.0, 0.0, 0.0]},
    "fluid": {"c0": 10.0, "correction": 0.01, "xsph_eps": 0.5,
              "shapes": [{"type": "box", "min": [0.1, 0.1, 0.1], "max": [0.16, 0.16, 0.16],
                          "velocity": [3.0, 0.0, 0.0]}]},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [0.3, 0.3, 0.3], "walls": []}},
    "set": {}, "steps": 200, "every": 2}


def _scene(spec: dict):
    from vesph.scene import load_scene, scene_from_dict

    if "data" in spec:
        return scene_from_dict(spec["data"])
    return load_scene(SCENES / f"{spec['scene']}.toml", overrides=spec["set"])


# ----------------------------------------------------------------------------- worker


def _worker(spec: dict) -> None:
    """Runs under mpiexec: steps the scene on the ranks, writes rank 0's view to an npz."""
    from vesph.distributed import DistributedSimulation, make_ranks

    class WithoutRemoteConnections(DistributedSimulation):
        """The control: connections to particles owned by another rank are cut."""

        def _build(self, own, ghost, *args):
            own = own.copy()
            remote = ~np.isin(own["partner"].astype(np.int64), own["gid"])
            own["rest"][remote] = -1.0
            super()._build(own, ghost, *args)

    ranks = make_ranks(force_mpi=True)
    cls = WithoutRemoteConnections if spec.get("control") else DistributedSimulation
    sim = cls(_scene(spec), backend="cpu", ranks=ranks)
    frames_ok = True
    counts = []  # fluid_count at each check
    lo, hi = (np.asarray(b, np.float32) for b in (sim.initial.box_min, sim.initial.box_max))
    done = 0
    while done < spec["steps"]:
        sim.step(spec["every"])
        done += spec["every"]
        ids = sim.ids()  # gathered on rank 0: every particle exactly once, inside the box
        if ranks.rank == 0:
            x = sim.positions()
            frames_ok &= bool(len(ids) == sim.fluid_count and len(np.unique(ids)) == len(ids)
                              and np.all((x >= lo) & (x <= hi)))
            counts.append(sim.fluid_count)
    x, v, ids = sim.positions(), sim.velocities(), sim.ids()
    stats, dec = sim.connection_stats(), sim.decomposition_stats()
    bp, bpos = sim.boundary_pressures(), sim.boundary_positions()
    if ranks.rank == 0:
        np.savez(spec["out"], positions=x, velocities=v, ids=ids, time=sim.time, bp=bp,
                 bpos=bpos,
                 frames_ok=frames_ok, fluid_count=sim.fluid_count, counts=np.array(counts),
                 stats=json.dumps(stats), decomposition=json.dumps(dec))


def _env() -> dict:
    # The ranks import the vesph this test imported (with PYTHONPATH="" they took whatever
    # vesph the interpreter has installed, not the one under test).
    import vesph

    return {**os.environ, "OMP_NUM_THREADS": "1",
            "PYTHONPATH": str(Path(vesph.__file__).resolve().parents[1])}


def _run_ranks(k: int, spec: dict, tmp_path: Path, name: str) -> dict:
    out = tmp_path / f"{name}_{k}.npz"
    spec = {**spec, "out": str(out)}
    cmd = [MPIEXEC, "-n", str(k), sys.executable, __file__, json.dumps(spec)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stdout + r.stderr
    with np.load(out) as z:
        res = {key: z[key] for key in z.files}
    res["stats"] = json.loads(str(res["stats"]))
    res["decomposition"] = json.loads(str(res["decomposition"]))
    return res


def _single(spec: dict):
    from vesph.simulation import Simulation

    sim = Simulation(_scene(spec), backend="cpu", threads=1)
    sim.step(spec["steps"])
    return sim


def _assert_same(res: dict, sim) -> float:
    assert bool(res["frames_ok"]), "an id was lost or duplicated in a gathered frame"
    assert np.array_equal(res["ids"], sim.ids())
    # dt is a min over CFL bounds of sums taken in another order: equal to round-off.
    assert float(res["time"]) == pytest.approx(sim.time, rel=1e-6)
    diff = float(np.abs(res["positions"] - sim.positions()).max())
    print(f"max |x - x_single| = {diff:.3g} m, decomposition {res['decomposition']}")
    assert diff < TOLERANCE, f"positions differ by {diff:.3g} m"
    assert float(np.abs(res["velocities"] - sim.velocities()).max()) < 1e3 * TOLERANCE
    return diff


# ------------------------------------------------------------------------------ tests


def test_serial_decomposition_is_the_single_run():
    """One rank without MPI (the path a single-rank resume of a decomposed checkpoint takes)."""
    from vesph.distributed import DistributedSimulation, SerialRanks

    spec = {**DAM, "steps": 40}
    d = DistributedSimulation(_scene(spec), backend="cpu", threads=1, ranks=SerialRanks())
    d.step(spec["steps"])
    sim = _single(spec)
    assert np.array_equal(d.ids(), sim.ids())
    assert float(np.abs(d.positions() - sim.positions()).max()) < TOLERANCE
    assert d.connection_stats()["fluid_connections"] == sim.connection_stats()["fluid_connections"]
    bp = sim.boundary_pressures()
    assert bp.max() > 100.0
    assert np.allclose(d.boundary_pressures(), bp, rtol=0, atol=1e-3 * bp.max())


def test_health_speed_limit_as_in_one_rank():
    """health(speed_limit) refuses and words what Simulation's does (a NaN limit passed
    every particle; a caller's limit was called the speed of sound c0)."""
    from vesph.distributed import DistributedSimulation, SerialRanks
    from vesph.errors import VesphError
    from vesph.simulation import Simulation

    d = DistributedSimulation(_scene(LEAVE), backend="cpu", threads=1, ranks=SerialRanks())
    sim = Simulation(_scene(LEAVE), backend="cpu", threads=1)
    limit = 0.5 * float(np.linalg.norm(sim.velocities(), axis=1).max())
    assert limit > 0
    assert d.health(limit) == sim.health(limit) is not None and "c0" not in d.health(limit)
    for bad in (float("nan"), -1.0, "1"):
        with pytest.raises(VesphError) as single:
            sim.health(bad)
        with pytest.raises(VesphError) as dist:
            d.health(bad)
        assert str(dist.value) == str(single.value)


def test_step_arguments_are_checked_as_in_one_rank():
    """step() and advance_to() refuse what Simulation's refuse, with its message: a step
    count of 1.7 or True stepped once, advance_to(inf) stepped on forever (up to
    max_steps), advance_to(nan) returned as if done."""
    from vesph.distributed import DistributedSimulation, SerialRanks
    from vesph.errors import VesphError
    from vesph.simulation import Simulation

    d = DistributedSimulation(_scene(LEAVE), backend="cpu", threads=1, ranks=SerialRanks())
    sim = Simulation(_scene(LEAVE), backend="cpu", threads=1)
    for name, args in (("step", (1.7,)), ("step", (True,)), ("step", (-1,)),
                       ("advance_to", (float("inf"), 3)), ("advance_to", (float("nan"),))):
        with pytest.raises(VesphError) as single:
            getattr(sim, name)(*args)
        with pytest.raises(VesphError) as dist:
            getattr(d, name)(*args)
        assert str(dist.value) == str(single.value)
    assert d.step_count == sim.step_count == 0


def test_wall_beyond_the_halo_does_not_pull():
    """A stuck particle whose wall is not on its rank (beyond the halo) keeps the wall
    connection but is not pulled by it: here, after landing, every wall connection names a
    wall index that no rank holds, so all of them point at the dummy wall far outside the
    box."""
    from vesph.distributed import DistributedSimulation, SerialRanks

    class WallsGone(DistributedSimulation):
        drop = False

        def _build(self, own, *args):
            if self.drop:
                own = own.copy()
                own["bpartner"][:] = self.n_boundary + 7
            super()._build(own, *args)

    d = WallsGone(_scene(STICK), backend="cpu", threads=1, ranks=SerialRanks())
    d.step(40)
    stuck = d.connection_stats()["stuck_particles"]
    assert stuck > 0
    d.drop = True
    d.step(5)
    stats = d.connection_stats()
    assert stats["stuck_particles"] == stuck  # the connections are kept...
    assert stats["connections_beyond_halo"] > 0  # ...reported...
    # ...and pull nobody: without walls the fluid only falls (g * 5 dt is mm/s); a pull
    # toward the dummy wall 2 m away would give about c * 2 m / dt, hundreds of m/s.
    assert float(np.linalg.norm(d.velocities(), axis=1).max()) < 2.0


def test_a_non_finite_particle_is_a_blow_up_not_a_removal():
    """Particles that a step made NaN are reported by health() (a blow-up, as a one-rank
    run reports it), not dropped at the exchange as fluid that left the box, after which
    the run went on without them."""
    from vesph.distributed import DistributedSimulation, SerialRanks

    class Poisoned(DistributedSimulation):
        def _build(self, own, *args):
            if self.step_count == 2:  # a velocity gone NaN before step 3 (it spreads)
                own = own.copy()
                own["velrho"][own["gid"] == 100, 0] = np.nan
            super()._build(own, *args)

    d = Poisoned(_scene(LEAVE), backend="cpu", threads=1, ranks=SerialRanks())
    d.step(1)
    assert d.health() is None
    d.step(2)
    message = r"particle \d+ has a non-finite position or velocity"
    assert re.fullmatch(message, d.health() or ""), d.health()
    d.step(1)  # as in one rank, it stays reported
    assert re.fullmatch(message, d.health() or ""), d.health()


def test_import_vesph_does_not_import_mpi4py():
    code = ("import sys, vesph, vesph.run, vesph.distributed; "
            "from vesph.distributed import make_ranks; r = make_ranks(); "
            "assert 'mpi4py' not in sys.modules and r.size == 1")
    env = {k: v for k, v in _env().items() if not k.startswith(("PMI_", "OMPI_", "MPI_"))}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_dam_break_matches_one_rank(k, tmp_path):
    res = _run_ranks(k, DAM, tmp_path, "dam")
    sim = _single(DAM)
    _assert_same(res, sim)
    assert int(res["fluid_count"]) == sim.fluid_count
    assert (res["decomposition"]["ghosts_per_owned"] > 0) == (k > 1)


def test_adami_walls_match_one_rank(tmp_path):
    res = _run_ranks(2, DAM_ADAMI, tmp_path, "dam_adami")
    sim = _single(DAM_ADAMI)
    _assert_same(res, sim)
    # The walls' pressures, each from the rank that owns it (taken from the fluid around it).
    bp = sim.boundary_pressures()
    print(f"max |P_w - P_w single| = {np.abs(res['bp'] - bp).max():.3g} Pa of {bp.max():.4g}")
    assert res["bp"].shape == bp.shape and bp.max() > 100.0
    assert np.allclose(res["bp"], bp, rtol=0.0, atol=1e-3 * bp.max())
    dynamic = _single({**DAM_ADAMI, "set": {**DAM_ADAMI["set"], "simulation.boundary": "dynamic"}})
    assert float(np.abs(sim.positions() - dynamic.positions()).max()) > 100 * TOLERANCE


# The rod is fast for the water's c0 (it says so): a test of the decomposition, not of
# the flow.
@pytest.mark.filterwarnings("ignore:domain.obstacles.0 moves at up to")
@pytest.mark.parametrize("boundary", ["dynamic", "adami"])
def test_moving_body_matches_one_rank(boundary, tmp_path):
    spec = {**ROD, "data": {**ROD["data"], "simulation": {**ROD["data"]["simulation"],
                                                           "boundary": boundary}}}
    res = _run_ranks(2, spec, tmp_path, f"rod_{boundary}")
    sim = _single(spec)
    _assert_same(res, sim)
    bp = sim.boundary_pressures()
    assert np.allclose(res["bp"], bp, rtol=0.0, atol=1e-3 * bp.max())
    # The rod crossed the cut (x = 0.2 at the start: half the water on each side), and it
    # moved the water: a still rod leaves it at rest.
    x = sim.boundary_positions()[sim.boundary_bodies() == 1]
    assert x[:, 0].min() > 0.2 and x[:, 0].max() < 0.4
    assert float(np.abs(sim.velocities()).max()) > 0.5
    res_b = res["bpos"][sim.boundary_bodies() == 1]
    assert float(np.abs(res_b - x).max()) < 1e-6


@pytest.mark.parametrize("k", [2, 3])
def test_verlet_dam_break_matches_one_rank(k, tmp_path):
    # 160 steps: four Euler steps (every 40) and the leaps between them, across the cuts.
    res = _run_ranks(k, DAM_VERLET, tmp_path, "dam_verlet")
    sim = _single(DAM_VERLET)
    _assert_same(res, sim)
    euler = _single({**DAM_VERLET, "set": {**DAM_VERLET["set"],
                                             "simulation.integrator": "euler"}})
    assert float(np.abs(sim.positions() - euler.positions()).max()) > 100 * TOLERANCE


def test_verlet_by_id_state_resumes_serially():
    """A decomposed Verlet run's global state (checkpoint by id) carries the previous
    step: resumed, it continues as the uninterrupted single run."""
    from vesph.distributed import DistributedSimulation, SerialRanks

    spec = {**DAM_VERLET, "steps": 50}
    d = DistributedSimulation(_scene(spec), backend="cpu", threads=1, ranks=SerialRanks())
    d.step(25)
    state = d.save_state()
    assert state["prev"].shape == (d.n_fluid, 4)
    d2 = DistributedSimulation(_scene(spec), backend="cpu", threads=1, ranks=SerialRanks(),
                               state=state)
    d2.step(25)
    sim = _single(spec)
    assert np.array_equal(d2.ids(), sim.ids())
    assert float(np.abs(d2.positions() - sim.positions()).max()) < TOLERANCE
    del state["prev"]
    with pytest.raises(Exception, match="integrator"):
        DistributedSimulation(_scene(spec), backend="cpu", threads=1, ranks=SerialRanks(),
                              state=state)


def test_by_id_state_with_non_finite_values_is_refused():
    from vesph.distributed import DistributedError, DistributedSimulation, SerialRanks

    spec = {**DAM_VERLET, "steps": 10}
    d = DistributedSimulation(_scene(spec), backend="cpu", threads=1, ranks=SerialRanks())
    d.step(2)
    for key, row in (("pos", 5), ("velrho", 0), ("boundary_rho", 3)):
        state = {k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v
                 for k, v in d.save_state().items()}
        state[key].reshape(len(state[key]), -1)[row, 0] = np.inf if key == "velrho" else np.nan
        with pytest.raises(DistributedError, match="non-finite"):
            DistributedSimulation(_scene(spec), backend="cpu", threads=1, ranks=SerialRanks(),
                                  state=state)


@pytest.mark.parametrize("k", [2, 3])
def test_migrating_particles_match_one_rank(k, tmp_path):
    res = _run_ranks(k, SHEAR, tmp_path, "shear")
    sim = _single(SHEAR)
    _assert_same(res, sim)
    migrated = res["decomposition"]["migrated_per_step"] * SHEAR["steps"]
    assert migrated > 50  # particles crossed the cuts (about 140 with 2 ranks)
    assert res["stats"]["fluid_connections"] == sim.connection_stats()["fluid_connections"]


def test_serial_decomposition_drops_leaving_fluid_at_once():
    """Fluid that a step moves out of the box leaves the frames and the count at that step
    (as in a single run), not at the next step's exchange."""
    from vesph.distributed import DistributedSimulation, SerialRanks
    from vesph.simulation import Simulation

    d = DistributedSimulation(_scene(LEAVE), backend="cpu", threads=1, ranks=SerialRanks())
    sim = Simulation(_scene(LEAVE), backend="cpu", threads=1)
    lo, hi = (np.asarray(b, np.float32) for b in (d.initial.box_min, d.initial.box_max))
    removed_at = None
    for step in range(1, LEAVE["steps"] + 1):
        d.step()
        sim.step()
        x = d.positions()
        assert np.all((x >= lo) & (x <= hi)), step
        assert d.fluid_count == len(x) == sim.fluid_count, step
        if removed_at is None and d.removed_count > 0:
            removed_at = step
    assert removed_at is not None and d.fluid_count < d.initial_fluid_count // 2
    assert np.array_equal(d.ids(), sim.ids())


@pytest.mark.parametrize("k", [2, 3])
def test_leaving_fluid_matches_one_rank(k, tmp_path):
    res = _run_ranks(k, LEAVE, tmp_path, "leave")
    sim = _single({**LEAVE, "steps": 0})
    single = []
    for _ in range(LEAVE["steps"] // LEAVE["every"]):
        sim.step(LEAVE["every"])
        single.append(sim.fluid_count)
    _assert_same(res, sim)
    assert list(res["counts"]) == single  # the same count at every frame
    assert single[-1] < single[0]


def test_connection_across_the_border_pulls(tmp_path):
    sim = _single(BAR)
    for k in (2, 3):
        res = _run_ranks(k, BAR, tmp_path, "bar")
        _assert_same(res, sim)
        assert res["stats"]["connections_beyond_halo"] == 0
        assert res["stats"]["fluid_connections"] == sim.connection_stats()["fluid_connections"]
    # The control cuts the connections between ranks: the halves fly apart faster, so
    # the result is far from the single run (the test above could fail).
    control = _run_ranks(2, {**BAR, "control": True}, tmp_path, "control")
    assert float(np.abs(control["positions"] - sim.positions()).max()) > 1e3 * TOLERANCE
    v = sim.velocities()
    left = sim.initial.fluid_positions[:, 0] < 0.35  # the half pulled to -x
    spread = float(v[~left, 0].mean() - v[left, 0].mean())
    spread_control = float(control["velocities"][~left, 0].mean()
                           - control["velocities"][left, 0].mean())
    assert 0 < spread < spread_control  # the connections across the cut held them back


@pytest.mark.parametrize("name", ["stick", "obstacle"])
def test_stuck_gel_matches_one_rank(name, tmp_path):
    """A gel stuck to the floor, and one stuck to an obstacle the cuts run through."""
    spec = {"stick": STICK, "obstacle": ON_OBSTACLE}[name]
    res = _run_ranks(3, spec, tmp_path, name)
    sim = _single(spec)
    _assert_same(res, sim)
    assert res["stats"]["boundary_connections"] > 0
    assert res["stats"]["boundary_connections"] == sim.connection_stats()["boundary_connections"]


def test_stuck_state_resumes_serially():
    """A decomposed run's state with live wall connections (the stuck sphere) resumed: the
    longest wall connection is measured at the state's time (it read the run's time before
    the state set it), and the resumed run continues as the uninterrupted one."""
    from vesph.distributed import DistributedSimulation, SerialRanks

    d = DistributedSimulation(_scene(STICK), backend="cpu", threads=1, ranks=SerialRanks())
    d.step(40)
    state = d.save_state()
    assert d.connection_stats()["boundary_connections"] > 0
    d2 = DistributedSimulation(_scene(STICK), backend="cpu", threads=1, ranks=SerialRanks(),
                               state=state)
    d.step(20)
    d2.step(20)
    assert np.array_equal(d2.ids(), d.ids())
    assert float(np.abs(d2.positions() - d.positions()).max()) < TOLERANCE


def test_cli_checkpoint_resumes_on_other_rank_counts(tmp_path):
    """mpiexec -n 2 vesph run, resumed on 3 ranks and on 1: the frames (read back with
    vesph.io) equal those of one uninterrupted single-rank run."""
    from vesph import io
    from vesph.checkpoint import BY_ID_FORMAT, read_checkpoint

    vesph = [sys.executable, "-m", "vesph.cli", "run"]
    args = ["--set", "simulation.dp=0.03", "--set", "simulation.output_interval=0.01",
            "--set", "output.checkpoint_every=1", "--backend", "cpu", "--quiet"]

    def run(cmd):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env())
        assert r.returncode == 0, r.stdout + r.stderr
        return r

    run([*vesph, *args, "--end-time", "0.04", "--out", str(tmp_path / "single")])
    for k, name in ((3, "to3"), (1, "to1")):
        out = str(tmp_path / name)
        r = run([MPIEXEC, "-n", "2", *vesph, *args, "--end-time", "0.02", "--out", out])
        assert "2 ranks" in r.stdout
        _, header = read_checkpoint(Path(out) / "checkpoint.npz")
        assert header["checkpoint_format"] == BY_ID_FORMAT and header["ranks"] == 2
        resume = [*vesph, "--resume", out, "--end-time", "0.04", "--quiet"]
        run([MPIEXEC, "-n", str(k), *resume] if k > 1 else resume)
        a, b = io.read_run(out), io.read_run(tmp_path / "single")
        assert a.meta["status"] == "finished" and a.meta["ranks"] == k
        assert [f.step for f in a.frames] == [f.step for f in b.frames] and len(a.frames) == 5
        for fa, fb in zip(a.frames, b.frames):
            x, y = io.read_frame(fa.file), io.read_frame(fb.file)
            assert np.array_equal(x.point_data["id"], y.point_data["id"])
            assert float(np.abs(x.positions - y.positions).max()) < TOLERANCE
        assert a.boundary_file is not None and io.read_frame(a.boundary_file).count > 0


@pytest.mark.parametrize("argv, why", [
    (["--backend", "cuda", "--set", "simulation.dp=0.04"], "backend 'cuda' is not available"),
    (["no_such_scene"], "no such scene file or built-in scene"),
    (["--resume", ""], "--resume is empty"),
])
def test_an_error_every_rank_finds_is_one_line(tmp_path, argv, why):
    """Bad input every rank finds alike (a backend no rank has, a bad command line): every
    rank stops, rank 0 says why in one line (not a rank aborting the others, which adds
    MPI's own abort lines)."""
    from vesph.simulation import available_backends

    if "cuda" in argv and "cuda" in available_backends():
        pytest.skip("a CUDA GPU is present: the backend is available")
    cmd = [MPIEXEC, "-n", "2", sys.executable, "-m", "vesph.cli", "run", *argv, "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env(),
                       cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("\n") == 1 and why in r.stderr, r.stderr


def test_an_os_error_on_rank_0_is_one_line(tmp_path):
    """An OSError that rank 0 meets for every rank (here removing an earlier run's frames,
    one of them a folder) ends the run as on one rank, in the same one line; rank 0 called
    MPI_Abort instead, which printed its own lines too."""
    out = tmp_path / "out"
    (out / "frames" / "boundary.vtp").mkdir(parents=True)
    run = [sys.executable, "-m", "vesph.cli", "run", "sphere", "--set", "simulation.dp=0.05",
           "--backend", "cpu", "--quiet", "--end-time", "0.01", "--out", str(out)]
    one, two = (subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=_env())
                for cmd in (run, [MPIEXEC, "-n", "2", *run]))
    assert one.returncode == 2 and one.stderr.count("\n") == 1, one.stderr
    assert two.returncode == 2 and two.stderr == one.stderr, two.stderr


def test_a_bug_on_one_rank_stops_every_rank_without_a_hang(tmp_path):
    """all_call / root_call: a rank whose fn raises something other than a VesphError (a bug)
    still takes part in the collective, so no rank waits forever; the others raise a
    VesphError naming it."""
    script = """if True:
        import sys
        from vesph.distributed import make_ranks
        from vesph.errors import VesphError
        ranks = make_ranks(force_mpi=True)
        def bug():
            if ranks.rank == 1:
                raise ValueError("a bug")
            return 1
        seen = []
        for call, fn in ((ranks.all_call, bug), (ranks.root_call, lambda: 1 / 0)):
            try:
                call(fn)
            except VesphError as exc:
                seen.append(f"VesphError {exc}")
            except (ValueError, ZeroDivisionError) as exc:
                seen.append(type(exc).__name__)
        with open(f"{sys.argv[1]}/{ranks.rank}.txt", "w") as f:
            f.write(chr(10).join(seen))
    """
    r = subprocess.run([MPIEXEC, "-n", "2", sys.executable, "-c", script, str(tmp_path)],
                       capture_output=True, text=True, timeout=120, env=_env())
    assert r.returncode == 0, r.stdout + r.stderr
    seen = [(tmp_path / f"{rank}.txt").read_text().splitlines() for rank in (0, 1)]
    assert seen == [["VesphError on rank 1: ValueError: a bug", "ZeroDivisionError"],
                    ["ValueError", "VesphError ZeroDivisionError: division by zero"]], seen


@pytest.mark.parametrize("key, value, words", [
    ("time", float("nan"), "not a finite time"),  # the run never stepped
    ("dt", -1e-4, "not a finite time"),  # a ValueError from set_time_step
    ("conn_partner", 10**6, "'conn_partner' holds ids outside"),  # IndexError in the build
    ("conn_count", 200, "'conn_count' holds counts above"),
    ("bpartner", 10**6, "'bpartner' holds ids outside"),
    ("pos", 7.0, "a material that is not the scene's"),
])
def test_a_state_with_a_bad_clock_or_index_is_refused(key, value, words):
    from vesph.distributed import DistributedError, DistributedSimulation, SerialRanks
    from vesph.simulation import Simulation

    sim = Simulation(_scene(STICK), backend="cpu", threads=1)
    sim.step(40)  # landed: wall connections made
    state = sim.save_state()
    assert state["bcount"].any()
    if key == "pos":
        state["pos"][:, 3] = value
    elif key == "bpartner":
        state["bpartner"][:] = value
    elif key in ("conn_partner", "conn_count"):
        state[key][:] = value
    else:
        state[key] = value
    with pytest.raises(DistributedError, match="the state does not fit this scene") as info:
        DistributedSimulation(_scene(STICK), backend="cpu", threads=1, ranks=SerialRanks(),
                              state=state)
    assert words in str(info.value)


def test_a_state_that_does_not_fit_stops_every_rank(tmp_path):
    """A one-rank state of another scene (more or fewer particles) given to 2 ranks: every
    rank raises the same DistributedError. Rank 0 found it alone while rank 1 waited for
    the particles in a collective forever (more particles), or the solvers refused the rows
    with an internal message (fewer)."""
    script = """if True:
        import json, sys
        from vesph.distributed import DistributedError, DistributedSimulation, make_ranks
        from vesph.scene import scene_from_dict
        from vesph.simulation import Simulation
        ranks = make_ranks(force_mpi=True)
        small = json.loads(sys.argv[2])
        big = json.loads(json.dumps(small))
        big["fluid"]["shapes"][0]["max"] = [0.2, 0.2, 0.2]
        seen = []
        for a, b in ((big, small), (small, big)):
            state = Simulation(scene_from_dict(a), backend="cpu", threads=1).save_state()
            try:
                DistributedSimulation(scene_from_dict(b), backend="cpu", ranks=ranks,
                                      state=state if ranks.rank == 0 else None)
            except DistributedError as exc:
                seen.append(str(exc))
        with open(f"{sys.argv[1]}/{ranks.rank}.txt", "w") as f:
            f.write(chr(10).join(seen))
    """
    cmd = [MPIEXEC, "-n", "2", sys.executable, "-c", script, str(tmp_path),
           json.dumps(LEAVE["data"])]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=_env())
    assert r.returncode == 0, r.stdout + r.stderr
    seen = [(tmp_path / f"{rank}.txt").read_text().splitlines() for rank in (0, 1)]
    assert seen[0] == seen[1] and len(seen[0]) == 2, seen
    assert all("the state does not fit this scene" in line for line in seen[0]), seen


def test_a_scene_warning_is_given_once(tmp_path):
    """A warning about the scene (here a fixed step over the acoustic limit) is one line on
    two ranks, as on one: rank 0's one-rank solver that builds the initial connections
    must not warn a second time."""
    cmd = [MPIEXEC, "-n", "2", sys.executable, "-m", "vesph.cli", "run", "sphere", "--set",
           "simulation.dp=0.05", "--set", "simulation.dt=0.01", "--end-time", "0.02",
           "--backend", "cpu", "--quiet", "--out", str(tmp_path / "out")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stderr.count("vesph: warning:") == 1 and "acoustic limit" in r.stderr, r.stderr


if __name__ == "__main__":
    _worker(json.loads(sys.argv[1]))


def test_decomposed_run_stops_when_every_particle_has_left(tmp_path):
    """LEAVE's cube thrown out of the box on two ranks: every rank sees the fluid gone at the
    same frame (the count is reduced over the ranks) and the run stops there together."""
    from vesph import io

    scene = tmp_path / "leave.toml"
    d = LEAVE["data"]
    shape = d["fluid"]["shapes"][0]
    scene.write_text(f"""
name = "leave"
[simulation]
dp = {d["simulation"]["dp"]}
end_time = 5.0
output_interval = 0.01
gravity = [0.0, 0.0, 0.0]
[fluid]
c0 = {d["fluid"]["c0"]}
correction = {d["fluid"]["correction"]}
[[fluid.shapes]]
type = "box"
min = {shape["min"]}
max = {shape["max"]}
velocity = {shape["velocity"]}
[domain]
min = {d["domain"]["min"]}
max = {d["domain"]["max"]}
walls = []
""")
    cmd = [MPIEXEC, "-n", "2", sys.executable, "-m", "vesph.cli", "run", str(scene),
           "--backend", "cpu", "--threads", "1", "--quiet", "--out", str(tmp_path / "out")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stderr.count("every fluid particle left the domain") == 1, r.stderr
    info = io.read_run(tmp_path / "out")
    assert info.meta["status"] == "finished" and info.meta["ranks"] == 2
    assert info.meta["time"] < 0.5 and info.meta["fluid_count"] == 0
    assert io.read_frame(info.frames[-1].file).count == 0


def test_mpi4py_missing_is_said_once_not_per_rank(tmp_path):
    # Under mpiexec -n 2 without mpi4py each rank printed the same line.
    fake = tmp_path / "site" / "mpi4py"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError(\"No module named 'mpi4py'\")\n")
    env = _env()
    env["PYTHONPATH"] = f"{tmp_path / 'site'}{os.pathsep}{env['PYTHONPATH']}"
    r = subprocess.run([MPIEXEC, "-n", "2", sys.executable, "-m", "vesph.cli", "run", "sphere",
                        "--set", "simulation.dp=0.05", "--out", str(tmp_path / "out"),
                        "--quiet"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("launched on 2 MPI ranks but mpi4py is missing") == 1, r.stderr
    assert r.stderr.count("\n") == 1, r.stderr
