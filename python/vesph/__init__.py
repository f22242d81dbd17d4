"""vesph: viscoelastic SPH fluids (gels, gelatin, slime) on CUDA GPUs and CPU cores.

import vesph
scene = vesph.load_scene("scenes/sphere.toml", overrides={"fluid.correction": 0.001})
sim = vesph.Simulation(scene, backend="auto")
sim.advance_to(0.5)
x = sim.positions()          # (N, 3) float32, by particle id
"""

from vesph.errors import BackendError, FrameError, SceneError, VesphError
from vesph.scene import Scene, load_scene
from vesph.simulation import Simulation, available_backends

__version__ = "0.1.0"

__all__ = [
    "BackendError",
    "FrameError",
    "Scene",
    "SceneError",
    "Simulation",
    "VesphError",
    "__version__",
    "available_backends",
    "load_scene",
]
