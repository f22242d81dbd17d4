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
    """The adaptive step is at most 0.125 h^2 / nu (Morris et al. 1997): at nu = 1 m^2/s
    that is shorter than CFL h / c0, and every step keeps to it (on the GPU too, which
    computes the step on the device); vesph check names it."""
    from vesph.check import report, summary
    from vesph.simulation import adaptive_step_limit

    nu = 1.0
    ball = {"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.08}
    scene = scene_from_dict(free_scene(nu, [ball]))
    sim = Simulation(scene, backend=backend)
    h = sim.initial.h
    bound = 0.125 * h * h / nu
    assert bound < sim.initial.cfl * h / sim.initial.c0
    assert adaptive_step_limit(sim.initial) == pytest.approx(bound)
    assert sim.dt == pytest.approx(bound, rel=1e-6)
    for _ in range(5):
        sim.step()
        assert sim.dt <= bound * (1 + 1e-6)
    assert "0.125 h^2 / nu" in report(summary(scene))


@pytest.mark.parametrize("value", [-1e-3, float("inf"), float("nan"), "honey"])
def test_viscosity_refused_at_its_key(value):
    data = free_scene(0.0, [{"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.08}])
    data["fluid"]["viscosity"] = value
    with pytest.raises(SceneError, match=r"fluid\.viscosity"):
        scene_from_dict(data)
