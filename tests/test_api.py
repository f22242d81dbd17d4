"""The Python API (vesph.Simulation and the package's functions) on bad arguments and at its
edges: one-line VesphErrors, never a crash, a hang or a silent wrong result."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import vesph
from vesph.scene import builtin_scene_path


def coarse(name="sphere", **overrides):
    return vesph.load_scene(builtin_scene_path(name),
                            overrides={"simulation.dp": 0.05, **overrides})


@pytest.fixture(scope="module")
def stepped():
    """A coarse sphere with stick on, landed (wall connections made), and its state."""
    sim = vesph.Simulation(coarse(**{"domain.stick": True}), backend="cpu")
    sim.advance_to(0.2)
    assert sim.connection_stats()["boundary_connections"] > 0
    return sim, sim.save_state()


def edited(state, **changes):
    out = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in state.items()}
    for key, change in changes.items():
        out[key] = change(out[key]) if callable(change) else change
    return out


def set_all(value):
    def change(a):
        a[...] = value
        return a
    return change


# Indices the core follows unchecked: each crashed the process (segmentation fault) at the
# next step, after a load_state that raised nothing.
CRASHED = {
    "conn_partner": ("conn_partner", 10**9, "a connection to a particle that is not fluid"),
    "conn_count": ("conn_count", 250, "more connections per particle than its slots"),
    "material": ("pos", None, "walls or materials"),
    "bpartner": ("bpartner", 10**9, "a wall connection to a particle that is not a wall"),
    "bcount": ("bcount", 255, "more wall connections per particle than its slots"),
}


@pytest.mark.parametrize("case", sorted(CRASHED))
@pytest.mark.parametrize("through", ["load_state", "core"])
def test_load_state_with_bad_indices_is_refused_not_a_crash(case, through):
    # "core": the core's own check (DistributedSimulation hands the ranks' states to it).
    key, value, message = CRASHED[case]
    call = "sim.load_state" if through == "load_state" else "sim._solver.load_state"
    code = textwrap.dedent(f"""
        import sys, numpy as np, vesph
        from vesph.scene import builtin_scene_path
        scene = vesph.load_scene(builtin_scene_path("sphere"), overrides={{
            "simulation.dp": 0.05, "domain.stick": True}})
        sim = vesph.Simulation(scene, backend="cpu")
        sim.advance_to(0.2)
        st = sim.save_state()
        if {key!r} == "pos":
            st["pos"][:, 3] = 7.0  # a material the scene does not have
        else:
            st[{key!r}][:] = {value!r}
        if {key!r} == "bpartner":
            st["bcount"][:] = 4
        try:
            {call}(st)
        except Exception as exc:
            print("refused:", type(exc).__name__, exc)
            sys.exit(0)
        sim.step(3)
        print("loaded and stepped")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, f"exit {r.returncode}: {r.stdout}{r.stderr[-500:]}"
    assert r.stdout.count("\n") == 1, r.stdout
    if through == "core":
        core = "a material that is not the scene's" if case == "material" else message
        assert r.stdout.startswith("refused: ValueError checkpoint holds") and core in r.stdout
    else:
        assert r.stdout.startswith("refused: VesphError state does not fit this scene")
        assert message in r.stdout


@pytest.mark.parametrize("changes, message", [
    ({"time": float("nan")}, "time nan is not finite"),  # loaded: advance_to then never stepped
    ({"dt": -1e-4}, "dt = -0.0001"),  # loaded: the next step ran time backwards
    ({"dt": 0.0}, "dt = 0"),
    ({"dt": float("inf")}, "dt = inf"),
    ({"step": -5}, "step -5 is not in [0, 2**63)"),
    ({"step": np.uint64(2**63)}, "is not in [0, 2**63)"),  # std::bad_cast
    ({"time": "0.1"}, "'time' must be a number"),  # RuntimeError: std::bad_cast
    ({"n_active": -1}, "n_active = -1"),  # RuntimeError: std::bad_cast
    ({"pos": lambda a: np.ascontiguousarray(a.T)}, "'pos' has shape"),  # loaded as garbage
    ({"ids": lambda a: a.astype(np.float32)}, "'ids' holds float32"),  # loaded, cast
    ({"conn_rest": set_all(np.nan)}, "non-finite rest length"),
    ({"brest": set_all(np.inf)}, "non-finite rest length"),
    ({"pos": lambda a: a + np.float32(0.5)}, "walls or materials are not this scene's"),
])
def test_load_state_refuses_what_does_not_fit_in_one_line(stepped, changes, message):
    sim, state = stepped
    before = sim.save_state()
    with pytest.raises(vesph.VesphError, match="state does not fit this scene") as exc:
        sim.load_state(edited(state, **changes))
    assert message in str(exc.value) and "\n" not in str(exc.value)
    after = sim.save_state()  # the run is left as it was
    assert after["step"] == before["step"] and np.array_equal(after["pos"], before["pos"])


def test_load_state_of_another_scene_with_the_same_counts_is_refused():
    # The same sphere in a box shifted by 0.05 m: as many particles, other walls.
    a = vesph.Simulation(coarse(), backend="cpu")
    shifted = coarse(**{"domain.min": [0.05, 0.0, 0.0], "domain.max": [0.65, 0.6, 0.6]})
    b = vesph.Simulation(shifted, backend="cpu")
    assert (a.initial_fluid_count, a.boundary_count) == (b.initial_fluid_count, b.boundary_count)
    with pytest.raises(vesph.VesphError, match="walls or materials are not this scene's"):
        b.load_state(a.save_state())


def test_load_state_accepts_what_save_state_and_checkpoints_give(stepped, tmp_path):
    # The checks refuse nothing a run writes: its state, a checkpoint read back, numpy
    # scalars and wider integer arrays; the resumed run is the one never stopped.
    from vesph.checkpoint import read_checkpoint, write_checkpoint

    sim, state = stepped
    straight = vesph.Simulation(sim.scene, backend="cpu")
    straight.step(sim.step_count + 10)
    write_checkpoint(tmp_path / "c.npz", state, {"scene": {}})
    loaded, _ = read_checkpoint(tmp_path / "c.npz")
    for st in (loaded, edited(state, ids=lambda a: a.astype(np.int64),
                              step=np.int64(state["step"]), time=np.float64(state["time"]))):
        resumed = vesph.Simulation(sim.scene, backend="cpu")
        resumed.load_state(st)
        resumed.step(10)
        np.testing.assert_array_equal(resumed.positions(), straight.positions())
        assert resumed.connection_stats() == straight.connection_stats()


def test_accessors_return_copies():
    sim = vesph.Simulation(coarse(), backend="cpu")
    sim.step(2)
    walls = sim.boundary_positions()
    assert walls.shape == (sim.boundary_count, 3) and walls.dtype == np.float32
    walls[:] = 0.0  # the caller's array (it was the initial state's: the walls moved)
    assert np.abs(sim.boundary_positions()).max() > 0.0
    assert np.abs(sim.initial.boundary_positions).max() > 0.0
    for get in (sim.positions, sim.velocities, sim.densities, sim.pressures, sim.ids):
        a = get()
        expected = a.copy()
        a[...] = 0
        np.testing.assert_array_equal(get(), expected)


def test_step_and_advance_to_arguments():
    sim = vesph.Simulation(coarse(), backend="cpu")
    # A count past int64 raised a TypeError listing the core's whole signature.
    for bad in (2**63, 2**70):
        with pytest.raises(vesph.VesphError, match=r"step count must be an integer in \[0, 2\*\*63\)"):
            sim.step(bad)
        with pytest.raises(vesph.VesphError, match="max_steps must be an integer"):
            sim.advance_to(0.01, max_steps=bad)
    # max_steps was int()-ed: 1.7 took one step, -1 and True ran as 0 and 1, None and inf
    # raised TypeError / OverflowError.
    for bad in (1.7, -1, True, None, float("inf"), "5"):
        with pytest.raises(vesph.VesphError, match="max_steps must be an integer"):
            sim.advance_to(0.01, max_steps=bad)
    # The time was float()-ed: "0.1" ran, None and 1j raised TypeError.
    for bad in ("0.1", None, 1j, True, float("nan")):
        with pytest.raises(vesph.VesphError, match="advance_to needs a finite time"):
            sim.advance_to(bad)
    assert sim.step_count == 0 and sim.time == 0.0
    sim.advance_to(np.float32(0.004), max_steps=np.int64(3))
    assert sim.step_count == 3
    sim.advance_to(0.002)  # a time already reached: no step
    sim.step(np.uint8(0))
    assert sim.step_count == 3


def test_threads_and_device_arguments():
    scene = coarse()
    for bad in (2**31, 2**40):  # raised a TypeError listing the core's whole signature
        with pytest.raises(vesph.VesphError, match="threads must be an integer >= 0"):
            vesph.Simulation(scene, backend="cpu", threads=bad)
    for bad in (-1, 1.5, "0", None, True, 2**40):  # passed unseen, or a TypeError
        with pytest.raises(vesph.VesphError, match="device must be a CUDA device index"):
            vesph.Simulation(scene, backend="cpu", device=bad)
    sim = vesph.Simulation(scene, backend="cpu", threads=np.int64(1), device=np.int32(0))
    sim.step(1)
    assert sim.step_count == 1


def test_health_speed_limit():
    sim = vesph.Simulation(coarse(**{"fluid.shapes.0.velocity": [2.0, 0.0, 0.0]}),
                           backend="cpu")
    # The limit given is not c0: the message said "(the speed of sound c0)" all the same.
    problem = sim.health(speed_limit=1.0)
    assert problem is not None and "faster than 1 m/s" in problem
    assert "c0" not in problem
    for bad in (float("nan"), float("inf"), 0.0, -1.0, "1", True):  # nan: every particle passed
        with pytest.raises(vesph.VesphError, match="speed_limit must be a finite number > 0"):
            sim.health(speed_limit=bad)
    assert sim.health(speed_limit=np.float32(3.0)) is None


def thrown_gel(dp=0.02):
    """A gel cube thrown at 3 m/s out of a box without walls: gone by t ~ 0.06 s."""
    side = 0.06
    return vesph.scene.scene_from_dict({
        "name": "thrown",
        "simulation": {"dp": dp, "end_time": 1.0, "output_interval": 0.01,
                       "gravity": [0.0, 0.0, 0.0]},
        "fluid": {"c0": 10.0, "correction": 0.01,
                  "shapes": [{"type": "box", "min": [0.1, 0.1, 0.1],
                              "max": [0.1 + side, 0.1 + side, 0.1 + side],
                              "velocity": [3.0, 0.0, 0.0]}]},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [0.3, 0.3, 0.3], "walls": []},
    })


def connections_among(sim) -> int:
    """Live connections between the fluid particles the accessors return, from the state."""
    st = sim.save_state()
    nf = sim.initial_fluid_count
    stride = len(st["conn_partner"]) // nf
    active = np.zeros(nf, bool)
    active[sim.ids()] = True
    n = 0
    for i in np.nonzero(active)[0]:
        for k in range(st["conn_count"][i]):
            slot = i * stride + k
            n += bool(st["conn_rest"][slot] >= 0 and active[st["conn_partner"][slot]])
    return n


def test_connection_stats_leave_out_particles_removed_this_step():
    sim = vesph.Simulation(thrown_gel(), backend="cpu")
    n0 = sim.connection_stats()["fluid_connections"]
    assert n0 == connections_among(sim) > 0
    counts = [sim.fluid_count]
    while sim.fluid_count and sim.step_count < 400:
        sim.step(1)
        if sim.fluid_count != counts[-1]:  # a step that moved particles out
            counts.append(sim.fluid_count)
            # The core counted them until the next step (measured: 252 connections left of
            # 18 particles, 146 among them; 40 when none was left).
            assert sim.connection_stats()["fluid_connections"] == connections_among(sim)
    assert counts[-1] == 0 and len(counts) > 2, counts
    assert sim.connection_stats()["fluid_connections"] == 0


def test_stuck_particles_that_left_the_run_are_not_counted(stepped):
    # Stuck particles put below the floor leave the run at the next step; their wall rows
    # stayed in the counts for good (the core summed bcount over every id).
    sim, state = stepped
    stuck = np.nonzero(state["bcount"])[0]
    assert len(stuck) > 0
    moved = edited(state)
    ids = moved["ids"].astype(np.int64)
    where = np.nonzero(np.isin(ids, stuck))[0]  # rows of the stuck ids
    moved["pos"][where, 2] = -1.0
    sim2 = vesph.Simulation(coarse(**{"domain.stick": True}), backend="cpu")
    sim2.load_state(moved)
    for steps in (1, 1, 1):
        sim2.step(steps)
        stats = sim2.connection_stats()
        bcount = sim2.save_state()["bcount"]
        active = np.zeros(len(bcount), bool)
        active[sim2.ids()] = True
        assert not active[stuck].any()
        assert stats["stuck_particles"] == np.count_nonzero(bcount[active])
        assert stats["boundary_connections"] == int(bcount[active].sum())


def test_load_scene_takes_paths_only():
    # An int went to open() as a file descriptor: 0 read stdin (a hang at a terminal) and
    # the `with` closed it; 1 closed stdout. None and bytes raised TypeError.
    code = textwrap.dedent("""
        import os, sys, vesph
        for bad in (0, 1, None, b"scenes/sphere.toml", 2.5):
            try:
                vesph.load_scene(bad)
            except vesph.VesphError as exc:
                print("refused:", exc, flush=True)
        os.fstat(0), os.fstat(1)  # still open
    """)
    r = subprocess.run([sys.executable, "-c", code], input="", capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr[-500:]
    lines = r.stdout.splitlines()
    assert len(lines) == 5 and all(
        line.startswith("refused: load_scene: expected the path of a scene file")
        for line in lines), r.stdout
    assert vesph.load_scene(str(builtin_scene_path("sphere"))).name == "sphere"


def test_load_scene_overrides_take_numpy_values():
    # np.int64 and np.bool_ were refused ("expected an integer, got np.int64(3)").
    scene = vesph.load_scene(builtin_scene_path("sphere"), overrides={
        "output.checkpoint_every": np.int64(3), "domain.stick": np.bool_(True),
        "simulation.dp": np.float32(0.05), "simulation.gravity": np.array([0.0, 0.0, -1.0]),
        "fluid.shapes.0.center": np.arange(3) * 0.1 + 0.2})
    assert scene.output.checkpoint_every == 3 and scene.domain.stick is True
    assert scene.simulation.gravity == (0.0, 0.0, -1.0)
    assert np.allclose(scene.fluid.shapes[0].center, (0.2, 0.3, 0.4))
    table = vesph.load_scene(builtin_scene_path("sphere"),
                             overrides={"domain": {"stick": np.bool_(True)}})
    assert table.domain.stick is True
    with pytest.raises(vesph.SceneError, match="output.checkpoint_every"):
        vesph.load_scene(builtin_scene_path("sphere"),
                         overrides={"output.checkpoint_every": np.float64(2.5)})


@pytest.mark.parametrize("err, warned", [
    ("cudaErrorInsufficientDriver: CUDA driver version is insufficient for CUDA runtime "
     "version", True),  # a driver older than the runtime: a GPU the user meant to use
    ("cudaErrorSystemDriverMismatch: system has unsupported display driver / cuda driver "
     "combination", True),
    ("no NVIDIA driver found", False),  # a laptop, CI, a CPU-only container
    ("cudaErrorNoDevice: no CUDA-capable device is detected", False),  # CUDA_VISIBLE_DEVICES=
])
def test_cuda_that_cannot_run_is_named(monkeypatch, err, warned):
    """A CUDA build where the runtime gives no GPU: `cuda` is refused with the runtime's
    error, and `auto` runs on the CPU — saying so, once and on rank 0 only, where a driver
    is there but fails; silently where there is no GPU or no driver."""
    import warnings

    import vesph.distributed  # noqa: F401  (imported with the real core: it reads it)
    import vesph.simulation as simulation
    from vesph.errors import BackendError, VesphWarning

    class Core:
        @staticmethod
        def cuda_compiled():
            return True

        @staticmethod
        def cuda_device_error():
            return err

    monkeypatch.setattr(simulation, "_core", lambda: Core)
    monkeypatch.setattr(simulation, "_warned_fallback", False)
    for var in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "MV2_COMM_WORLD_RANK", "PMIX_RANK"):
        monkeypatch.delenv(var, raising=False)
    assert simulation.available_backends() == ["cpu"]
    with pytest.raises(BackendError) as info:
        simulation.resolve_backend("cuda")
    assert str(info.value) == f"backend 'cuda' is not available: no usable CUDA GPU ({err})"

    def said(rank: str) -> list[str]:
        monkeypatch.setattr(simulation, "_warned_fallback", False)
        monkeypatch.setenv("PMI_RANK", rank)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert simulation.resolve_backend("auto") == "cpu"
            assert simulation.resolve_backend("auto") == "cpu"  # a second time: no repeat
        return [str(w.message) for w in caught if issubclass(w.category, VesphWarning)]

    assert said("0") == ([f"running on the CPU: no usable CUDA GPU ({err})"] if warned else [])
    assert said("1") == []  # the other ranks of mpirun leave it to rank 0
    Core.cuda_device_error = staticmethod(lambda: "")
    assert simulation.resolve_backend("auto") == "cuda" == simulation.resolve_backend("cuda")
