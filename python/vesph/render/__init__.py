"""Screen-space fluid renderer (van der Laan, Green and Sainz 2009), headless through EGL.

    from vesph.render import render_run, render_particles
    render_run("runs/sphere")                  # PNGs + MP4 in runs/sphere/render
    image = render_particles(positions, dp=0.01)  # (H, W, 3) uint8

Needs the ``render`` extra (moderngl, pillow, imageio, imageio-ffmpeg) and an EGL
driver: Mesa (llvmpipe) on CPU machines, the NVIDIA driver on GPUs.
"""

from vesph.render.camera import Camera, auto_camera
from vesph.render.cli import add_render_arguments, run_render_cli
from vesph.render.context import create_context
from vesph.render.renderer import Renderer, RenderResult
from vesph.render.run import render_particles, render_run
from vesph.render.settings import RenderSettings

__all__ = [
    "Camera",
    "RenderResult",
    "RenderSettings",
    "Renderer",
    "add_render_arguments",
    "auto_camera",
    "create_context",
    "render_particles",
    "render_run",
    "run_render_cli",
]
