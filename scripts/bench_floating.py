"""What floating obstacles cost a step: scenes/floating.toml (a ball, a board and a stone
floating in a tank) at DP with its three bodies fixed in place, as moving bodies that do
not move (the boundary sorted again every step), and floating (stage 1c: the loads on their
particles, summed, and the bodies advanced), on one backend; and the same scene under a gel
that sticks (correction 0.3, the Euler step; parity case floating_stick) with the bodies held
still and floating (stage 3c too: the stuck fluid's pull counted, summed and given to the
bodies). ms/step (the core's timed steps: CUDA events on the GPU), median of REPS
interleaved runs of STEPS.

usage: python scripts/bench_floating.py [DP=0.005] [BACKEND=cuda] [STEPS=200] [REPS=3]
"""

from __future__ import annotations

import json
import sys
import warnings

import vesph
from vesph.bench import interleaved
from vesph.scene import builtin_scene_path


def main() -> None:
    dp = float(sys.argv[1]) if len(sys.argv) > 1 else 0.005
    backend = sys.argv[2] if len(sys.argv) > 2 else "cuda"
    steps = int(sys.argv[3]) if len(sys.argv) > 3 else 200
    reps = int(sys.argv[4]) if len(sys.argv) > 4 else 3
    scene = vesph.load_scene(builtin_scene_path("floating"), overrides={"simulation.dp": dp})
    sticky = vesph.load_scene(builtin_scene_path("floating"), overrides={
        "simulation.dp": dp, "simulation.integrator": "euler",
        "simulation.density_update": "symplectic", "domain.stick": True,
        "fluid.correction": 0.3})
    obstacles = scene.domain.obstacles

    def variant(base=scene, **update):
        s = base.model_copy(deep=True)
        s.domain.obstacles = [o.model_copy(update=update) for o in obstacles]
        return s

    still = {"velocity": (0.0, 0.0, 0.0)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sims = {"fixed": vesph.Simulation(variant(floating=None), backend=backend),
                "still": vesph.Simulation(variant(floating=None, motion=vesph.scene.Motion(
                    **still)), backend=backend),
                "floating": vesph.Simulation(scene, backend=backend),
                "still_stick": vesph.Simulation(variant(
                    sticky, floating=None, motion=vesph.scene.Motion(**still)), backend=backend),
                "floating_stick": vesph.Simulation(sticky, backend=backend)}
    times = interleaved(sims, steps, reps)
    out = {"dp": dp, "backend": backend, "device": sims["floating"].device,
           "fluid": times["fluid"], "boundary": times["boundary"],
           "floating_particles": int((sims["floating"].boundary_bodies() > 0).sum()),
           "ms_per_step": times["ms_per_step"], "runs_ms": times["runs_ms"],
           "bodies": sims["floating"].floating_bodies(),
           "bodies_stick": sims["floating_stick"].floating_bodies()}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
