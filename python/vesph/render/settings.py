"""Every tunable of the screen-space fluid renderer, in one place."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from vesph.errors import VesphError

Vec3 = tuple[float, float, float]

SMOOTHING_METHODS = ("bilateral", "curvature_flow", "none")


@dataclass
class RenderSettings:
    """Tunables of the passes (depth, thickness, smoothing, composite) and the camera.

    Lengths are world units (metres) unless the name says pixels; colours are linear RGB
    in [0, 1] written straight to the 8-bit image.
    """

    # --- output
    width: int = 1280  # image width, pixels
    height: int = 720  # image height, pixels
    supersample: int = 1  # render k times larger and box-filter down (antialiasing; k^2 cost)

    # --- camera (None: auto-framed from the domain box and the fluid's bounding box)
    camera_pos: Vec3 | None = None
    camera_target: Vec3 | None = None
    fov: float = 40.0  # vertical field of view, degrees
    camera_azimuth: float = -35.0  # auto camera: degrees about z, 0 = looking along +y
    camera_elevation: float = 28.0  # auto camera: degrees above the horizontal
    frame_fill: float = 0.92  # auto camera: the box fills this fraction of the view

    # --- particles
    particle_radius: float | None = None  # sphere radius; None: radius_factor * dp
    radius_factor: float = 0.75  # sphere radius in units of the particle spacing dp

    # --- depth smoothing (the surface from the spheres' depth buffer)
    smoothing: str = "bilateral"  # "bilateral" | "curvature_flow" | "none"
    smoothing_iterations: int = 3  # bilateral: horizontal + vertical passes, repeated
    filter_radius: float = 6.0  # bilateral spatial radius, in particle radii
    depth_sigma: float = 4.0  # bilateral range sigma, in particle radii (keeps edges)
    max_filter_px: int = 32  # cap on the bilateral radius in pixels (cost per pixel)
    curvature_iterations: int = 50  # curvature flow: explicit steps
    curvature_dt: float = 0.4  # curvature flow: step in pixel footprints (stable < 0.5)
    curvature_max_jump: float = 6.0  # curvature flow: depth step treated as an edge, radii

    # --- thickness
    thickness_downsample: int = 1  # thickness pass at 1/k resolution (it is blurry anyway)
    # Thickness spheres' radius, in particle radii. Larger than the depth spheres, so a ray
    # that threads between lattice columns still crosses the fluid's volume (with spheres
    # of the depth radius the thickness varied 10x between neighbouring pixels: stripes).
    thickness_radius_scale: float = 2.0

    # --- shading, seed Eq. 11: colour = (1 - F) a + F b + k_s (n.h)^alpha
    fluid_color: Vec3 = (0.22, 0.62, 0.82)  # colour of thick fluid (light it scatters)
    absorption: Vec3 = (10.0, 3.5, 1.8)  # Beer-Lambert coefficients per metre, (r, g, b)
    fresnel_f0: float = 0.03  # Schlick reflectance at normal incidence (water 0.02)
    refraction: float = 0.025  # shift of the background seen through fluid, view fraction
    refraction_depth: float = 0.05  # thickness at which that shift is full, metres
    specular: float = 0.55  # k_s
    shininess: float = 90.0  # alpha, the highlight's exponent
    light_dir: Vec3 = (-0.45, -0.55, 0.70)  # direction towards the light (world, z up)
    ambient: float = 0.45  # light that reaches faces turned from the light

    # --- background and boundary box
    sky_top: Vec3 = (0.36, 0.52, 0.78)
    sky_horizon: Vec3 = (0.86, 0.89, 0.93)
    ground: Vec3 = (0.42, 0.40, 0.38)  # what reflections see below the horizon
    floor_a: Vec3 = (0.74, 0.72, 0.69)  # floor checker colours
    floor_b: Vec3 = (0.55, 0.53, 0.51)
    wall_color: Vec3 = (0.80, 0.80, 0.82)
    checker_size: float | None = None  # world units; None: about a tenth of the box

    # --- obstacles (the boundary particles inside the domain box), an opaque solid
    obstacle_color: Vec3 = (0.80, 0.52, 0.34)
    # Sphere radius of an obstacle's particles, in units of dp; their depth is smoothed as
    # the fluid's is, so the body reads as one solid. Its shell is a few lattice layers
    # with no particles inside, and spheres under sqrt(2)/2 dp leave gaps between the
    # lattice's columns: a face seen along a lattice axis was drawn with holes through to
    # the far side of the shell (20 of 3100 pixels of a ball at 0.6 dp, 230 at 0.5 dp).
    obstacle_radius_factor: float = 0.75
    obstacle_specular: float = 0.2  # k_s of the obstacle's highlight
    obstacle_shininess: float = 40.0

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise VesphError(f"image size must be positive, got {self.width}x{self.height}")
        if not self.thickness_radius_scale > 0.0:
            raise VesphError(
                f"thickness_radius_scale must be positive, got {self.thickness_radius_scale}")
        if self.supersample < 1:
            raise VesphError(f"supersample must be >= 1, got {self.supersample}")
        if self.thickness_downsample < 1:
            raise VesphError(
                f"thickness_downsample must be >= 1, got {self.thickness_downsample}")
        for name in ("camera_pos", "camera_target"):
            v = getattr(self, name)
            if v is not None and not (len(v) == 3 and all(math.isfinite(c) for c in v)):
                raise VesphError(f"{name} must be three finite numbers, got {format_triple(v)}")
        for name in ("fluid_color", "sky_top", "sky_horizon", "ground", "floor_a", "floor_b",
                     "wall_color", "obstacle_color"):
            rgb = getattr(self, name)
            if not (len(rgb) == 3 and all(0.0 <= c <= 1.0 for c in rgb)):  # NaN fails too
                raise VesphError(
                    f"{name} must be three numbers in 0..1, got {format_triple(rgb)}")
        if not (len(self.absorption) == 3 and all(0.0 <= c < math.inf for c in self.absorption)):
            raise VesphError(f"absorption must be three numbers >= 0 per metre, got "
                             f"{format_triple(self.absorption)}")
        if not 0.0 < self.obstacle_radius_factor < math.inf:
            raise VesphError(f"obstacle_radius_factor must be positive, got "
                             f"{self.obstacle_radius_factor}")
        if self.particle_radius is not None and not 0.0 < self.particle_radius < math.inf:
            raise VesphError(f"particle radius must be positive, got {self.particle_radius}")
        if self.smoothing not in SMOOTHING_METHODS:
            raise VesphError(
                f"smoothing must be one of {SMOOTHING_METHODS}, got {self.smoothing!r}"
            )
        if not 1.0 <= self.fov <= 170.0:
            raise VesphError(f"fov must be in [1, 170] degrees, got {self.fov}")

    def updated(self, **changes: Any) -> RenderSettings:
        """A copy with the given fields changed (None values are ignored)."""
        names = {f.name for f in fields(self)}
        unknown = set(changes) - names
        if unknown:
            raise TypeError(f"unknown render settings: {sorted(unknown)}")
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


def format_triple(v) -> str:
    """(x, y, z) as the command line writes it: "x,y,z"."""
    return ",".join(f"{x:g}" for x in v)
