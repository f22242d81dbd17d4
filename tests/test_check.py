"""`vesph check SCENE`: the facts of a run without running it, against the state a run
builds and the step it takes."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from vesph.check import summary
from vesph.initial import build_initial_state
from vesph.scene import load_scene
from vesph.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def vesph(*args):
    return subprocess.run([sys.executable, "-m", "vesph.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_the_facts_are_the_runs():
    """Counts from the initial state a run builds (walls and obstacles apart), the adaptive
    step's bound at or above the first step a run takes, steps and frames to the end."""
    scene = load_scene(SCENES / "slime_ball.toml", overrides={"simulation.dp": 0.02})
    facts = summary(scene, backend="cpu")
    state = build_initial_state(scene)
    bare = build_initial_state(scene.with_overrides({"domain.obstacles": []}))
    assert facts["fits"] and facts["exact_counts"]
    assert facts["fluid_particles"] == state.fluid_count
    assert facts["boundary_particles"] == state.boundary_count
    assert facts["wall_particles"] == bare.boundary_count
    assert facts["obstacle_particles"] == state.boundary_count - bare.boundary_count > 0
    assert facts["c0"] == pytest.approx(state.c0)
    sim = Simulation(scene, backend="cpu")
    assert sim.dt <= facts["dt"] * (1 + 1e-6)
    assert facts["steps"] * facts["dt"] >= scene.simulation.end_time
    assert facts["frames"] == 76  # 0, 0.02, ..., 1.5 s
    assert facts["connection_slots"] == sim.connection_stats()["connections_per_particle"]


def test_the_command(tmp_path):
    done = vesph("check", "slime_ball", "--set", "simulation.dp=0.02", "--backend", "cpu")
    assert done.returncode == 0, done.stderr
    assert "in 1 obstacle" in done.stdout and "76 frames" in done.stdout
    as_json = vesph("check", "slime_ball", "--set", "simulation.dp=0.02", "--backend", "cpu",
                    "--end-time", "0.5", "--json")
    facts = json.loads(as_json.stdout)
    assert facts["end_time"] == 0.5 and facts["frames"] == 26 and facts["backend"] == "cpu"


def test_a_moving_obstacles_speed_beside_c0():
    """The wave tank's paddle, A 2 pi f = 0.03 x 2 pi = 0.188 m/s, against its c0; none on
    a scene without moving obstacles."""
    facts = summary(load_scene(SCENES / "wave_tank.toml",
                               overrides={"simulation.dp": 0.02}), backend="cpu")
    assert facts["fastest_obstacle"] == pytest.approx(0.03 * 2 * 3.141592653589793, rel=1e-6)
    done = vesph("check", "wave_tank", "--set", "simulation.dp=0.02", "--backend", "cpu")
    assert "moving obstacles up to 0.188 m/s" in done.stdout, done.stdout
    assert summary(load_scene(SCENES / "sphere.toml"), backend="cpu")["fastest_obstacle"] is None


def test_a_run_that_does_not_fit_is_summed_up_then_refused():
    done = vesph("check", "sphere", "--set", "simulation.dp=0.0002", "--backend", "cpu")
    assert done.returncode == 2
    assert "about 4,188,790,205 fluid" in done.stdout
    assert done.stderr.count("\n") == 1 and "GiB of memory" in done.stderr


def test_bad_scenes_and_warnings_as_a_run_says_them(tmp_path):
    done = vesph("check", "sphere", "--set", "fluid.correction=2")
    assert done.returncode == 2 and done.stderr.startswith("vesph: error:")
    assert done.stderr.count("\n") == 1 and "fluid.correction" in done.stderr
    fast = vesph("check", "sphere", "--set", "simulation.dt=0.01", "--backend", "cpu")
    assert fast.returncode == 0
    assert "vesph: warning: simulation.dt = 0.01 s is" in fast.stderr
    assert "fixed dt = 0.01 s: 200 steps" in fast.stdout


def test_the_cores_limits_and_the_end_frame():
    """What the core refuses once the state is built (too many connection slots, too many
    grid cells) check refuses too, in its words; an end time off the output times has the
    end frame a run writes."""
    slots = vesph("check", "sphere", "--set", "simulation.h_factor=3", "--set",
                  "fluid.connection_radius=0.1", "--set", "simulation.dp=0.02")
    assert slots.returncode == 2 and "connections per particle (at most 255)" in slots.stderr
    cells = vesph("check", "sphere", "--set", "domain.max=[100,100,100]", "--set",
                  "domain.walls=[]", "--backend", "cpu")
    assert cells.returncode == 2 and "cells (at most 2000000000)" in cells.stderr
    scene = load_scene(SCENES / "slime_ball.toml", overrides={"simulation.dp": 0.02})
    assert summary(scene, backend="cpu", end_time=0.05)["frames"] == 4  # 0, .02, .04, .05
