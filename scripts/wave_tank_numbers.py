"""The README's wave-tank numbers: scenes/wave_tank.toml run to END (default 1.8 s) on one
backend, with the paddle's particles against the closed form x = 0.05 + 0.03 sin(2 pi t)
m, the surface at mid-tank and the run-up on the far wall. The surface height in a slice
is the 99.5th percentile of its fluid particles' z (a robust top: a few splashed
particles do not count), sampled every 0.2 s from 0.2 s on.

    python scripts/wave_tank_numbers.py [BACKEND=cpu] [END=1.8] [DP=0.01]

Prints one JSON record (and the lines the README quotes).
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings

import numpy as np

import vesph
from vesph.scene import builtin_scene_path


def top(x: np.ndarray, lo: float, hi: float) -> float:
    """The 99.5th percentile of the fluid's height in the slice lo <= x < hi (m)."""
    z = x[(x[:, 0] >= lo) & (x[:, 0] < hi), 2]
    return float(np.percentile(z, 99.5)) if len(z) else float("nan")


def main() -> None:
    backend = sys.argv[1] if len(sys.argv) > 1 else "cpu"
    end = float(sys.argv[2]) if len(sys.argv) > 2 else 1.8
    dp = float(sys.argv[3]) if len(sys.argv) > 3 else 0.01
    scene = vesph.load_scene(builtin_scene_path("wave_tank"), overrides={
        "simulation.dp": dp, "simulation.end_time": end})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = vesph.Simulation(scene, backend=backend)
    paddle = sim.boundary_bodies() == 1
    rows = []
    t0, steps0 = time.perf_counter(), sim.step_count
    for k in range(1, int(round(end / 0.2)) + 1):
        sim.advance_to(0.2 * k)
        x = sim.positions().astype(np.float64)
        px = float(sim.boundary_positions()[paddle][:, 0].astype(np.float64).mean())
        rows.append({"t": sim.time, "paddle_x": px,
                     "paddle_closed_form": 0.05 + 0.03 * math.sin(2 * math.pi * sim.time),
                     "mid": top(x, 0.45, 0.55), "far": top(x, 0.9, 1.0)})
    wall = time.perf_counter() - t0
    steps = sim.step_count - steps0
    far = max(rows, key=lambda r: r["far"])
    out = {"backend": backend, "device": sim.device, "dp": dp, "fluid": sim.fluid_count,
           "steps": steps, "ms_per_step": 1e3 * wall / steps,
           "mid_min": min(r["mid"] for r in rows), "mid_max": max(r["mid"] for r in rows),
           "far_max": far["far"], "far_max_t": far["t"], "frames": rows}
    print(json.dumps(out, indent=1))
    print(f"dp = {dp} ({sim.fluid_count:,} fluid particles; {sim.device}, "
          f"{out['ms_per_step']:.0f} ms a step); the surface at mid-tank between "
          f"{out['mid_min']:.3f} and {out['mid_max']:.3f} m, running up to "
          f"{far['far']:.3f} m on the far wall at {far['t']:.1f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
