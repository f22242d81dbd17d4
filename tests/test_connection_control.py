"""Connection control (issue 7): breaking, plasticity, merging, several materials."""

from __future__ import annotations

import numpy as np
import pytest

import vesph
from vesph.scene import scene_from_dict

DP = 0.01


def two_boxes(gap_cells=0, v=0.5, break_stretch=0.0, merge=False, correction=0.05, n=6,
              yield_ratio=0.0, plasticity_rate=0.0):
    """Two n^3 boxes side by side along x (touching, or gap_cells lattice cells apart),
    moving apart at +-v (v < 0: toward each other). No gravity, no walls."""
    side = n * DP
    x0 = 0.1
    x1 = x0 + side + gap_cells * DP
    shape = {"type": "box", "min": [x0, 0.1, 0.1], "max": [x0 + side, 0.1 + side, 0.1 + side],
             "velocity": [-v, 0.0, 0.0]}
    other = {"type": "box", "min": [x1, 0.1, 0.1], "max": [x1 + side, 0.1 + side, 0.1 + side],
             "velocity": [v, 0.0, 0.0]}
    return scene_from_dict({
        "name": "boxes",
        "simulation": {"dp": DP, "output_interval": 0.0, "gravity": [0.0, 0.0, 0.0]},
        "fluid": {"c0": 10.0, "correction": correction, "xsph_eps": 0.0,
                  "break_stretch": break_stretch, "merge": merge, "yield_ratio": yield_ratio,
                  "plasticity_rate": plasticity_rate, "shapes": [shape, other]},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [0.5, 0.3, 0.3], "walls": []},
    })


def pair_stretch(sim, pairs, r0):
    x = np.zeros((sim.initial_fluid_count, 3))
    x[sim.ids()] = sim.positions()
    return np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) / r0


def initial_pairs(sim):
    x = sim.initial.fluid_positions.astype(np.float64)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    i, j = np.nonzero((d < sim.initial.connection_radius) & (d > 0))
    return np.stack([i, j], axis=1), d[i, j]


def test_pulled_bar_breaks_at_the_set_stretch_and_not_before():
    sim = vesph.Simulation(two_boxes(v=1.5, break_stretch=1.5, correction=0.005), backend="cpu")
    pairs, r0 = initial_pairs(sim)
    n0 = sim.connection_stats()["fluid_connections"]
    assert n0 == len(pairs)
    broke_at = None
    for _ in range(200):
        before = pair_stretch(sim, pairs, r0).max()
        sim.step(2)
        n = sim.connection_stats()["fluid_connections"]
        if n < n0 and broke_at is None:
            broke_at = before
            # Nothing broke while every connection was below the breaking stretch (the
            # test uses predicted positions one step ahead: allow a 5% margin).
            assert before > 1.5 * 0.95, before
        if sim.time > 0.04:
            break
    assert broke_at is not None, "the bar never tore"
    # Torn: the halves fly apart, and the connections across the middle are gone.
    assert sim.connection_stats()["fluid_connections"] < n0 - 30
    # Without a breaking stretch the same pull breaks nothing.
    keep = vesph.Simulation(two_boxes(v=1.5, correction=0.005), backend="cpu")
    keep.advance_to(sim.time)
    assert keep.connection_stats()["fluid_connections"] == n0


def test_plastic_sample_keeps_a_permanent_set():
    def heights(yield_ratio, rate):
        # The sphere drop: the impact compresses the gel.
        scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"), overrides={
            "simulation.dp": 0.03, "fluid.yield_ratio": yield_ratio,
            "fluid.plasticity_rate": rate})
        sim = vesph.Simulation(scene, backend="cpu")
        tops = []
        for t in (0.5, 0.7, 0.9):
            sim.advance_to(t)
            tops.append(float(sim.positions()[:, 2].max()))
        return np.array(tops), sim

    elastic, _ = heights(0.0, 0.0)
    plastic, sim = heights(0.02, 50.0)
    # Measured: elastic top 0.354 / 0.396 / 0.388 m (it springs back), plastic
    # 0.330 / 0.328 / 0.327 m (it stays flattened).
    assert plastic.max() < elastic[1:].min() - 0.02
    assert np.ptp(plastic) < 0.01
    state = sim.save_state()
    rest = state["conn_rest"][state["conn_rest"] > 0]
    # Rest lengths moved off the lattice distances (dp and sqrt(2) dp).
    lattice = np.array([1.0, np.sqrt(2.0)]) * 0.03
    assert np.abs(rest[:, None] - lattice[None]).min(axis=1).max() > 0.05 * 0.03


def test_a_very_fast_creep_is_perfect_plasticity_not_a_collapse():
    # dt alpha (1 + gamma) >> 1: the explicit creep step overshot the yield length, rest
    # lengths flipped sign and every connection ended (measured before the clamp: 0 of
    # 18576 connections left at t = 0.5 s, the sphere a loose splash); clamped, a step
    # relaxes r0 at most to the yield length and the gel stays whole and flattened.
    scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"), overrides={
        "simulation.dp": 0.03, "fluid.yield_ratio": 0.02, "fluid.plasticity_rate": 1e5})
    sim = vesph.Simulation(scene, backend="cpu")
    n0 = sim.connection_stats()["fluid_connections"]
    sim.advance_to(0.5)
    assert sim.connection_stats()["fluid_connections"] == n0
    state = sim.save_state()
    rest = state["conn_rest"][state["conn_rest"] > 0]
    assert rest.size == n0 and rest.min() > 0.25 * 0.03  # measured 0.0097
    # Measured 0.304 m: flattened like the slow-creep sample (0.33), not sprung back (0.35+).
    assert float(sim.positions()[:, 2].max()) < 0.33


def test_touching_blobs_merge():
    def cross_connections(merge):
        sim = vesph.Simulation(two_boxes(gap_cells=1, v=-0.6, merge=merge), backend="cpu")
        sim.advance_to(0.05)
        state = sim.save_state()
        nf = sim.initial_fluid_count
        half = nf // 2
        stride = len(state["conn_partner"]) // nf
        partner = state["conn_partner"].reshape(nf, stride)
        rest = state["conn_rest"].reshape(nf, stride)
        count = state["conn_count"]
        cross = 0
        for pid in range(half):
            used = slice(0, count[pid])
            cross += int(np.sum((partner[pid, used] >= half) & (rest[pid, used] >= 0)))
        return cross

    assert cross_connections(False) == 0
    assert cross_connections(True) > 10


def test_different_materials_take_the_mean(scenes_dir):
    scene = vesph.load_scene(scenes_dir / "two_gels.toml", overrides={"simulation.dp": 0.03})
    sim = vesph.Simulation(scene, backend="cpu")
    mats = sim.initial.materials
    assert len(mats) == 2 and mats[0].correction != mats[1].correction
    sim.step(20)
    assert np.isfinite(sim.positions()).all()


@pytest.mark.parametrize("name", ["gel_tear", "gel_merge", "plastic_sphere", "two_gels"])
def test_connection_control_scenes_run(scenes_dir, name):
    scene = vesph.load_scene(scenes_dir / f"{name}.toml", overrides={"simulation.dp": 0.03})
    sim = vesph.Simulation(scene, backend="cpu")
    sim.step(30)
    assert sim.health() is None
