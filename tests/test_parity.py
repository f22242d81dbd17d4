"""CUDA against CPU on the paper's scenes (SPEC §2: the CPU is the reference).

The two backends sort identically (stable counting sort vs CUB's stable radix sort); they
differ by float rounding only: the GPU contracts multiply-adds into FMAs, and where h <= 1.6 dp
the GPU searches cells of 2h/3 (reach 3), the CPU cells of h (reach 2; simulation.grid_reach),
so the neighbour sums run in another order. The divergence is measured over N steps and, when
VESPH_PARITY_OUT is set, written there as JSON for docs/PERFORMANCE.md.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import vesph

pytestmark = pytest.mark.gpu

CASES = {
    "sphere": {"simulation.dp": 0.02},
    "sphere_stick": {"simulation.dp": 0.02},
    "cube": {"simulation.dp": 0.02},
    "pyramid": {"simulation.dp": 0.1},
    # The dam break's water with the Euler step and the symplectic density update.
    "dam_break": {"simulation.dp": 0.01, "simulation.integrator": "euler",
                  "simulation.density_update": "symplectic"},
    # Connection control (issue 7): breaking, merging, plasticity, two materials.
    "gel_tear": {"simulation.dp": 0.015},  # at 0.02 both halves leave the box by step 1000
    "gel_merge": {"simulation.dp": 0.02},
    "plastic_sphere": {"simulation.dp": 0.03},
    "two_gels": {"simulation.dp": 0.02},
    # The Verlet integrator (one sweep per step): the dam break as shipped.
    "dam_break_verlet": {"simulation.dp": 0.01, "simulation.integrator": "verlet",
                         "simulation.density_update": "seed"},
    # Boundary particles inside the domain (an obstacle), stick on; a fluid shape from a mesh.
    "slime_ball": {"simulation.dp": 0.02},
    "gel_torus": {"simulation.dp": 0.02},
    # A physical viscosity (fluid.viscosity), walls and an obstacle as no-slip surfaces.
    "honey": {"simulation.dp": 0.02},
    # Moving obstacles: the paddle oscillates (the boundary sorted again every step), and a
    # turning paddle in slime that sticks to it (stick's predicted wall positions).
    "wave_tank": {"simulation.dp": 0.02},
    "slime_stirred": {"simulation.dp": 0.02, "domain.obstacles.0.motion": {
        "angular_velocity": [0.0, 0.0, 6.0], "velocity": [0.0, 0.0, -0.5], "stop": 0.1}},
    # A keyframed path (smooth curves, a quarter turn) through slime with stick.
    "spoon": {"simulation.dp": 0.02},
    # Adami's walls (simulation.boundary = "adami"): with a viscosity (their no-slip
    # velocity) and delta-SPH; on an oscillating paddle (its acceleration in the walls'
    # pressure); with the Verlet step.
    "viscous_spread": {"simulation.dp": 0.02},
    # (its paddle 2h thick: at dp = 0.02 the scene's 0.04 m paddle is 2 dp, which Adami's
    # walls let water through, a chaotic flow behind it: simulation.thin_obstacle_warning)
    "wave_tank_adami": {"simulation.dp": 0.02, "simulation.boundary": "adami",
                        "domain.obstacles.0.min": [0.01, -0.05, -0.05]},
    "dam_break_adami": {"simulation.dp": 0.01, "simulation.boundary": "adami"},
    # Floating bodies: a ball dropped in, a board on the water, a stone that sinks (Adami's
    # walls; the bodies' loads summed on the device).
    "floating": {"simulation.dp": 0.02},
    # The same bodies under a gel that sticks to them (the stuck fluid's pull, stage 3c).
    "floating_stick": {"simulation.dp": 0.02, "simulation.integrator": "euler",
                       "simulation.density_update": "symplectic", "domain.stick": True,
                       "fluid.correction": 0.3},
    # A floating ball caught and held up by a gel stuck to the wall (stage 3c's pull).
    "sticky_wall": {"simulation.dp": 0.02},
    # The same bodies with Coulomb friction in their contacts (the stone lands on the floor).
    "floating_friction": {"simulation.dp": 0.02, **{
        f"domain.obstacles.{k}.floating.friction": 0.5 for k in range(3)}},
}
# Cases that are a scene with other settings.
SCENE_OF = {"dam_break_verlet": "dam_break", "slime_stirred": "slime_ball",
            "wave_tank_adami": "wave_tank", "dam_break_adami": "dam_break",
            "floating_stick": "floating", "floating_friction": "floating"}
CHECKPOINTS = [1, 10, 100, 400, 1000]
# The simulated time after n steps (the adaptive step) must agree to this, relatively (1e-5
# unless named). The floating ball's splash is chaotic in the step: a 1e-6 m/s nudge of the
# ball moves the CPU's own time at step 1000 by 2.8e-4 (and by 5e-8 at step 400); the Verlet
# dam break's splash, a 1e-6 m/s nudge of the column by 1.1e-5 (the GPU's difference: 1.2e-5
# on an H100 at 098d383).
TIME_RTOL = {"floating": 1e-3, "floating_stick": 1e-3, "floating_friction": 1e-3,
             "dam_break_verlet": 5e-5}


@pytest.fixture(scope="module")
def parity_log():
    log = {}
    yield log
    out = os.environ.get("VESPH_PARITY_OUT")
    if out:
        with open(out, "w") as f:
            json.dump(log, f, indent=2)


@pytest.mark.parametrize("name", list(CASES))
def test_cuda_matches_cpu(name, scenes_dir, parity_log):
    scene = vesph.load_scene(scenes_dir / f"{SCENE_OF.get(name, name)}.toml",
                             overrides=CASES[name])
    cpu = vesph.Simulation(scene, backend="cpu")
    gpu = vesph.Simulation(scene, backend="cuda")
    assert gpu.backend == "cuda"
    dp = cpu.initial.dp
    rows = []
    done = 0
    for n in CHECKPOINTS:
        cpu.step(n - done)
        gpu.step(n - done)
        done = n
        assert cpu.time == pytest.approx(gpu.time, rel=TIME_RTOL.get(name, 1e-5))
        xc, xg = cpu.positions(), gpu.positions()
        vc, vg = cpu.velocities(), gpu.velocities()
        assert xc.shape == xg.shape
        assert len(xc) > 0, f"{name}: every particle left the domain by step {n}"
        dx = float(np.abs(xc - xg).max() / dp)
        vscale = max(float(np.abs(vc).max()), 1e-6)
        dv = float(np.abs(vc - vg).max() / vscale)
        rows.append({"step": n, "time": cpu.time, "max_dx_over_dp": dx, "max_dv_rel": dv,
                     "fluid_cpu": cpu.fluid_count, "fluid_gpu": gpu.fluid_count,
                     "conn_cpu": cpu.connection_stats(), "conn_gpu": gpu.connection_stats()})
        fc, fg = cpu.floating_bodies(), gpu.floating_bodies()
        if fc:  # the floating bodies' centres
            rows[-1]["floating_dx_over_dp"] = max(
                float(np.abs(np.subtract(a["center"], b["center"])).max()) / dp
                for a, b in zip(fc, fg))
        if n == 1:
            # One step: float rounding only.
            assert dx < 1e-4, rows[-1]
            assert dv < 1e-3, rows[-1]
        if fc:
            assert rows[-1]["floating_dx_over_dp"] < (1e-4 if n == 1 else 0.05), rows[-1]
    parity_log[name] = rows
    # Counts of connections and stuck particles match.
    cc, cg = cpu.connection_stats(), gpu.connection_stats()
    assert cc["fluid_connections"] == cg["fluid_connections"]
    assert abs(cc["stuck_particles"] - cg["stuck_particles"]) <= max(2, 0.02 * cc["stuck_particles"])
    # Over 1000 steps the chaotic divergence stays well below a particle spacing on average.
    xc, xg = cpu.positions(), gpu.positions()
    assert float(np.median(np.linalg.norm(xc - xg, axis=1)) / dp) < 0.1


def test_cuda_reports_device():
    scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"),
                             overrides={"simulation.dp": 0.04})
    sim = vesph.Simulation(scene, backend="auto")
    assert sim.backend == "cuda"
    assert sim.device


def test_cuda_verlet_resumes_bitwise(scenes_dir):
    # The Verlet state (the previous step's v, rho) leaves and re-enters the GPU whole.
    scene = vesph.load_scene(scenes_dir / "dam_break.toml",
                             overrides=CASES["dam_break_verlet"])
    straight = vesph.Simulation(scene, backend="cuda")
    straight.step(95)
    first = vesph.Simulation(scene, backend="cuda")
    first.step(50)
    resumed = vesph.Simulation(scene, backend="cuda")
    resumed.load_state(first.save_state())
    resumed.step(45)
    np.testing.assert_array_equal(straight.positions(), resumed.positions())
    np.testing.assert_array_equal(straight.densities(), resumed.densities())
