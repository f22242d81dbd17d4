"""A few steps of the 1M-particle sphere on CUDA, for ncu (scripts/device_run.sh ncu)."""

import vesph
from vesph.bench import sphere_dp

scene = vesph.load_scene(vesph.scene.builtin_scene_path("sphere"),
                         overrides={"simulation.dp": sphere_dp(1_000_000)})
sim = vesph.Simulation(scene, backend="cuda")
sim.step(8)
