"""Floating obstacles ([domain.obstacles.floating]): rigid bodies the fluid moves (two-way
coupling). Their keys and refusals, their mass properties against closed forms, a free
fall, Archimedes' draft, a stone resting on the floor, the linear and angular momentum of
fluid and body together, a resume, and the frames' records. The rigid-body integrator:
tests/cpp (BodyMotion.Floating*); the GPU against the CPU: test_parity.py."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from vesph.errors import SceneError
from vesph.rigid import polyhedron_properties, solid_properties
from vesph.scene import (Box, Sphere, Tetrahedron, builtin_scene_path, load_scene,
                         scene_from_dict)
from vesph.simulation import Simulation


def tank_scene(density: float, end_time: float = 2.0, **floating) -> dict:
    """A 0.2 x 0.2 x 0.08 m board of the given density in 0.16 m of water (0.4 x 0.4 m
    tank, Adami's walls), its centre at 0.16 m."""
    return {
        "name": "buoy",
        "simulation": {"dp": 0.02, "end_time": end_time, "output_interval": 0.0,
                       "integrator": "verlet", "density_update": "seed", "boundary": "adami"},
        "fluid": {"correction": 0.0, "xsph_eps": 0.0, "artificial_viscosity": 0.02,
                  "density_diffusion": 0.1, "hydrostatic_init": True,
                  "shapes": [{"type": "box", "min": [0, 0, 0], "max": [0.4, 0.4, 0.16]}]},
        "domain": {"min": [0, 0, 0], "max": [0.4, 0.4, 0.36],
                   "obstacles": [{"type": "box", "min": [0.1, 0.1, 0.12],
                                  "max": [0.3, 0.3, 0.2],
                                  "floating": {"density": density, **floating}}]},
    }


def quiet(scene: dict) -> Simulation:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Simulation(scene_from_dict(scene), backend="cpu")


def test_floating_keys_are_checked():
    with pytest.raises(SceneError, match="density or mass"):
        scene_from_dict(tank_scene(500.0, mass=2.0))
    d = tank_scene(500.0)
    del d["domain"]["obstacles"][0]["floating"]["density"]
    with pytest.raises(SceneError, match="density or mass"):
        scene_from_dict(d)
    d = tank_scene(500.0)
    d["domain"]["obstacles"][0]["motion"] = {"velocity": [0.1, 0, 0]}
    with pytest.raises(SceneError, match="motion or floating"):
        scene_from_dict(d)
    with pytest.raises(SceneError, match="densty"):
        scene_from_dict(tank_scene(500.0, densty=3.0))
    with pytest.raises(SceneError, match="floating.density"):
        scene_from_dict(tank_scene(-1.0))


def test_mass_properties_match_closed_forms():
    box = Box(min=(0.0, 0.1, 0.2), max=(0.3, 0.2, 0.6))
    volume, centre, inertia = solid_properties(box)
    assert volume == pytest.approx(0.3 * 0.1 * 0.4)
    np.testing.assert_allclose(centre, [0.15, 0.15, 0.4])
    np.testing.assert_allclose(np.diag(inertia), np.array(
        [0.1**2 + 0.4**2, 0.3**2 + 0.4**2, 0.3**2 + 0.1**2]) * volume / 12)
    # The same box as a closed surface (12 triangles, outward), off its centre: the
    # tetrahedra's integrals give the closed form exactly.
    lo, hi = np.array(box.min), np.array(box.max)
    corner = np.array([[(hi if c >> a & 1 else lo)[a] for a in range(3)] for c in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tris = np.array([[corner[q[0]], corner[q[k]], corner[q[k + 1]]] for q in quads
                     for k in (1, 2)])
    v2, c2, i2 = polyhedron_properties(tris)
    assert v2 == pytest.approx(volume, rel=1e-12)
    np.testing.assert_allclose(c2, centre, atol=1e-12)
    np.testing.assert_allclose(i2, inertia, atol=1e-14)
    v3, _, i3 = polyhedron_properties(tris[:, ::-1])  # inward normals: the same solid
    assert v3 == pytest.approx(volume) and np.allclose(i3, inertia)
    # A tetrahedron against a Monte Carlo estimate of its integrals.
    tet = Tetrahedron(vertices=((0, 0, 0), (0.2, 0, 0), (0.05, 0.3, 0), (0.02, 0.04, 0.25)))
    volume, centre, inertia = solid_properties(tet)
    v = np.asarray(tet.vertices)
    assert volume == pytest.approx(abs(np.linalg.det(v[1:] - v[0])) / 6)
    np.testing.assert_allclose(centre, v.mean(axis=0), atol=1e-12)
    w = np.random.default_rng(1).dirichlet(np.ones(4), 400_000)  # uniform in the simplex
    r = w @ v - centre
    mc = volume * ((r**2).sum(axis=1).mean() * np.eye(3) - r.T @ r / len(r))
    np.testing.assert_allclose(inertia, mc, atol=0.01 * np.abs(inertia).max())
    # A sphere: 4/3 pi r^3, 2/5 M r^2.
    volume, centre, inertia = solid_properties(Sphere(center=(0.1, 0.2, 0.3), radius=0.05))
    assert volume == pytest.approx(4 / 3 * math.pi * 0.05**3)
    np.testing.assert_allclose(inertia, np.eye(3) * 0.4 * volume * 0.05**2)


def test_falls_freely_in_air():
    """A ball far from the fluid and the walls: z = z0 - g t^2 / 2, v = -g t."""
    d = tank_scene(800.0)
    d["domain"]["max"] = [0.4, 0.4, 1.2]
    d["domain"]["obstacles"] = [{"type": "sphere", "center": [0.2, 0.2, 1.0], "radius": 0.05,
                                 "floating": {"density": 800.0}}]
    sim = quiet(d)
    sim.advance_to(0.3)
    body = sim.floating_bodies()[0]
    t, g = sim.time, 9.81
    assert body["center"][2] == pytest.approx(1.0 - g * t**2 / 2, abs=g * t * 2 * sim.dt)
    assert body["velocity"][2] == pytest.approx(-g * t, rel=1e-5)
    assert body["center"][:2] == pytest.approx([0.2, 0.2], abs=1e-9)
    assert body["rotation"] == pytest.approx([1.0, 0.0, 0.0, 0.0])
    # Its particles move with it, rigidly.
    pts = sim.boundary_positions()[sim.boundary_bodies() == 1].astype(np.float64)
    ref = sim.initial.boundary_positions[sim.initial.boundary_body == 1]
    np.testing.assert_allclose(pts - ref, np.tile([0, 0, body["center"][2] - 1.0], (len(ref), 1)),
                               atol=2e-6)


@pytest.mark.parametrize("density", [250.0, 750.0])
def test_floats_at_archimedes_draft(density):
    """A board of a quarter and of three quarters the water's density, let go 1.5 cm too
    deep and too high, floats at the draft that displaces its weight (the water's level
    raised by what it displaces), within a fifth of dp on Adami's walls, upright."""
    sim = quiet(tank_scene(density))
    dp = sim.initial.dp
    heights = []
    for k in range(40):
        sim.advance_to(0.05 * (k + 1))
        heights.append(sim.floating_bodies()[0]["center"][2])
    draft = density / 1000.0 * 0.08
    level = (sim.fluid_count * dp**3 + 0.2 * 0.2 * draft) / (0.4 * 0.4)
    expected = level - draft + 0.04
    assert abs(heights[0] - expected) > 0.01  # (it starts off its balance)
    assert np.mean(heights[-10:]) == pytest.approx(expected, abs=0.2 * dp)
    assert sim.floating_bodies()[0]["rotation"][0] == pytest.approx(1.0, abs=1e-4)


def test_stone_sinks_and_rests_on_the_floor():
    """A block 2.5 times as dense as water sinks, stops on the floor (contact with its
    particles, no passing through) and stays."""
    d = tank_scene(2500.0, end_time=1.5)
    d["domain"]["obstacles"][0].update(min=[0.15, 0.15, 0.08], max=[0.25, 0.25, 0.16])
    sim = quiet(d)
    dp = sim.initial.dp
    sim.advance_to(1.5)
    body = sim.floating_bodies()[0]
    floor_top = -dp / 2  # the floor's top layer of particles
    lowest = float(sim.boundary_positions()[sim.boundary_bodies() == 1][:, 2].min())
    assert floor_top + 0.5 * dp < lowest < floor_top + 1.05 * dp
    assert np.linalg.norm(body["velocity"]) < 0.01
    assert body["center"][2] == pytest.approx(lowest + 0.04 - dp / 2, abs=1e-3)


def ball_momenta(sim: Simulation):
    """The linear and angular momentum (about the origin) of the fluid and the scene's one
    floating body, a ball (I = its inertia's xx), and the ball's own linear momentum."""
    m, numbers = sim.initial.mass, sim.initial.bodies[0]
    mass, inertia = numbers[17], numbers[18]
    x, v = sim.positions().astype(np.float64), sim.velocities().astype(np.float64)
    b = sim.floating_bodies()[0]
    c, vb = np.array(b["center"]), np.array(b["velocity"])
    linear = m * v.sum(axis=0) + mass * vb
    angular = (m * np.cross(x, v).sum(axis=0) + inertia * np.array(b["angular_velocity"])
               + mass * np.cross(c, vb))
    return linear, angular, mass * vb


def test_fluid_and_body_keep_their_momentum():
    """No gravity, no walls: a water cube at 1 m/s hits a floating ball. The linear and
    angular momentum of fluid and ball together are kept (the forces on the ball are the
    reactions to the fluid's, pair by pair), while the ball takes a good share."""
    d = {"name": "hit",
         "simulation": {"dp": 0.01, "end_time": 0.3, "output_interval": 0.0,
                        "gravity": [0, 0, 0], "boundary": "adami",
                        "integrator": "euler", "density_update": "symplectic"},
         "fluid": {"correction": 0.0, "xsph_eps": 0.0, "artificial_viscosity": 0.02,
                   "density_diffusion": 0.1, "viscosity": 1e-4,
                   "shapes": [{"type": "box", "min": [0.1, 0.25, 0.25],
                               "max": [0.2, 0.35, 0.35], "velocity": [1.0, 0.0, 0.0]}]},
         "domain": {"min": [0, 0, 0], "max": [0.6, 0.6, 0.6], "walls": [],
                    "obstacles": [{"type": "sphere", "center": [0.3, 0.3, 0.32],
                                   "radius": 0.05, "floating": {"density": 500.0}}]}}
    sim = quiet(d)
    p0, l0, _ = ball_momenta(sim)
    sim.advance_to(0.3)
    p1, l1, pb = ball_momenta(sim)
    assert sim.fluid_count == 1000  # (nobody left the box)
    np.testing.assert_allclose(p1, p0, atol=1e-6 * np.linalg.norm(p0))
    np.testing.assert_allclose(l1, l0, atol=1e-5 * np.linalg.norm(l0))
    assert pb[0] > 0.05 * p0[0]
    assert abs(sim.floating_bodies()[0]["angular_velocity"][1]) > 0.05  # (hit off-centre)


def test_floating_run_resumes_bitwise():
    sim = quiet(tank_scene(250.0))
    sim.step(60)
    state = sim.save_state()
    assert state["floating"].shape == (1, 19)
    other = quiet(tank_scene(250.0))
    other.load_state(state)
    sim.step(40)
    other.step(40)
    np.testing.assert_array_equal(sim.positions(), other.positions())
    assert sim.floating_bodies() == other.floating_bodies()
    bad = dict(state, floating=np.zeros((2, 19)))
    with pytest.raises(Exception, match="floating"):
        other.load_state(bad)


def test_floating_scene_frames_record_the_bodies(tmp_path):
    from vesph.run import run_scene

    scene = load_scene(builtin_scene_path("floating"), overrides={
        "simulation.dp": 0.03, "simulation.end_time": 0.06, "simulation.output_interval": 0.03})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meta = run_scene(scene, tmp_path, backend="cpu", progress=False)
    frame = json.loads((tmp_path / "run.json").read_text())["frames"][-1]
    assert meta["frames"][-1]["floating"] == frame["floating"]
    assert [b["body"] for b in frame["floating"]] == [1, 2, 3]
    ball = frame["floating"][0]
    assert ball["center"][2] < 0.32 and ball["velocity"][2] < 0  # falling
    assert math.isclose(sum(q * q for q in ball["rotation"]), 1.0, rel_tol=1e-6)
    assert (tmp_path / "frames" / "bodies_000002.vtp").exists()


def test_fluid_sticks_to_floating_obstacles():
    """With domain.stick, water of correction 0.3 sticks to the tank's walls and to the
    floating board (its pull shared by the two, stuck_pull), and the board floats on
    steadily: the floating scene under a gel stuck one-way blew up within 200 steps."""
    d = tank_scene(500.0)
    d["domain"]["stick"] = True
    d["simulation"].update(integrator="euler", density_update="symplectic")
    d["fluid"].update(correction=0.3)
    sim = quiet(d)
    sim.step(200)
    state = sim.save_state()
    nf = sim.initial_fluid_count
    partners = state["bpartner"].reshape(nf, -1)
    used = np.arange(partners.shape[1])[None] < state["bcount"][:, None]
    body = sim.boundary_bodies()[partners[used].astype(np.int64) - nf]
    assert (body == 0).sum() > 100 and (body == 1).sum() > 20  # walls and the board
    assert float(np.abs(sim.velocities()).max()) < 0.5
    assert abs(sim.floating_bodies()[0]["velocity"][2]) < 0.2


def stuck_gel_scene(stick: bool) -> dict:
    """No gravity, no walls: a heavy ball (2.6 kg) leaves a 0.58 kg gel slab that lies on it
    at 0.5 m/s, spinning at 4 rad/s."""
    return {"name": "pull",
            "simulation": {"dp": 0.01, "end_time": 0.1, "output_interval": 0.0,
                           "gravity": [0, 0, 0], "integrator": "euler",
                           "density_update": "symplectic"},
            "fluid": {"correction": 0.3, "xsph_eps": 0.0, "c0": 10.0,
                      "shapes": [{"type": "box", "min": [0.24, 0.24, 0.35],
                                  "max": [0.36, 0.36, 0.39]}]},
            "domain": {"min": [0, 0, 0], "max": [0.6, 0.6, 0.6], "walls": [], "stick": stick,
                       "obstacles": [{"type": "sphere", "center": [0.3, 0.3, 0.3],
                                      "radius": 0.05, "floating": {
                                          "density": 5000.0, "velocity": [0.0, 0.0, -0.5],
                                          "angular_velocity": [0.0, 0.0, 4.0]}}]}}


def test_stuck_gel_and_body_keep_their_momentum():
    """A ball leaves the gel stuck to it. The stuck connections pull the gel after it and
    the ball back (the pull's shares: stuck_pull; the ball's: stage 3c): the linear and
    angular momentum of gel and ball together are kept, the gel follows the ball and turns
    with it, and the ball slows. Without stick the ball leaves the gel behind."""
    def run(stick: bool):
        sim = quiet(stuck_gel_scene(stick))
        p0, l0, _ = ball_momenta(sim)
        sim.advance_to(0.1)
        p1, l1, _ = ball_momenta(sim)
        return sim, (p0, l0), (p1, l1)

    sim, (p0, l0), (p1, l1) = run(True)
    np.testing.assert_allclose(p1, p0, atol=1e-5 * np.linalg.norm(p0))
    # (The angular momentum to 1e-4: the gel's own connections and pressure lose about
    # 1.3e-5 kg m^2/s of it over 0.1 s when it spins and moves alone, as it does here.)
    np.testing.assert_allclose(l1, l0, atol=1e-4 * np.linalg.norm(l0))
    ball = sim.floating_bodies()[0]
    v, x = sim.velocities().astype(np.float64), sim.positions().astype(np.float64)
    gel_vz = v[:, 2].mean()
    assert gel_vz < -0.1  # the gel follows
    assert -0.48 < ball["velocity"][2] < gel_vz + 0.1  # and the ball slows, pulling it
    r = x[:, :2] - np.array(ball["center"][:2])
    spin = ((r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]) / (r**2).sum(axis=1)).mean()
    assert spin > 0.3  # the gel turns with the ball (it has no spin of its own)
    assert ball["angular_velocity"][2] < 4.0

    free, _, _ = run(False)
    assert free.velocities()[:, 2].mean() > -0.1  # left behind (its pressure's suction)
    assert free.floating_bodies()[0]["velocity"][2] == pytest.approx(-0.5, abs=0.01)


def test_sticky_wall_catches_the_ball():
    """scenes/sticky_wall.toml at dp = 0.02: the ball thrown at the gel on the far wall
    sticks and hangs there, held up against gravity; at gel that does not stick it falls to
    the floor (measured at 0.6 s: its centre at 0.152 m, against 0.031 m)."""
    def thrown(stick: bool) -> dict:
        scene = load_scene(builtin_scene_path("sticky_wall"), overrides={
            "simulation.dp": 0.02, "domain.stick": stick})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = Simulation(scene, backend="cpu")
        sim.advance_to(0.6)
        return sim.floating_bodies()[0]

    held, fell = thrown(True), thrown(False)
    assert held["center"][0] > 0.44 and held["center"][2] > 0.1
    assert np.linalg.norm(held["velocity"]) < 0.1
    assert fell["center"][2] < 0.07


def test_glancing_balls_with_friction_keep_their_momentum():
    """Two balls with friction 0.8 and 0.2 (the pair's sqrt(mu_1 mu_2) from both sides) meet
    off-centre at 0.5 m/s each, no gravity: the linear and angular momentum of the two
    together are kept (the friction acts at the contact point; measured 2.4e-8 of the
    angular, 8% off when it acted at each particle), and friction spins them up more than
    the bare contact does (10.1 against 5.3 rad/s: the lattice's bumps turn them too)."""
    def glance(friction: tuple[float, float]):
        d = tank_scene(500.0)
        d["simulation"].update(gravity=[0, 0, 0], end_time=0.5)
        d["fluid"].update(hydrostatic_init=False, c0=10.0, shapes=[
            {"type": "box", "min": [0.0, 0.0, 0.0], "max": [0.06, 0.06, 0.06]}])
        d["domain"].update(walls=[], max=[0.6, 0.4, 0.4], obstacles=[
            {"type": "sphere", "center": [0.2, 0.2, 0.22], "radius": 0.05, "floating": {
                "density": 500.0, "velocity": [0.5, 0, 0], "friction": friction[0]}},
            {"type": "sphere", "center": [0.4, 0.2, 0.17], "radius": 0.05, "floating": {
                "density": 500.0, "velocity": [-0.5, 0, 0], "friction": friction[1]}}])
        sim = quiet(d)
        mass, inertia = sim.initial.bodies[0][17], sim.initial.bodies[0][18]

        def momenta():
            bodies = sim.floating_bodies()
            c = [np.array(b["center"]) for b in bodies]
            v = [np.array(b["velocity"]) for b in bodies]
            w = [np.array(b["angular_velocity"]) for b in bodies]
            return (mass * (v[0] + v[1]), sum(mass * np.cross(c[k], v[k]) + inertia * w[k]
                                               for k in (0, 1)), np.linalg.norm(w[0]))

        p0, l0, _ = momenta()
        sim.advance_to(0.4)
        p1, l1, spin = momenta()
        np.testing.assert_allclose(p1, p0, atol=1e-6 * mass)
        np.testing.assert_allclose(l1, l0, atol=1e-5 * np.linalg.norm(l0))
        return spin

    assert glance((0.8, 0.2)) > 1.5 * glance((0.0, 0.0))


def slide_scene(friction: float) -> dict:
    """A 0.1 x 0.1 x 0.05 m box of 2500 kg/m^3 (1.25 kg, held upright) on the floor,
    sliding at 0.5 m/s; a little water in a far corner."""
    return {"name": "slide",
            "simulation": {"dp": 0.01, "end_time": 0.4, "output_interval": 0.0},
            "fluid": {"correction": 0.0, "xsph_eps": 0.0,
                      "shapes": [{"type": "box", "min": [0, 0, 0], "max": [0.06, 0.06, 0.04]}]},
            "domain": {"min": [0, 0, 0], "max": [1.0, 0.3, 0.3], "walls": ["z-", "x-", "y-"],
                       "obstacles": [{"type": "box", "min": [0.3, 0.1, 0.0],
                                      "max": [0.4, 0.2, 0.05], "floating": {
                                          "density": 2500.0, "velocity": [0.5, 0.0, 0.0],
                                          "rotates": False, "friction": friction}}]}}


def test_friction_stops_a_sliding_box():
    """Coulomb friction mu stops a box sliding at v0 = 0.5 m/s within v0^2 / (2 g (mu +
    mu_0)), to 10%: mu_0 is the particle floor's own roughness (its bumps hold a box that
    slides on them without friction: about 0.2, from the frictionless slide's distance).
    Measured 0.025 and 0.015 m for mu = 0.3 and 0.6 against 0.0257 and 0.0160."""
    def slide(friction: float) -> float:
        sim = quiet(slide_scene(friction))
        x0 = sim.floating_bodies()[0]["center"][0]
        sim.advance_to(0.4)
        body = sim.floating_bodies()[0]
        assert abs(body["velocity"][0]) < 0.02  # stopped
        return body["center"][0] - x0

    v0, g = 0.5, 9.81
    mu_0 = v0**2 / (2 * g * slide(0.0))
    assert 0.1 < mu_0 < 0.3
    for mu in (0.3, 0.6):
        assert slide(mu) == pytest.approx(v0**2 / (2 * g * (mu + mu_0)), rel=0.1)
    with pytest.raises(SceneError, match="friction"):
        scene_from_dict(slide_scene(-0.1))


def test_decomposed_run_refuses_floating():
    from vesph.distributed import DistributedError, DistributedSimulation

    with pytest.raises(DistributedError, match="floats"):
        DistributedSimulation(scene_from_dict(tank_scene(500.0)), backend="cpu")


def test_two_bodies_bounce_off_each_other():
    """No gravity, no fluid near: two balls meet at 0.5 m/s each. The contact pushes them
    apart without letting them through each other, and their momentum is kept (the pair's
    forces are equal and opposite)."""
    d = tank_scene(500.0)
    d["simulation"].update(gravity=[0, 0, 0], end_time=0.5)
    d["fluid"].update(hydrostatic_init=False, c0=10.0, shapes=[
        {"type": "box", "min": [0.0, 0.0, 0.0], "max": [0.06, 0.06, 0.06]}])
    d["domain"].update(walls=[], max=[0.6, 0.4, 0.4], obstacles=[
        {"type": "sphere", "center": [0.2, 0.2, 0.2], "radius": 0.05,
         "floating": {"density": 500.0, "velocity": [0.5, 0, 0]}},
        {"type": "sphere", "center": [0.4, 0.2, 0.2], "radius": 0.05,
         "floating": {"density": 500.0, "velocity": [-0.5, 0, 0]}}])
    sim = quiet(d)
    dp, body = sim.initial.dp, sim.boundary_bodies()
    closest = np.inf
    while sim.time < 0.4:
        sim.step(10)
        x = sim.boundary_positions()
        a, b = x[body == 1].astype(np.float64), x[body == 2].astype(np.float64)
        closest = min(closest, float(np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min()))
    va, vb = (sim.floating_bodies()[k]["velocity"][0] for k in (0, 1))
    assert va == pytest.approx(-vb, abs=1e-6)  # equal masses: the momentum stays 0
    assert va < -0.05 and vb > 0.05  # they bounced (measured 0.092 m/s: the dashpot takes most)
    assert 0.5 * dp < closest < dp
