"""CPU against CUDA step by step on one parity case (tests/test_parity.py's CASES): the
time, max |dx| / dp and max |dv| / max |v| at growing step counts, to tell a divergence
that grows smoothly from rounding (a chaotic flow) from one that jumps (a bug).
Usage: python scripts/parity_trace.py CASE [CASE ...]"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import vesph

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_parity import CASES, SCENE_OF  # noqa: E402

SCENES = Path(__file__).resolve().parents[1] / "scenes"
for name in sys.argv[1:]:
    scene = vesph.load_scene(SCENES / f"{SCENE_OF.get(name, name)}.toml", overrides=CASES[name])
    cpu, gpu = vesph.Simulation(scene, backend="cpu"), vesph.Simulation(scene, backend="cuda")
    dp, done = cpu.initial.dp, 0
    for n in (1, 2, 5, 10, 20, 50, 100, 200, 300, 400, 500, 600, 700, 800, 900, 1000):
        cpu.step(n - done)
        gpu.step(n - done)
        done = n
        xc, xg = cpu.positions(), gpu.positions()
        vc, vg = cpu.velocities(), gpu.velocities()
        dx = float(np.abs(xc - xg).max() / dp) if xc.shape == xg.shape else float("nan")
        dv = (float(np.abs(vc - vg).max() / max(float(np.abs(vc).max()), 1e-6))
              if vc.shape == vg.shape else float("nan"))
        print(f"{name} step {n}: t cpu {cpu.time:.7f} gpu {gpu.time:.7f} "
              f"(rel {abs(cpu.time - gpu.time) / cpu.time:.1e}), max dx/dp {dx:.2e}, "
              f"max dv rel {dv:.2e}, fluid {cpu.fluid_count}/{gpu.fluid_count}", flush=True)
