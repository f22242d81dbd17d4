"""What a moving obstacle costs a step: the column of scenes/dam_break_gate.toml held by its
gate as a fixed obstacle, as a body that does not move (the boundary sorted again every
step, near flags rebuilt: the same physics), and rising at 1.5 m/s, at a/dp = A_OVER_DP,
on one backend; ms/step (the core's timed steps: CUDA events on the GPU), median of REPS
interleaved runs of STEPS.

usage: python scripts/bench_bodies.py [A_OVER_DP=80] [BACKEND=cuda] [STEPS=200] [REPS=3]
"""

from __future__ import annotations

import json
import sys

from vesph.bench import interleaved
from vesph.validate import common
from vesph.simulation import Simulation


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 80
    backend = sys.argv[2] if len(sys.argv) > 2 else "cuda"
    steps = int(sys.argv[3]) if len(sys.argv) > 3 else 200
    reps = int(sys.argv[4]) if len(sys.argv) > 4 else 3
    dp = 0.1 / n
    gate = {"simulation.dp": dp, "domain.obstacles.0.max": [0.1 + 3 * dp, 0.15, 0.3]}
    fixed = common.scene("dam_break_gate", gate)
    fixed.domain.obstacles[0] = fixed.domain.obstacles[0].model_copy(update={"motion": None})
    sims = {
        # The gate as a fixed obstacle, and the same gate as a body that does not move (the
        # moving path: the same physics, the boundary sorted again every step): the cost.
        "fixed": Simulation(fixed, backend=backend),
        "still": Simulation(common.scene("dam_break_gate", {
            **gate, "domain.obstacles.0.motion.velocity": [0.0, 0.0, 0.0]}), backend=backend),
        "rising": Simulation(common.scene("dam_break_gate", gate), backend=backend),
    }
    times = interleaved(sims, steps, reps)
    out = {"a_over_dp": n, "backend": backend, "device": sims["rising"].device,
           "fluid": times["fluid"], "boundary": times["boundary"],
           "moving": int((sims["rising"].boundary_bodies() > 0).sum()),
           "ms_per_step": times["ms_per_step"], "runs_ms": times["runs_ms"]}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
