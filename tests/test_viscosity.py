"""The physical viscosity (fluid.viscosity, kinematic nu): a shear layer that decays only
with it (its rate against Stokes' and its convergence: test_validation.py), conservation of
linear and angular momentum (a central force: a rigid spin is left alone), the viscous time step
bound, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from vesph.errors import SceneError
from vesph.scene import scene_from_dict
from vesph.simulation import Simulation
from vesph.validate import common, viscous_shear


def shear_decay(overrides: dict, backend: str = "cpu") -> tuple[float, float, float]:
    """scenes/viscous_shear.toml (validate/viscous_shear.py: a channel between no-slip walls,
    its halves sliding past each other): its sin(2 pi z / L) mode's amplitude at t = 0, its
    decay rate fitted over t in [0.01, 0.05] s, and the amplitude at 0.05 s."""
    sc = common.scene("viscous_shear", overrides)
    sim = Simulation(sc, backend=backend)
    lo, hi = sc.domain.min, sc.domain.max

    def amplitude():
        return viscous_shear.mode_amplitude(sim.positions().astype(np.float64),
                                            sim.velocities().astype(np.float64), lo, hi)

    first = amplitude()
    times = np.linspace(0.01, 0.05, 5)
    amps = []
    for t in times:
        sim.advance_to(t)
        amps.append(amplitude())
    return first, viscous_shear.fitted_rate(times, amps), amps[-1]


def test_shear_layer_without_viscosity_barely_decays():
    """The viscous shear case with nu = 0 (no XSPH, no alpha): only the walls' pressure
    damps the layer, under 10% in 0.05 s, against 35% with the scene's nu (its decay rate
    against Stokes': test_validation.py)."""
    first, _, last = shear_decay({"simulation.dp": 0.01, "fluid.viscosity": 0.0})
    assert last > 0.9 * first
    first, _, last = shear_decay({"simulation.dp": 0.01})
    assert last < 0.75 * first


@pytest.mark.gpu
def test_shear_layer_decays_alike_on_the_gpu():
    """The CUDA backend's viscous decay rate is the CPU's (the same pair function)."""
    _, rate_cpu, _ = shear_decay({})
    _, rate_gpu, _ = shear_decay({}, backend="cuda")
    assert rate_gpu == pytest.approx(rate_cpu, rel=1e-3)


def free_scene(nu: float, shapes: list[dict]) -> dict:
    return {"simulation": {"dp": 0.02, "gravity": [0.0, 0.0, 0.0], "output_interval": 0.0,
                           "density_update": "symplectic"},
            "fluid": {"c0": 20.0, "correction": 0.0, "xsph_eps": 0.0, "viscosity": nu,
                      "shapes": shapes},
            "domain": {"walls": []}}


def test_viscosity_leaves_a_rigid_spin_alone():
    """A ball spun at 5 rad/s with no walls or gravity, nu = 0.01 m^2/s (honey; the spin's
    viscous time R^2 / nu = 1 s): the force is along x_ij, and v_ij . x_ij = 0 in a rigid
    rotation, so the angular momentum is kept to 1% over 0.1 s and no momentum appears."""
    ball = {"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.1,
            "angular_velocity": [0.0, 0.0, 5.0]}
    sim = Simulation(scene_from_dict(free_scene(1e-2, [ball])), backend="cpu")
    spins = []
    for t in (0.0, 0.1):
        sim.advance_to(t)
        x, v = sim.positions().astype(np.float64), sim.velocities().astype(np.float64)
        spins.append(np.cross(x - x.mean(axis=0), v).sum(axis=0))
    assert spins[1][2] == pytest.approx(spins[0][2], rel=0.01)
    assert np.abs(v.sum(axis=0)).max() < 1e-4 * abs(spins[0][2]) / 0.1


def test_viscosity_conserves_momentum_and_damps_a_collision():
    """Two boxes of honey thrown at each other with no walls or gravity: the viscous force
    is antisymmetric, so the total momentum is kept to float32 round-off, and it dissipates:
    the relative motion's kinetic energy falls more than without the viscosity."""
    left = {"type": "box", "min": [0.1, 0.1, 0.1], "max": [0.2, 0.2, 0.2],
            "velocity": [0.5, 0.1, 0.0]}
    right = {"type": "box", "min": [0.24, 0.12, 0.1], "max": [0.34, 0.22, 0.2],
             "velocity": [-0.5, 0.0, 0.05]}

    def collide(nu):
        sim = Simulation(scene_from_dict(free_scene(nu, [left, right])), backend="cpu")
        v0 = sim.velocities().astype(np.float64)
        sim.advance_to(0.1)
        v = sim.velocities().astype(np.float64)
        rel = v - v.mean(axis=0)
        return v0, v, 0.5 * (rel * rel).sum()

    v0, v, e_visc = collide(5e-3)
    assert np.abs(v - v0).max() > 0.1  # they met
    assert np.abs(v.sum(axis=0) - v0.sum(axis=0)).max() < 2e-5 * np.abs(v0).sum()
    _, _, e_free = collide(0.0)
    assert e_visc < 0.7 * e_free


@pytest.mark.parametrize("backend", ["cpu", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_viscous_time_step_bound(backend):
    """The adaptive step is at most CFL 0.5 h^2 / nu (0.1 h^2 / nu at CFL 0.2): at
    nu = 1 m^2/s that is shorter than CFL h / c0, every step keeps to it (on the GPU too,
    which computes the step on the device), a smaller CFL shortens it; vesph check names
    it."""
    from vesph.check import report, summary
    from vesph.simulation import adaptive_step_limit

    nu = 1.0
    ball = {"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.08}
    scene = scene_from_dict(free_scene(nu, [ball]))
    sim = Simulation(scene, backend=backend)
    h = sim.initial.h
    bound = 0.2 * 0.5 * h * h / nu
    assert bound < sim.initial.cfl * h / sim.initial.c0
    assert adaptive_step_limit(sim.initial) == pytest.approx(bound)
    assert sim.dt == pytest.approx(bound, rel=1e-6)
    for _ in range(5):
        sim.step()
        assert sim.dt <= bound * (1 + 1e-6)
    assert "CFL 0.5 h^2 / nu" in report(summary(scene))
    slower = Simulation(scene.with_overrides({"simulation.cfl": 0.1}), backend=backend)
    assert slower.dt == pytest.approx(bound / 2, rel=1e-6)


def test_a_step_at_the_viscous_bound_is_stable():
    """The viscous shear layer at nu = 0.1 m^2/s and dp = 0.01, where the viscous bound sets
    the step: 300 steps at it and the flow only decays (max speed below the start's
    0.05 m/s). At a fixed 0.125 h^2 / nu (Morris et al.'s bound, this code's before) it
    reached 21.9 m/s by step 100 and left the box by step 200; at 0.118 it grows from step
    ~250; at 0.11 and 0.1 it decays: this kernel's explicit limit is about 0.115 h^2 / nu."""
    sc = common.scene("viscous_shear", {"simulation.dp": 0.01, "fluid.viscosity": 0.1})
    sim = Simulation(sc, backend="cpu")
    assert sim.dt == pytest.approx(0.1 * sim.initial.h**2 / 0.1, rel=1e-6)  # the bound
    v0 = np.abs(sim.velocities()).max()
    sim.step(300)
    assert np.abs(sim.velocities()).max() < v0


def test_a_fixed_step_over_the_viscous_limit_warns():
    from vesph.simulation import fixed_step_warning

    sc = common.scene("viscous_shear", {"simulation.dp": 0.01, "fluid.viscosity": 0.1})
    init = Simulation(sc, backend="cpu").initial
    limit = 0.115 * init.h**2 / 0.1
    over = sc.with_overrides({"simulation.dt": 1.1 * limit})
    msg = fixed_step_warning(Simulation(over, backend="cpu").initial)
    assert msg is not None and "explicit viscous limit" in msg and "fluid.viscosity" in msg
    under = sc.with_overrides({"simulation.dt": 0.9 * limit})
    assert fixed_step_warning(Simulation(under, backend="cpu").initial) is None


def test_verlet_refuses_a_viscosity():
    """The Verlet leapfrog amplifies a diffusion term at any step: refused at the key,
    pointing to the Euler step (which runs it)."""
    from vesph.scene import load_scene, builtin_scene_path

    with pytest.raises(SceneError, match=r"fluid\.viscosity: simulation\.integrator = "
                       r"'verlet' cannot run a viscosity.*integrator = 'euler'"):
        load_scene(builtin_scene_path("dam_break"), overrides={"fluid.viscosity": 1e-6})
    load_scene(builtin_scene_path("dam_break"), overrides={
        "fluid.viscosity": 1e-6, "simulation.integrator": "euler",
        "simulation.density_update": "symplectic"})


@pytest.mark.parametrize("value", [-1e-3, float("inf"), float("nan"), "honey"])
def test_viscosity_refused_at_its_key(value):
    data = free_scene(0.0, [{"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.08}])
    data["fluid"]["viscosity"] = value
    with pytest.raises(SceneError, match=r"fluid\.viscosity"):
        scene_from_dict(data)
