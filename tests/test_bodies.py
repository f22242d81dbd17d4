"""Moving obstacles ([domain.obstacles.motion]): the scene keys and their refusals, the
particles of a body on its closed-form path (translation, oscillation, turn, time window),
a piston that pushes water without letting it through, the frames (a bodies file per
frame, the fixed walls once), and a decomposed run's bodies. The step's terms against a
double-precision reference: tests/cpp (StepReference.MovingWalls*); the GPU against the
CPU: test_parity.py."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from vesph.errors import SceneError
from vesph.scene import builtin_scene_path, load_scene, scene_from_dict
from vesph.simulation import Simulation


def piston_scene(**motion) -> dict:
    """Water 0.3 x 0.1 x 0.1 m at rest in a closed box and a plate at its left end."""
    return {
        "name": "piston",
        "simulation": {"dp": 0.01, "end_time": 0.2, "output_interval": 0.0,
                       "integrator": "verlet", "density_update": "seed"},
        "fluid": {"correction": 0.0, "xsph_eps": 0.0, "artificial_viscosity": 0.02,
                  "density_diffusion": 0.1, "hydrostatic_init": True,
                  "shapes": [{"type": "box", "min": [0.06, 0.0, 0.0], "max": [0.36, 0.1, 0.1]}]},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [0.4, 0.1, 0.2],
                   "walls": ["z-", "x-", "x+", "y-", "y+"],
                   "obstacles": [{"type": "box", "min": [0.02, -0.1, -0.1],
                                  "max": [0.06, 0.2, 0.3], "motion": motion}]},
    }


def closed_form(x0: np.ndarray, m: dict, t: float) -> np.ndarray:
    """A body point's place at t (the scene's motion keys; numpy, double)."""
    start, stop = m.get("start", 0.0), m.get("stop", math.inf)
    tau = min(max(t - start, 0.0), stop - start)
    c = np.asarray(m["center"], float)
    d = (np.asarray(m.get("velocity", (0, 0, 0)), float) * tau
         + np.asarray(m.get("amplitude", (0, 0, 0)), float)
         * (math.sin(2 * math.pi * m.get("frequency", 0.0) * tau + m.get("phase", 0.0))
            - math.sin(m.get("phase", 0.0))))
    w = np.asarray(m.get("angular_velocity", (0, 0, 0)), float)
    r = x0 - c
    if np.linalg.norm(w) > 0:
        k, a = w / np.linalg.norm(w), np.linalg.norm(w) * tau
        r = (r * math.cos(a) + np.cross(k, r) * math.sin(a)
             + np.outer(r @ k, k) * (1 - math.cos(a)))
    return c + d + r


def test_motion_keys_are_checked():
    with pytest.raises(SceneError, match="stop"):
        scene_from_dict(piston_scene(start=0.5, stop=0.2))
    with pytest.raises(SceneError, match="velocty"):
        scene_from_dict(piston_scene(velocty=[1, 0, 0]))
    sc = load_scene(builtin_scene_path("wave_tank"),
                    overrides={"domain.obstacles.0.motion.velocity": [0.1, 0.0, 0.0]})
    assert sc.domain.obstacles[0].motion.velocity == (0.1, 0.0, 0.0)
    assert sc.domain.obstacles[0].motion.frequency == 1.0  # the other keys kept


def test_a_body_follows_its_closed_form_path():
    motion = {"velocity": [0.05, 0.0, 0.02], "amplitude": [0.0, 0.01, 0.0], "frequency": 5.0,
              "phase": 0.4, "angular_velocity": [0.0, 0.0, 2.0], "center": [0.04, 0.05, 0.1],
              "start": 0.01, "stop": 0.04}
    sim = Simulation(scene_from_dict(piston_scene(**motion)), backend="cpu")
    body = sim.boundary_bodies()
    assert set(np.unique(body)) == {0, 1}
    x0 = sim.boundary_positions().astype(np.float64)
    for t in (0.005, 0.02, 0.035, 0.06):
        sim.advance_to(t)
        now = sim.boundary_positions().astype(np.float64)
        want = closed_form(x0[body == 1], motion, sim.time)
        np.testing.assert_allclose(now[body == 1], want, atol=2e-6)
        np.testing.assert_array_equal(now[body == 0], x0[body == 0])  # the walls stay
    # Moved as a whole: it turned by 2 rad/s for 0.03 s about z and rests after the stop.
    assert np.abs(now[body == 1] - x0[body == 1]).max() > 0.001


def test_keyframe_keys_are_checked():
    keys = [{"time": 0.0}, {"time": 0.1, "position": [0.01, 0, 0]}]
    with pytest.raises(SceneError, match="keyframes alone.*velocity"):
        scene_from_dict(piston_scene(keyframes=keys, velocity=[0.1, 0, 0]))
    with pytest.raises(SceneError, match="increase"):
        scene_from_dict(piston_scene(keyframes=[{"time": 0.1}, {"time": 0.1}]))
    from vesph import _core
    from vesph.scene import MAX_KEYFRAMES

    assert MAX_KEYFRAMES == _core.max_body_keys  # the scene's limit is the core's
    with pytest.raises(SceneError, match="1 to 256"):
        scene_from_dict(piston_scene(keyframes=[{"time": 0.01 * k} for k in range(257)]))
    with pytest.raises(SceneError, match="positon"):
        scene_from_dict(piston_scene(keyframes=[{"time": 0.0, "positon": [0, 0, 0]}]))
    with pytest.raises(SceneError, match="interpolation"):
        scene_from_dict(piston_scene(keyframes=keys, interpolation="cubic"))
    with pytest.raises(SceneError, match="keyframes with interpolation"):
        scene_from_dict(piston_scene(velocity=[0.1, 0, 0], interpolation="linear"))
    with pytest.raises(SceneError, match="keyframes alone.*frequency, start"):
        scene_from_dict(piston_scene(keyframes=keys, frequency=2.0, start=0.1))
    # A run's scene written out in full (run.json, a resume) holds every default: it loads.
    full = scene_from_dict(piston_scene(keyframes=keys, interpolation="linear")).to_dict()
    assert scene_from_dict(full).domain.obstacles[0].motion.interpolation == "linear"
    scene_from_dict(scene_from_dict(piston_scene(velocity=[0.1, 0, 0])).to_dict())
    with pytest.raises(SceneError, match="first keyframe at the scene's pose"):
        scene_from_dict(piston_scene(keyframes=[{"time": 0.0, "rotation": [0, 0, 5]},
                                                {"time": 0.1}]))


def test_linear_keyframes_are_the_closed_form_motion():
    """A straight line at constant speed and a turn at a constant rate, as keyframes, move
    the body and the water as the closed-form velocity and angular velocity do."""
    u, w, t1 = 0.1, 2.0, 0.05
    closed = {"velocity": [u, 0.0, 0.0], "angular_velocity": [0.0, 0.0, w],
              "center": [0.04, 0.05, 0.1], "stop": t1}
    keyed = {"center": [0.04, 0.05, 0.1], "interpolation": "linear", "keyframes": [
        {"time": 0.0}, {"time": t1, "position": [u * t1, 0, 0],
                        "rotation": [0, 0, math.degrees(w * t1)]}]}
    a = Simulation(scene_from_dict(piston_scene(**closed)), backend="cpu", threads=1)
    b = Simulation(scene_from_dict(piston_scene(**keyed)), backend="cpu", threads=1)
    for t in (0.02, 0.06):
        a.advance_to(t)
        b.advance_to(t)
        assert b.time == pytest.approx(a.time, rel=1e-6)
        assert np.abs(b.boundary_positions() - a.boundary_positions()).max() < 2e-6
        assert np.abs(b.positions() - a.positions()).max() < 1e-5
    moved = a.boundary_bodies() == 1
    x0 = a.initial.boundary_positions
    assert np.abs(a.boundary_positions()[moved] - x0[moved]).max() > 0.004


def test_smooth_keyframes_pass_through_their_poses():
    """A smooth keyframed path (Catmull-Rom between the keys, at rest at its ends; its
    velocity against the derivative: tests/cpp): the body is at each key's pose at its
    time, goes out and comes back to where it began."""
    c = np.array([0.04, 0.05, 0.1])
    keys = [{"time": 0.0}, {"time": 0.02, "position": [0.01, 0, 0.005]},
            {"time": 0.05, "position": [0.02, 0, 0], "rotation": [0, 0, 10]},
            {"time": 0.08, "position": [0.0, 0, 0]}]
    sim = Simulation(scene_from_dict(piston_scene(center=list(c), keyframes=keys)),
                     backend="cpu", threads=1)
    body = sim.boundary_bodies() == 1
    x0 = sim.initial.boundary_positions[body].astype(np.float64)
    from vesph._core import body_points

    ref = np.ascontiguousarray(sim.initial.boundary_positions, np.float32)
    for k in keys:
        x, _ = body_points(ref, sim.boundary_bodies(), sim.initial.bodies, k["time"])
        th = np.radians(k.get("rotation", [0, 0, 0]))[2]
        r = x0 - c
        turned = np.column_stack([r[:, 0] * np.cos(th) - r[:, 1] * np.sin(th),
                                  r[:, 0] * np.sin(th) + r[:, 1] * np.cos(th), r[:, 2]])
        want = c + np.asarray(k.get("position", [0, 0, 0])) + turned
        np.testing.assert_allclose(np.asarray(x)[body], want, atol=2e-6)
    away = []
    while sim.time < 0.08:
        sim.step(5)
        away.append(np.linalg.norm(sim.boundary_positions()[body] - x0, axis=1).max())
    assert max(away) > 0.015 and away[-1] < 1e-3  # there and back
    sim.advance_to(0.1)
    np.testing.assert_allclose(sim.boundary_positions()[body], x0, atol=2e-6)


def test_an_obstacle_faster_than_c0_allows_warns():
    """c0 = coef_sound sqrt(g H) ~ 9.9 m/s here: a piston at 2 m/s (or a keyframed path
    reaching 1.9 m/s) pushes water at a fifth of c0 (4% compression), and says so; at
    0.1 m/s it does not."""
    from vesph.simulation import body_speed_warning, fastest_body_speeds

    def warning(**motion):
        sc = scene_from_dict(piston_scene(**motion))
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            sim = Simulation(sc, backend="cpu", threads=1)
        msg = body_speed_warning(sim.initial, sc)
        assert [str(w.message) for w in seen if "moves at up to" in str(w.message)] == (
            [msg] if msg else [])  # the run said it
        return fastest_body_speeds(sim.initial), msg

    speeds, msg = warning(velocity=[2.0, 0.0, 0.0], stop=0.01)
    assert speeds == [pytest.approx(2.0)]
    assert "domain.obstacles.0 moves at up to 2 m/s" in msg and "fluid.c0 >= 20 m/s" in msg
    speeds, msg = warning(keyframes=[{"time": 0.0}, {"time": 0.02, "position": [0.025, 0, 0]}])
    assert 1.8 < speeds[0] < 1.9 and msg is not None  # Hermite peak: 1.5 x 0.025 / 0.02
    speeds, msg = warning(velocity=[0.1, 0.0, 0.0], angular_velocity=[0.0, 0.0, 1.0])
    assert 0.1 < speeds[0] < 0.3 and msg is None


def test_a_piston_pushes_the_water_and_none_gets_through():
    """The plate moves 0.1 m/s into the water for 0.15 s (pushes 1.5 cm): the water moves
    with it, rises in front of it (volume kept), and no fluid particle passes into or
    behind the plate."""
    u = 0.1
    sim = Simulation(scene_from_dict(piston_scene(velocity=[u, 0.0, 0.0], stop=0.15)),
                     backend="cpu")
    n0 = sim.fluid_count
    sim.advance_to(0.15)
    x, v = sim.positions(), sim.velocities()
    plate_front = 0.06 + u * 0.15
    assert sim.fluid_count == n0
    assert x[:, 0].min() > plate_front - 0.5 * sim.initial.dp  # none inside or behind
    near = x[:, 0] < plate_front + 0.03
    assert v[near, 0].mean() > 0.5 * u  # the water at the plate moves with it
    assert v[:, 0].mean() > 0.0
    # Volume: the column is as long by 1.5 cm less, so it is higher (about 5% here).
    top = np.percentile(x[:, 2], 99)
    assert top > 0.1 - sim.initial.dp


def test_frames_write_the_bodies_each_frame_and_the_fixed_boundary_once(tmp_path):
    from vesph.io import read_frame
    from vesph.run import run_scene

    data = piston_scene(velocity=[0.1, 0.0, 0.0])
    data["simulation"].update(end_time=0.04, output_interval=0.02)
    meta = run_scene(scene_from_dict(data), tmp_path, backend="cpu", progress=False)
    assert meta["moving_bodies"] == 1
    frames = meta["frames"]
    assert len(frames) == 3 and all("bodies" in f for f in frames)
    fixed = read_frame(tmp_path / meta["boundary_file"])
    first = read_frame(tmp_path / frames[0]["bodies"])
    last = read_frame(tmp_path / frames[-1]["bodies"])
    assert len(fixed.positions) + len(first.positions) == meta["boundary_count"]
    np.testing.assert_allclose(last.positions[:, 0] - first.positions[:, 0],
                               0.1 * (frames[-1]["time"] - frames[0]["time"]), atol=1e-6)
    np.testing.assert_array_equal(first.point_data["id"], last.point_data["id"])
    assert set(first.point_data["body"]) == {1}
    assert json.loads((tmp_path / "run.json").read_text())["frames"][1]["bodies"]


def test_body_points_follow_the_closed_form_path():
    """The core's placement (what a decomposed run's ranks place their walls by) against
    the closed form, and its velocity against the path's finite difference."""
    from vesph._core import body_points

    motion = {"velocity": [0.05, 0.0, 0.02], "amplitude": [0.0, 0.01, 0.0], "frequency": 5.0,
              "phase": 0.4, "angular_velocity": [0.0, 0.0, 2.0], "center": [0.04, 0.05, 0.1],
              "start": 0.01, "stop": 0.04}
    sim = Simulation(scene_from_dict(piston_scene(**motion)), backend="cpu")
    init, body = sim.initial, sim.boundary_bodies()
    ref = np.ascontiguousarray(init.boundary_positions, np.float32)
    bodies = [list(map(float, b)) for b in init.bodies]
    for t in (0.0, 0.005, 0.02, 0.035, 0.06):
        x, v = (np.asarray(a, np.float64) for a in body_points(ref, body, bodies, t))
        np.testing.assert_allclose(x[body == 1], closed_form(ref[body == 1], motion, t),
                                   atol=2e-6)
        np.testing.assert_array_equal(x[body == 0], ref[body == 0])
        assert not v[body == 0].any()
        e = 1e-4
        fd = (closed_form(ref[body == 1], motion, t + e)
              - closed_form(ref[body == 1], motion, t - e)) / (2 * e)
        if 0.01 + e < t < 0.04 - e:
            np.testing.assert_allclose(v[body == 1], fd, atol=1e-4)
    with pytest.raises(ValueError, match="body index"):
        body_points(ref, np.full(len(ref), 2, np.int32), bodies, 0.0)


def test_a_decomposed_run_moves_its_bodies_as_one_rank():
    """One rank without MPI (the serial decomposition; several ranks: test_distributed.py):
    the piston's walls and the water they push as the single run's."""
    from vesph.distributed import DistributedSimulation, SerialRanks

    sc = scene_from_dict(piston_scene(velocity=[0.1, 0, 0], amplitude=[0, 0, 0.005],
                                      frequency=10.0))
    d = DistributedSimulation(sc, backend="cpu", threads=1, ranks=SerialRanks())
    sim = Simulation(sc, backend="cpu", threads=1)
    x0 = sim.boundary_positions()
    d.step(60)
    sim.step(60)
    assert d.time == pytest.approx(sim.time, rel=1e-6)  # dt: the same min, to round-off
    moved = sim.boundary_bodies() == 1
    assert np.abs(sim.boundary_positions()[moved] - x0[moved]).max() > 0.003
    np.testing.assert_array_equal(d.boundary_bodies(), sim.boundary_bodies())
    assert np.abs(d.boundary_positions() - sim.boundary_positions()).max() < 1e-6
    assert np.abs(d.positions() - sim.positions()).max() < 1e-6


def test_a_resume_leaves_no_bodies_files_of_the_killed_run(tmp_path):
    """As for the fluid frames (test_reliability.py): a resume to an earlier end than a
    killed run reached deletes that run's later bodies files too."""
    from vesph import io
    from vesph.checkpoint import read_checkpoint
    from vesph.run import run_scene

    data = piston_scene(velocity=[0.1, 0.0, 0.0])
    data["simulation"].update(end_time=0.04, output_interval=0.02)
    data["output"] = {"checkpoint_every": 2}
    out = tmp_path / "out"
    run_scene(scene_from_dict(data), out, backend="cpu", progress=False)
    at_frame_2 = (out / "checkpoint.npz").read_bytes()
    run_scene(None, out, backend="cpu", end_time=0.08, progress=False, resume=True)
    meta = json.loads((out / "run.json").read_text())
    assert len(meta["frames"]) == 5
    (out / "checkpoint.npz").write_bytes(at_frame_2)  # as a kill after frame 4 left it
    _, header = read_checkpoint(out / "checkpoint.npz")
    assert header["step"] == meta["frames"][2]["step"]
    io.write_json_atomic(out / "run.json", {**meta, "status": "running"})
    meta = run_scene(None, out, backend="cpu", end_time=0.06, progress=False, resume=True)
    assert [f["index"] for f in meta["frames"]] == [0, 1, 2, 3]
    assert sorted(p.name for p in (out / "frames").glob("bodies_*")) == [
        f"bodies_00000{i}.vtp" for i in range(4)]
