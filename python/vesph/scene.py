"""Scene files: TOML in, a validated :class:`Scene` out (SPEC §3).

A scene is TOML with the tables ``[simulation]``, ``[fluid]`` (with one or more
``[[fluid.shapes]]``), ``[domain]`` and ``[output]``. Every key has a default except
the shapes. Unknown keys, wrong types and out-of-range values raise
:class:`~vesph.errors.SceneError` with one line naming the file, the dotted key, the
bad value and what was expected. Units are SI (m, s, kg); z is up.

Overrides (``--set KEY=VALUE`` on the command line, ``overrides=`` in Python) use
dotted keys such as ``fluid.correction`` or ``fluid.shapes.0.velocity`` and are
applied to the raw TOML data before validation.
"""

import copy
import difflib
import math
import numbers
import os
import sys
import typing
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    Strict,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from .errors import SceneError, show_value, validation_message

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    try:
        import tomli as tomllib
    except ImportError:
        tomllib = None

# ----------------------------------------------------------------------------- value types


_FLOAT32_MAX = 3.4028234663852886e38


def _number(value: Any) -> float:
    """Accept an int or float (not a bool, not a string) that is finite."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise PydanticCustomError("vesph_type", "expected a number")
    if not math.isfinite(float(value)):
        raise PydanticCustomError("vesph_type", "expected a finite number")
    if abs(float(value)) > _FLOAT32_MAX:  # the core computes in float32: it would be inf
        raise PydanticCustomError("vesph_type", "expected a number of at most 3.4e38 in "
                                  "magnitude (the solver computes in float32)")
    return float(value)


def number(*, gt: float | None = None, ge: float | None = None, le: float | None = None):
    """A finite float type restricted to a range (the range also goes into the JSON schema)."""
    if le is not None:
        text = f"in {'(' if gt is not None else '['}{gt if gt is not None else ge:g}, {le:g}]"
    else:
        text = f"> {gt:g}" if gt is not None else f">= {ge:g}"

    def check(v: float) -> float:
        low_ok = v > gt if gt is not None else v >= ge
        if not low_ok or (le is not None and v > le):
            raise PydanticCustomError("vesph_range", f"expected a number {text}")
        return v

    return Annotated[
        float,
        BeforeValidator(_number),
        AfterValidator(check),
        Field(json_schema_extra={"range": text}),
    ]


def integer(*, ge: int, le: int | None = None):
    """An int type (not a bool, not a float) at least `ge`, at most `le` (the range also goes
    into the JSON schema)."""
    text = f">= {ge}" if le is None else f"in [{ge}, {le}]"

    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise PydanticCustomError("vesph_type", "expected an integer")
        if v < ge or (le is not None and v > le):
            raise PydanticCustomError("vesph_range", f"expected an integer {text}")
        return v

    return Annotated[int, BeforeValidator(check), Field(json_schema_extra={"range": text})]


def _vec3(value: Any) -> tuple[float, float, float]:
    ok = isinstance(value, (list, tuple)) or type(value).__name__ == "ndarray"
    if not ok or len(value) != 3:
        raise PydanticCustomError("vesph_type", "expected a list of 3 numbers [x, y, z]")
    try:
        return tuple(_number(x) for x in value)
    except PydanticCustomError as exc:
        if "float32" in exc.message():
            raise PydanticCustomError("vesph_type", "expected a list of 3 numbers of at most "
                                      "3.4e38 in magnitude (the solver computes in float32)"
                                      ) from None
        raise PydanticCustomError("vesph_type", "expected a list of 3 finite numbers") from None


def _points4(value: Any) -> Any:
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        raise PydanticCustomError("vesph_type", "expected a list of 4 points [x, y, z]")
    return value


def _unique(faces: list[str]) -> list[str]:
    if len(set(faces)) != len(faces):
        raise PydanticCustomError("vesph_value", "expected each face at most once")
    return faces


def _at(key: str, detail: str) -> PydanticCustomError:
    """A scene check's error on dotted `key` (errors.validation_message names it)."""
    return PydanticCustomError("vesph_at", "{detail}", {"key": key, "detail": detail})


def _folder_name(name: str) -> str:
    """The name is the default output folder (runs/<name>): one safe path component."""
    if name in ("", ".", "..") or any(c in name for c in "/\\\0"):
        raise PydanticCustomError(
            "vesph_value", "expected a name usable as one folder name (not empty, '.' or "
            "'..', no '/' or '\\')")
    return name


Positive = number(gt=0)
NonNegative = number(ge=0)
Fraction = number(ge=0, le=1)


def _break_stretch(v: float) -> float:
    # Below 1 a connection at its rest length is already beyond the stretch: all break at once.
    if 0.0 < v < 1.0:
        raise PydanticCustomError(
            "vesph_range", "expected 0 (never) or a number >= 1 (a multiple of the rest "
            "length: below 1 every connection breaks in the first step)")
    return v


BreakStretch = Annotated[number(ge=0), AfterValidator(_break_stretch),
                         Field(json_schema_extra={"range": "0 or >= 1"})]
Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_vec3)]
Face = Literal["x-", "x+", "y-", "y+", "z-", "z+"]
StrictBool = Annotated[bool, Strict()]


def _f(default: Any = ..., text: str = "") -> Any:
    return Field(default, description=text)


def _check_min_max(lo, hi) -> None:
    if lo is not None and not all(a < b for a, b in zip(lo, hi)):
        lo_text = ", ".join(f"{x:g}" for x in lo)
        raise PydanticCustomError(
            "vesph_value", f"expected max > min in every component (min = [{lo_text}])"
        )


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ----------------------------------------------------------------------------- the schema


class SimulationConfig(_Model):
    """Resolution, time span and integration settings (``[simulation]``)."""

    dp: Positive = _f(0.01, "Particle spacing (m): the lattice step of fluid and walls.")
    h_factor: number(gt=0.5, le=4) = _f(
        1.5, "Smoothing length h = h_factor * dp; support 2h (above 0.5: at 0.5 or less no "
        "neighbour at the lattice spacing dp is inside it).")
    end_time: Positive = _f(2.0, "Simulated time at which the run stops (s).")
    output_interval: NonNegative = _f(0.02, "Simulated time between frames (s); 0 = no frames.")
    dt: NonNegative = _f(0.0, "Fixed time step (s); 0 = adaptive step from the CFL condition. "
                         "A fixed step over h / c0 (CFL number 1) warns: an explicit WCSPH "
                         "step that long is unstable.")
    cfl: number(gt=0, le=1) = _f(0.2, "CFL number of the adaptive time step.")
    density_update: Literal["seed", "symplectic"] = _f(
        "seed",
        "When the density is integrated: 'seed' (the paper's step: drho/dt from v in the "
        "first sweep, explicit Euler for the pressure-density coupling, which needs "
        "damping: XSPH, delta-SPH) or 'symplectic' (drho/dt from v* in the second sweep: "
        "stable without XSPH, for Newtonian water).",
    )
    integrator: Literal["euler", "verlet"] = _f(
        "euler",
        "Time integration: 'euler' (the paper's step, SPEC §2: v* = v + a dt, then XSPH, the "
        "connection correction and x += v dt; simulation.density_update says when rho "
        "integrates) or 'verlet' (DualSPHysics' Verlet scheme for Newtonian water: v and rho "
        "leap over two steps from the derivatives of the middle one, x += dt v + dt^2 a / 2, "
        "an Euler step every verlet_steps steps; one neighbour sweep per step instead of two. "
        "Needs xsph_eps = 0, correction = 0, merge and stick off, viscosity = 0, "
        "density_update = 'seed'.",
    )
    verlet_steps: integer(ge=1, le=2**31 - 1) = _f(  # the core's int
        40, "Verlet: an Euler step every N steps (the first included), which keeps the "
        "leapfrog's two interleaved solutions together (DualSPHysics' VerletSteps).")
    gravity: Vec3 = _f((0.0, 0.0, -9.81), "Gravitational acceleration (m/s^2), z is up.")
    boundary: Literal["dynamic", "adami"] = _f(
        "dynamic",
        "How wall particles act on the fluid: 'dynamic' (the seed's dynamic boundary, "
        "DualSPHysics' DBC: a wall's density by continuity from the fluid's motion, "
        "rho >= rho0, and the viscosity sees the wall at rest) or 'adami' (Adami, Hu and "
        "Adams 2012: each step a wall's pressure is the fluid's around it plus the "
        "hydrostatic difference, and the viscosity sees the fluid's velocity mirrored "
        "through the wall's: no-slip at the wall's surface). A dynamic wall keeps the "
        "compression it once had, so a thin layer that flows over it later floats on it "
        "and slips: a viscous liquid spreading on a floor wants 'adami' "
        "(docs/VALIDATION.md sections 7-8). Adami's walls need obstacles at least 2h thick "
        "(a thinner one lets fluid through; it warns).",
    )


class _ShapeBase(_Model):
    type: str  # the discriminator, narrowed to a Literal by each shape
    velocity: Vec3 = _f((0.0, 0.0, 0.0), "Initial velocity of the shape's particles (m/s).")
    angular_velocity: Vec3 = _f(
        (0.0, 0.0, 0.0), "Initial spin (rad/s, a vector along the axis) about the centre of "
        "the shape's particles (their mean position: the spin adds no momentum): a particle "
        "at x starts at velocity + angular_velocity x (x - centre). XSPH smooths a spin "
        "away (it is not rotation invariant): a spinning gel wants xsph_eps = 0 with "
        "simulation.density_update = 'symplectic'.")
    correction: Fraction | None = _f(
        None, "Per-shape correction coefficient c (1); unset = fluid.correction."
    )
    xsph_eps: Fraction | None = _f(None, "Per-shape XSPH epsilon (1); unset = fluid.xsph_eps.")
    break_stretch: BreakStretch | None = _f(
        None, "Per-shape breaking stretch (1); unset = fluid.break_stretch.")
    yield_ratio: Fraction | None = _f(None, "Per-shape yield strain (1); unset = fluid.yield_ratio.")
    plasticity_rate: NonNegative | None = _f(
        None, "Per-shape plasticity rate (1/s); unset = fluid.plasticity_rate.")
    merge: StrictBool | None = _f(None, "Per-shape merging on/off; unset = fluid.merge.")


_TYPE_TEXT = ("The shape: 'sphere', 'box', 'tetrahedron' or 'mesh'; required in every "
              "[[fluid.shapes]] and [[domain.obstacles]] table (it says which keys the shape "
              "takes).")

# The geometry of each shape type (Sphere, Box, Tetrahedron, Mesh) is an obstacle as it is
# (``[[domain.obstacles]]``) and, with the material keys of _ShapeBase, a fluid shape
# (``SphereShape``, ...: ``[[fluid.shapes]]``).


class Sphere(_Model):
    """A ball: every lattice point strictly inside it."""

    type: Literal["sphere"] = _f("sphere", _TYPE_TEXT)
    center: Vec3 = _f(..., "Centre of the sphere (m).")
    radius: Positive = _f(..., "Radius of the sphere (m).")

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Axis-aligned bounding box (m)."""
        r = self.radius
        return tuple(c - r for c in self.center), tuple(c + r for c in self.center)


class Box(_Model):
    """An axis-aligned box."""

    type: Literal["box"] = _f("box", _TYPE_TEXT)
    min: Vec3 = _f(..., "Lower corner (m).")
    max: Vec3 = _f(..., "Upper corner (m); greater than min in every component.")

    @field_validator("max")
    @classmethod
    def _max_above_min(cls, v, info):
        _check_min_max(info.data.get("min"), v)
        return v

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Axis-aligned bounding box (m)."""
        return self.min, self.max


class Tetrahedron(_Model):
    """A tetrahedron given by its 4 corner points (the paper's pyramid)."""

    type: Literal["tetrahedron"] = _f("tetrahedron", _TYPE_TEXT)
    vertices: Annotated[tuple[Vec3, Vec3, Vec3, Vec3], BeforeValidator(_points4)] = _f(
        ..., "The 4 corner points (m); they must span a non-zero volume."
    )

    @field_validator("vertices")
    @classmethod
    def _non_degenerate(cls, v):
        # 6 x volume = det(v1 - v0, v2 - v0, v3 - v0), compared with the largest edge cubed.
        p = np.asarray(v, dtype=np.float64)
        scale = max(math.dist(a, b) for a in v for b in v)
        if abs(np.linalg.det(p[1:] - p[0])) <= 1e-9 * scale**3:
            raise PydanticCustomError("vesph_value", "expected 4 points spanning a volume")
        return v

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Axis-aligned bounding box (m)."""
        return tuple(map(min, zip(*self.vertices))), tuple(map(max, zip(*self.vertices)))


def _mesh_path(value: Any) -> str:
    """A mesh file's path, absolute (a relative one is from the current folder; load_scene
    makes a scene file's own relative paths relative to its folder first)."""
    if not isinstance(value, (str, os.PathLike)) or not str(value):
        raise PydanticCustomError("vesph_type", "expected the path of a mesh file")
    return os.path.abspath(os.path.expanduser(os.fspath(value)))


def _scale3(value: Any) -> Any:
    """A number scales every axis alike."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return (value, value, value)
    return value


def _positive3(value: tuple[float, float, float]) -> tuple[float, float, float]:
    if not all(v > 0 for v in value):
        raise PydanticCustomError("vesph_value", "expected a number > 0 or 3 of them")
    return value


class Mesh(_Model):
    """A closed triangle mesh from a file (OBJ, STL, PLY, OFF, glTF/GLB, read by trimesh):
    every lattice point inside its surface."""

    type: Literal["mesh"] = _f("mesh", _TYPE_TEXT)
    path: Annotated[str, BeforeValidator(_mesh_path)] = _f(
        ..., "The mesh file: a closed (watertight) triangle surface in OBJ, STL, PLY, OFF or "
        "glTF/GLB, read with the trimesh package (pip install trimesh). A relative path in a "
        "scene file is from the scene file's folder; given by --set or a dict, from the "
        "current folder. Stored absolute.")
    scale: Annotated[Vec3, BeforeValidator(_scale3), AfterValidator(_positive3)] = _f(
        (1.0, 1.0, 1.0), "Scale of the file's coordinates to metres: a number, or one per "
        "axis (1), applied first, about the file's origin.")
    rotate: Vec3 = _f((0.0, 0.0, 0.0), "Rotation (degrees) about x, then y, then z (fixed "
                      "axes through the origin), applied after the scale; [90, 0, 0] turns a "
                      "y-up file (glTF, most OBJ exports) z-up.")
    translate: Vec3 = _f((0.0, 0.0, 0.0), "Shift (m) applied last.")

    @field_validator("path")
    @classmethod
    def _readable_closed_mesh(cls, v):
        from .meshfill import MeshFileError, read_mesh

        try:
            read_mesh(v)
        except MeshFileError as exc:
            raise PydanticCustomError("vesph_value", "{reason}", {"reason": str(exc)}) from None
        return v

    @property
    def data(self):
        """The mesh as read (meshfill.MeshData), from the file (cached)."""
        from .meshfill import MeshFileError, read_mesh

        try:
            return read_mesh(self.path)
        except MeshFileError as exc:  # (the file went since the scene was validated)
            raise SceneError(f"{self.path}: {exc}") from None

    @property
    def triangles(self) -> np.ndarray:
        """The placed surface: triangles (F, 3, 3) in metres, float64 (cached)."""
        from .meshfill import placed

        self.data  # noqa: B018 - (a file gone since validation: SceneError)
        return placed(self.path, self.scale, self.rotate, self.translate)

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Axis-aligned bounding box (m)."""
        pts = self.triangles.reshape(-1, 3)
        return tuple(map(float, pts.min(axis=0))), tuple(map(float, pts.max(axis=0)))


class SphereShape(Sphere, _ShapeBase):
    """A ball of fluid: every lattice point strictly inside it gets a particle."""


class BoxShape(Box, _ShapeBase):
    """An axis-aligned box of fluid."""


class TetrahedronShape(Tetrahedron, _ShapeBase):
    """A tetrahedron of fluid given by its 4 corner points (the paper's pyramid)."""


class MeshShape(Mesh, _ShapeBase):
    """Fluid filling a closed triangle mesh: every lattice point inside its surface gets a
    particle."""


# A keyframed path's keys per obstacle (the core's kMaxBodyKeys).
MAX_KEYFRAMES = 256


class Keyframe(_Model):
    """One key of a moving obstacle's keyframed path (``keyframes`` of its ``motion``)."""

    time: NonNegative = _f(..., "When the obstacle is in this pose (s); the keys' times "
                           "increase.")
    position: Vec3 = _f((0.0, 0.0, 0.0), "Where it is moved to from where the scene puts it "
                        "(m): its centre moves by this.")
    rotation: Vec3 = _f((0.0, 0.0, 0.0), "How it is turned about its centre from the scene's "
                        "pose: a rotation vector, its direction the axis (right-handed) and "
                        "its length the angle in degrees ([0, 0, 90]: a quarter turn about z).")


class Motion(_Model):
    """A moving obstacle's prescribed rigid motion (``motion`` of a [[domain.obstacles]]
    table): a translation at a constant velocity, an oscillation and a turn about a centre
    that moves with it, all within [start, stop) and composed; at rest in its first pose
    before the start and in its last after the stop. Or a keyframed path (``keyframes``)
    instead. The fluid does not push it back."""

    velocity: Vec3 = _f((0.0, 0.0, 0.0), "Constant linear velocity u (m/s).")
    amplitude: Vec3 = _f((0.0, 0.0, 0.0), "Oscillation amplitude A (m): the body moves by "
                         "A (sin(2 pi f tau + phase) - sin(phase)), tau = t - start.")
    frequency: NonNegative = _f(0.0, "Oscillation frequency f (Hz).")
    phase: float = _f(0.0, "Oscillation phase (rad).")
    angular_velocity: Vec3 = _f((0.0, 0.0, 0.0), "Angular velocity (rad/s): turns at its "
                                "length about its direction (right-handed), through center.")
    center: Vec3 | None = _f(None, "Centre of the turn at t = start (m); unset = the centre of "
                             "the obstacle's bounding box.")
    start: NonNegative = _f(0.0, "When the motion starts (s).")
    stop: Positive | None = _f(None, "When it stops (s), after start; unset = never.")
    keyframes: list[Keyframe] | None = _f(
        None, "A keyframed path instead of the terms above (inline tables {time, position, "
        "rotation}, at most 256, the first at the scene's pose: position and rotation 0): the "
        "obstacle passes through each key's pose at its time, rests in the first before it "
        "and in the last after; velocity, amplitude, frequency, phase, angular_velocity, "
        "start and stop stay unset.")
    interpolation: Literal["smooth", "linear"] = _f(
        "smooth", "Between keyframes: 'smooth' (cubic Hermite curves through the keys, with "
        "the slope of the neighbouring keys (Catmull-Rom) and at rest at the first and last: "
        "no jump in velocity) or 'linear' (straight lines at constant speed, which jumps at "
        "each key).")

    @model_validator(mode="after")
    def _keyframes_alone(self):
        # By value, not by the keys given: a run's scene written out in full (run.json, a
        # resume) holds every default.
        if self.keyframes is None:
            if self.interpolation != "smooth":
                raise PydanticCustomError(
                    "vesph_value", "expected keyframes with interpolation (it joins them)")
            return self
        defaults = {k: f.default for k, f in type(self).model_fields.items()}
        mixed = [k for k in ("velocity", "amplitude", "frequency", "phase", "angular_velocity",
                             "start", "stop") if getattr(self, k) != defaults[k]]
        if mixed:
            raise PydanticCustomError(
                "vesph_value", f"expected keyframes alone: they set the path and its times "
                f"(unset {', '.join(mixed)})")
        if not 1 <= len(self.keyframes) <= MAX_KEYFRAMES:
            raise PydanticCustomError(
                "vesph_value", f"expected 1 to {MAX_KEYFRAMES} keyframes, got "
                f"{len(self.keyframes)}")
        first = self.keyframes[0]
        if any(first.position) or any(first.rotation):
            raise PydanticCustomError(
                "vesph_value", "expected the first keyframe at the scene's pose (position and "
                "rotation 0: the fluid and the walls are set around the obstacle there; move "
                "the obstacle's shape instead)")
        times = [k.time for k in self.keyframes]
        if any(not b > a for a, b in zip(times, times[1:])):
            raise PydanticCustomError(
                "vesph_value", f"expected keyframe times that increase, got {show_value(times)}")
        return self

    @field_validator("stop")
    @classmethod
    def _stop_after_start(cls, v, info):
        start = info.data.get("start")
        if v is not None and start is not None and not v > start:
            raise PydanticCustomError("vesph_value", "expected a time after motion.start")
        return v

    def core_tuple(self, bounds: tuple[tuple[float, ...], tuple[float, ...]]) -> list[float]:
        """The numbers the core takes: centre, velocity, omega, amplitude, frequency, phase,
        start, stop (16); with keyframes then linear (0 or 1), their number and 13 per key
        (keyframe_rows)."""
        center = self.center or tuple((a + b) / 2 for a, b in zip(*bounds))
        out = [*map(float, center), *self.velocity, *self.angular_velocity, *self.amplitude,
               self.frequency, self.phase, self.start,
               float(self.stop) if self.stop is not None else 1e300]
        if self.keyframes:
            out += [float(self.interpolation == "linear"), float(len(self.keyframes))]
            for row in keyframe_rows(self.keyframes, self.interpolation):
                out += [float(v) for v in row]
        return out


def keyframe_rows(keys: list[Keyframe], interpolation: str) -> np.ndarray:
    """The core's keys (n, 13): time, translation, its rate, rotation vector (rad), its rate.
    'smooth': Catmull-Rom rates (the slope between the neighbouring keys), 0 at the first
    and last key; 'linear': rates unused (0)."""
    t = np.array([k.time for k in keys], np.float64)
    d = np.array([k.position for k in keys], np.float64)
    th = np.radians(np.array([k.rotation for k in keys], np.float64))
    dd, dth = np.zeros_like(d), np.zeros_like(th)
    if interpolation == "smooth" and len(keys) > 2:
        span = (t[2:] - t[:-2])[:, None]
        dd[1:-1] = (d[2:] - d[:-2]) / span
        dth[1:-1] = (th[2:] - th[:-2]) / span
    return np.column_stack([t, d, dd, th, dth])


class Floating(_Model):
    """A floating obstacle (``floating`` of a [[domain.obstacles]] table): a rigid body the
    fluid moves (two-way coupling). The fluid's pressure and viscous forces on its particles
    (the reaction to theirs on the fluid), gravity, and contact with the walls and other
    bodies push and turn it; its mass and inertia are its shape's, solid, at this density
    (or mass)."""

    density: Positive | None = _f(None, "The body's density (kg/m^3): it floats below the "
                                  "fluid's rho0 and sinks above it. Give density or mass.")
    mass: Positive | None = _f(None, "The body's mass (kg), instead of density.")
    rotates: StrictBool = _f(True, "false: it only translates (its rotation held).")
    velocity: Vec3 = _f((0.0, 0.0, 0.0), "Its velocity at the start (m/s).")
    angular_velocity: Vec3 = _f((0.0, 0.0, 0.0), "Its angular velocity at the start (rad/s, a "
                                "vector along the axis), about its centre of mass.")
    friction: NonNegative = _f(0.0, "Coulomb friction coefficient mu of its contacts with the "
                               "walls and other obstacles: a sliding contact's tangential "
                               "force is mu times its normal push (between two floating "
                               "bodies sqrt(mu_1 mu_2)); 0 = none beyond the particle "
                               "surfaces' own bumps (a box sliding on a floor: about 0.2).")

    @model_validator(mode="after")
    def _density_or_mass(self):
        if (self.density is None) == (self.mass is None):
            raise PydanticCustomError("vesph_value", "expected density or mass (one of them)")
        return self


class _ObstacleBase(_Model):
    """What an obstacle adds to its shape's geometry."""

    motion: Motion | None = _f(None, "Prescribed motion ([domain.obstacles.motion] keys "
                               "velocity, amplitude, frequency, phase, angular_velocity, "
                               "center, start, stop); unset = fixed.")
    floating: Floating | None = _f(None, "Moved by the fluid instead ([domain.obstacles."
                                   "floating] keys density or mass, rotates, velocity, "
                                   "angular_velocity, friction); unset = fixed or its motion.")

    @model_validator(mode="after")
    def _motion_or_floating(self):
        if self.motion is not None and self.floating is not None:
            raise PydanticCustomError(
                "vesph_value", "expected motion or floating, not both (a floating obstacle's "
                "motion is the fluid's doing)")
        return self

    @property
    def moves(self) -> bool:
        """Whether it moves (a motion, or floating): a body of its own."""
        return self.motion is not None or self.floating is not None

    def body_numbers(self) -> list[float]:
        """The core's numbers of its body: the motion's (Motion.core_tuple), or a floating
        body's: its centre of mass, 13 zeros, then -1, mass, inertia (xx yy zz xy xz yz
        about the centre of mass), rotates, velocity, angular velocity, friction."""
        if self.motion is not None:
            return self.motion.core_tuple(self.bounds())
        from .rigid import solid_properties

        fl = self.floating
        volume, com, inertia = solid_properties(self)
        mass = fl.mass if fl.mass is not None else fl.density * volume
        i = inertia * (mass / volume)
        return [*map(float, com), *[0.0] * 12, 1e300, -1.0, float(mass),
                *map(float, (i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2])),
                float(fl.rotates), *map(float, fl.velocity), *map(float, fl.angular_velocity),
                float(fl.friction)]


class SphereObstacle(Sphere, _ObstacleBase):
    """A solid ball."""


class BoxObstacle(Box, _ObstacleBase):
    """A solid axis-aligned box."""


class TetrahedronObstacle(Tetrahedron, _ObstacleBase):
    """A solid tetrahedron."""


class MeshObstacle(Mesh, _ObstacleBase):
    """A solid closed triangle mesh."""


Shape = Annotated[SphereShape | BoxShape | TetrahedronShape | MeshShape,
                  Field(discriminator="type")]
Obstacle = Annotated[SphereObstacle | BoxObstacle | TetrahedronObstacle | MeshObstacle,
                     Field(discriminator="type")]
_SHAPE_MODELS = {"sphere": SphereShape, "box": BoxShape, "tetrahedron": TetrahedronShape,
                 "mesh": MeshShape}
_ALL_SHAPE_KEYS = {key for model in _SHAPE_MODELS.values() for key in model.model_fields}
_OBSTACLE_MODELS = {"sphere": SphereObstacle, "box": BoxObstacle,
                    "tetrahedron": TetrahedronObstacle, "mesh": MeshObstacle}
_ALL_OBSTACLE_KEYS = {key for model in _OBSTACLE_MODELS.values() for key in model.model_fields}


class FluidConfig(_Model):
    """Material of the fluid (``[fluid]``) and the shapes it fills (``[[fluid.shapes]]``)."""

    rho0: Positive = _f(1000.0, "Rest density rho0 (kg/m^3).")
    c0: NonNegative = _f(0.0, "Speed of sound (m/s); 0 = coef_sound * max(sqrt(g H), v_max).")
    coef_sound: Positive = _f(10.0, "Factor on sqrt(g H) (and the fastest shape) for c0 (1).")
    xsph_eps: Fraction = _f(0.5, "XSPH smoothing epsilon (1), seed Eq. 6.")
    correction: Fraction = _f(
        0.01,
        "Correction coefficient c (1), seed Eq. 9: fraction of a connection's stretch removed "
        "per step; 0 = Newtonian fluid. Its effect depends on dt (see correction_dt_ref).",
    )
    correction_dt_ref: NonNegative = _f(
        0.0,
        "Reference time step (s) at which c is defined; 0 = c is applied per step as is; > 0: "
        "the solver uses c_eff = 1 - (1 - c)^(dt / dt_ref), so the look survives a change of "
        "dp or CFL.",
    )
    connection_radius: NonNegative = _f(
        0.0, "Radius of the initial connections (m), in [dp, 2h]; 0 = h.")
    break_stretch: BreakStretch = _f(
        0.0, "A connection breaks when stretched beyond this multiple of its rest length (1); "
        "0 = never (the paper's behaviour).")
    yield_ratio: Fraction = _f(
        0.0, "Plasticity (Clavet et al. 2005): strain gamma tolerated before the rest length "
        "creeps toward the current length (1); 0 = elastic.")
    plasticity_rate: NonNegative = _f(
        0.0, "Plasticity: rate alpha at which the rest length creeps (1/s); 0 = elastic.")
    merge: StrictBool = _f(
        False, "Merging: particles that come within the connection radius of particles they "
        "are not connected to connect to them (rest length = their distance), so touching "
        "gels become one.")
    artificial_viscosity: NonNegative = _f(0.0, "Monaghan artificial viscosity alpha (1); 0=off.")
    viscosity: NonNegative = _f(
        0.0, "Kinematic viscosity nu (m^2/s) of the fluid: a physical viscosity (Monaghan "
        "2005), the same at any dp and time step, unlike XSPH's per-step smoothing; water "
        "1e-6, olive oil ~1e-4, honey ~1e-2 (nu = dynamic viscosity / rho0). Walls are "
        "no-slip for it; a thin layer on a floor wants simulation.boundary = 'adami' (on "
        "dynamic walls it slips: docs/VALIDATION.md sections 7-8). The adaptive step is at "
        "most CFL 0.5 h^2 / nu (0.1 h^2 / nu at the default CFL). Needs "
        "simulation.integrator = 'euler' (the Verlet leapfrog is unstable for a viscous "
        "term). 0 = off.")
    density_diffusion: Fraction = _f(
        0.0, "Delta-SPH (Molteni-Colagrossi) density diffusion coefficient delta (1); 0 = off."
    )
    hydrostatic_init: StrictBool = _f(
        False, "Start with the hydrostatic density profile rho0 (1 + rho0 |g| (H - z) / "
        "B)^(1/7), H the free surface of each particle's own column of fluid (a drop above a "
        "pool does not press on the pool); walls within 2h of fluid at their height too.")
    shapes: list[Shape] = Field(
        ..., min_length=1, description="The fluid bodies, filled in order (at least one): "
        "a lattice point inside several takes the first one's velocity and material."
    )


class DomainConfig(_Model):
    """The fluid's free space (``[domain]``) and the walls that line it."""

    min: Vec3 = _f((0.0, 0.0, 0.0), "Lower corner of the domain box (m).")
    max: Vec3 = _f((0.6, 0.6, 0.6), "Upper corner of the domain box (m).")
    walls: Annotated[list[Face], AfterValidator(_unique)] = _f(
        ["z-", "x-", "x+", "y-", "y+"],
        "Faces lined with boundary particles, of 'x-' 'x+' 'y-' 'y+' 'z-' 'z+'; [] = none.",
    )
    stick: StrictBool = _f(False, "One-way solid-fluid coupling, seed Eq. 10: fluid sticks.")
    obstacles: list[Obstacle] = _f(
        [], "Solid bodies inside the domain, [[domain.obstacles]] tables of a shape's geometry "
        "keys (type 'sphere', 'box', 'tetrahedron' or 'mesh'): boundary particles on the "
        "lattice inside each, as thick as the walls under its surface (ceil(2h / dp) layers); "
        "no fluid is placed inside one. A part beyond the domain box is cut off.")

    @field_validator("max")
    @classmethod
    def _max_above_min(cls, v, info):
        _check_min_max(info.data.get("min"), v)
        return v


class OutputConfig(_Model):
    """What the frames look like (``[output]``)."""

    format: Literal["vtp", "ply"] = _f("vtp", "Frame format: 'vtp' (ParaView) or 'ply'.")
    boundary: StrictBool = _f(True, "Write the boundary particles once, beside the frames.")
    checkpoint_every: integer(ge=0) = _f(
        10, "Write a checkpoint (for `vesph run --resume`) every N frames; 0 = only when "
        "Ctrl-C or SIGTERM stops the run.")


class Scene(_Model):
    """A validated scene. ``source`` is the file it came from; ``to_dict()`` is JSON-able."""

    name: Annotated[str, Strict(), AfterValidator(_folder_name)] = _f(
        "scene", "Scene name: the default output folder (`runs/<name>`) and the video's name. "
        "A scene file without it takes its file name, without .toml; a scene made from a "
        "dict, 'scene'.")
    simulation: SimulationConfig = Field(default_factory=SimulationConfig)
    fluid: FluidConfig
    domain: DomainConfig = Field(default_factory=DomainConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    _source: str = PrivateAttr(default="<dict>")

    @model_validator(mode="after")
    def _shapes_inside_domain(self):
        lo, hi = self.domain.min, self.domain.max
        tol = 1e-9 * max(b - a for a, b in zip(lo, hi))
        for i, shape in enumerate(self.fluid.shapes):
            s_lo, s_hi = shape.bounds()
            if any(s < d - tol for s, d in zip(s_lo, lo)) or any(
                s > d + tol for s, d in zip(s_hi, hi)
            ):
                box, got = (
                    f"{show_value(lo)}..{show_value(hi)}",
                    f"{show_value(s_lo)}..{show_value(s_hi)}",
                )
                detail = f"expected the {shape.type} inside the domain box {box}, got bounds {got}"
                if shape.type == "mesh":
                    detail += " (scale, rotate and translate place a mesh: its file's units?)"
                key = f"fluid.shapes.{i}"
                raise _at(key, detail)
        return self

    @model_validator(mode="after")
    def _lattice_fits(self):
        """At most 2^31 lattice points along each axis of the domain (no run can have more:
        the neighbour grid holds at most 2e9 cells); beyond that the lattice's integer
        indices overflow."""
        dp = self.simulation.dp
        points = max((b - a) / dp for a, b in zip(self.domain.min, self.domain.max))
        if not points <= 2.0**31:
            detail = (f"expected a spacing that puts at most 2^31 lattice points along each "
                      f"axis of the domain (domain.min, domain.max), got {dp:g} m: "
                      f"{points:.3g} points")
            raise _at("simulation.dp", detail)
        return self

    @model_validator(mode="after")
    def _connection_radius_in_support(self):
        """Connections are found by the neighbour search, so they reach at most 2h (compared
        in float32, as the solver compares them), and at least the lattice spacing dp."""
        radius, h = self.fluid.connection_radius, self.simulation.h_factor * self.simulation.dp
        dp = self.simulation.dp
        if 0.0 < radius < dp:  # (a tiny one also made a grid of cells that wide)
            detail = (f"expected 0 (= h) or a number >= simulation.dp = {dp:g} m: within a "
                      f"smaller radius no particle has a neighbour, so none is connected (nor "
                      f"merges), got {radius:g}")
            raise _at("fluid.connection_radius", detail)
        if np.float32(radius) > 2.0 * np.float32(h):
            detail = (f"expected a number <= 2h = {2.0 * h:g} m (the kernel support, h = "
                      f"simulation.h_factor * simulation.dp), got {radius:g}")
            raise _at("fluid.connection_radius", detail)
        return self

    @model_validator(mode="after")
    def _shapes_slower_than_c0(self):
        """A particle at or over the speed of sound stops the run as a blow-up at t = 0."""
        c0 = self.fluid.c0
        for i, shape in enumerate(self.fluid.shapes):
            speed = math.hypot(*shape.velocity)
            if c0 > 0 and speed >= c0:
                detail = (f"expected a speed below fluid.c0 = {c0:g} m/s (raise fluid.c0, or "
                          f"set it to 0 for coef_sound x the fastest shape), got "
                          f"{show_value(shape.velocity)}: {speed:g} m/s")
                raise _at(f"fluid.shapes.{i}.velocity", detail)
        return self

    @model_validator(mode="after")
    def _hydrostatic_along_z(self):
        """The hydrostatic profile is rho0 |g| (H - z): depth along z, g pointing down z."""
        gx, gy, gz = self.simulation.gravity
        if self.fluid.hydrostatic_init and (gx != 0 or gy != 0 or gz > 0):
            detail = (f"expected simulation.gravity along -z for fluid.hydrostatic_init = true "
                      f"(the profile's depth is measured down z), got gravity "
                      f"{show_value(self.simulation.gravity)}")
            raise _at("fluid.hydrostatic_init", detail)
        return self

    @model_validator(mode="after")
    def _integrator_fits(self):
        """The Verlet step is one neighbour sweep: nothing may need the second (XSPH, the
        connection correction, merging, stick) or integrate rho in it (symplectic); and its
        leapfrog is unstable for a physical viscosity."""
        if self.simulation.integrator != "verlet":
            return self

        def refuse(key: str, expected: str, got: Any):
            detail = (f"simulation.integrator = 'verlet' is for Newtonian fluid (one neighbour "
                      f"sweep per step): expected {expected}, got {show_value(got)}")
            raise _at(key, detail)

        sim, fluid = self.simulation, self.fluid
        if sim.density_update != "seed":
            refuse("simulation.density_update", "'seed' (Verlet integrates rho itself)",
                   sim.density_update)
        if self.domain.stick:
            refuse("domain.stick", "false (fluid-wall connections)", True)
        if fluid.viscosity > 0.0:  # a diffusion term: the leapfrog amplifies it at any step
            raise _at("fluid.viscosity", "simulation.integrator = 'verlet' cannot run a "
                      "viscosity (its leapfrog is unstable for a diffusion term at any step): "
                      f"expected 0, got {show_value(fluid.viscosity)}; use integrator = 'euler' "
                      "with density_update = 'symplectic'")
        for key, off in (("xsph_eps", 0.0), ("correction", 0.0), ("merge", False)):
            if getattr(fluid, key) != off and any(getattr(s, key) is None for s in fluid.shapes):
                refuse(f"fluid.{key}", show_value(off), getattr(fluid, key))
            for i, shape in enumerate(fluid.shapes):
                value = getattr(shape, key)
                if value is not None and value != off:
                    refuse(f"fluid.shapes.{i}.{key}", show_value(off), value)
        return self

    @property
    def source(self) -> str:
        """The file (or ``"<dict>"``) this scene was read from."""
        return self._source

    def mesh_files(self) -> dict[str, str]:
        """{path: sha256} of the mesh files its shapes and obstacles are filled from."""
        from .meshfill import file_sha256

        return {m.path: file_sha256(m.path) for m in (*self.fluid.shapes, *self.domain.obstacles)
                if isinstance(m, Mesh)}

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data of the scene; ``scene_from_dict`` turns it back into a Scene."""
        return self.model_dump(mode="json")

    def with_overrides(self, overrides: dict[str, Any]) -> "Scene":
        """A new, re-validated scene with dotted-key overrides applied."""
        return scene_from_dict(self.to_dict(), source=self.source, overrides=overrides)


# ----------------------------------------------------------------------------- overrides


def parse_override_value(text: str) -> Any:
    """A ``--set`` value: parsed as a TOML value (number, bool, list...), else the raw string."""
    try:
        parsed = tomllib.loads("v = " + text)
    except tomllib.TOMLDecodeError:
        return text
    return parsed["v"] if list(parsed) == ["v"] else text


def split_override(text: str) -> tuple[str, str]:
    """Split a ``KEY=VALUE`` command-line override into ``(key, value text)``, the value
    unparsed: ``load_scene`` parses a string value once (so ``name="123"`` stays a string)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise SceneError(f"--set {text!r}: expected KEY=VALUE, e.g. fluid.correction=0.001")
    return key.strip(), value.strip()


def parse_override(text: str) -> tuple[str, Any]:
    """Split a ``KEY=VALUE`` command-line override into ``(key, value)``, the value parsed
    (for ``overrides=``, give ``split_override``'s text instead: a parsed string value would
    be parsed again)."""
    key, value = split_override(text)
    return key, parse_override_value(value)


def _apply_override(data: dict, key: str, value: Any, source: str) -> None:
    """Set one dotted key in the raw scene data, checking the key against the schema."""
    where = f"{source}: override '{key}'"
    unknown = SceneError(f"{source}: unknown key '{key}' (override){_key_hint(key)}")
    parts = key.split(".")
    node: Any = data
    model: type[BaseModel] | None = Scene
    listed = ""  # the list of shape tables node is: fluid.shapes or domain.obstacles
    for pos, part in enumerate(parts):
        last = pos == len(parts) - 1
        if isinstance(node, list):  # fluid.shapes.<index>, domain.obstacles.<index>
            if not part.isdigit():
                raise SceneError(f"{where}: expected a shape index after '{listed}'")
            index = int(part)
            if index >= len(node):
                raise SceneError(f"{where}: no shape {index} in {listed} (the scene has "
                                 f"{len(node)})")
            if last:
                node[index] = value
                return
            node = node[index]
            if not isinstance(node, dict):
                raise SceneError(f"{where}: {listed}.{index} is not a table")
            models, every_key = _SHAPE_LISTS[listed]
            model = models.get(node.get("type"))
            fields = model.model_fields if model else every_key
            if parts[pos + 1] not in fields:
                raise unknown
            continue  # (an obstacle's motion is a table of the shape's model)
        if model is not None and part not in model.model_fields:
            raise unknown
        if last and isinstance(value, dict) and model is not None and _submodel(model, part):
            # A table for a table (domain={stick=true}) sets its keys, keeping the others.
            for sub, sub_value in value.items():
                _apply_override(data, f"{key}.{sub}", sub_value, source)
            return
        if last:
            node[part] = value
            return
        name = ".".join(parts[: pos + 1])
        if name in _SHAPE_LISTS:
            listed, node = name, node.get(part, [])
            if not isinstance(node, list):
                raise SceneError(f"{where}: {name} is not a list of tables")
            continue
        model = _submodel(model, part) if model is not None else None
        if model is None:
            raise unknown
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise SceneError(f"{where}: '{'.'.join(parts[: pos + 1])}' is not a table")
        node = child


# The lists of shape tables: each one's models by type, and every key of any of them.
_SHAPE_LISTS = {"fluid.shapes": (_SHAPE_MODELS, _ALL_SHAPE_KEYS),
                "domain.obstacles": (_OBSTACLE_MODELS, _ALL_OBSTACLE_KEYS)}


def _submodel(model: type[BaseModel], name: str) -> type[BaseModel] | None:
    """The model of a table-valued field (also an optional one: Motion | None)."""
    annotation = model.model_fields[name].annotation
    for a in (annotation, *typing.get_args(annotation)):
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


# ----------------------------------------------------------------------------- loading


def _key_tables() -> dict[str, set[str]]:
    """The keys of each table of a scene: "" (the top level), "simulation", "fluid",
    "fluid.shapes" and "domain.obstacles" (every shape type's), "domain", "output"."""
    tables = {"": set(Scene.model_fields),
              **{listed: set(keys) for listed, (_, keys) in _SHAPE_LISTS.items()}}
    for name, field in Scene.model_fields.items():
        if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
            tables[name] = set(field.annotation.model_fields)
    tables["domain.obstacles.motion"] = set(Motion.model_fields)
    tables["domain.obstacles.floating"] = set(Floating.model_fields)
    tables["domain.obstacles.motion.keyframes"] = set(Keyframe.model_fields)
    return tables


def _key_hint(key: str) -> str:
    """' (did you mean ...?)' for an unknown dotted key: a close spelling in its own table
    (centre -> center), else the same name in another table (fluid.walls -> domain.walls)."""
    *path, name = key.split(".")
    table = ".".join(p for p in path if not p.isdigit())
    tables = _key_tables()

    def dotted(t: str, n: str) -> str:
        if t == table:
            return ".".join([*path, n])
        if t in _SHAPE_LISTS:
            return f"{t}.N.{n}"
        return f"{t}.{n}" if t else n

    close = difflib.get_close_matches(name, sorted(tables.get(table, ())), n=1, cutoff=0.75)
    if close:
        return f" (did you mean {dotted(table, close[0])}?)"
    if table not in tables:  # a misspelt table (domain.obstacle.0.radius)
        near = difflib.get_close_matches(table, [t for t in tables if name in tables[t]], n=1,
                                         cutoff=0.75)
        if near and len(near[0].split(".")) == len(table.split(".")):
            names = iter(near[0].split("."))
            fixed = [p if p.isdigit() else next(names) for p in path]
            return f" (did you mean {'.'.join([*fixed, name])}?)"
    elsewhere = [t for t in tables if t != table and name in tables[t]]
    return f" (did you mean {dotted(elsewhere[0], name)}?)" if elsewhere else ""


def scene_from_dict(
    data: dict[str, Any], source: str = "<dict>", overrides: dict[str, Any] | None = None
) -> Scene:
    """Validate scene data (as read from TOML), after applying dotted-key ``overrides``."""
    if not isinstance(data, dict):
        raise SceneError(f"{source}: expected a table of scene keys, got {show_value(data)}")
    if overrides is not None and not isinstance(overrides, Mapping):
        raise SceneError(f"{source}: overrides must be a dict of dotted keys to values, e.g. "
                         f"{{'fluid.correction': 0.001}}, got {type(overrides).__name__}")
    data = copy.deepcopy(data)
    data.setdefault("fluid", {})
    for key, value in (overrides or {}).items():
        if not isinstance(key, str) or not key:
            raise SceneError(f"{source}: override key {key!r}: expected a dotted key string")
        value = _plain(value)
        _apply_override(
            data, key, parse_override_value(value) if isinstance(value, str) else value, source
        )
    try:
        scene = Scene.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        raise SceneError(validation_message(source, errors, _SHAPE_MODELS, _key_hint)) from None
    scene._source = source
    return scene


def _plain(value: Any) -> Any:
    """An override value with numpy scalars and arrays as Python ones: np.int64(3) and
    np.True_ were refused ("expected an integer, got np.int64(3)"; float64 is a float)."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def load_scene(path: str | Path, overrides: dict[str, Any] | None = None) -> Scene:
    """Read and validate a TOML scene file; ``overrides`` maps dotted keys to values."""
    source = str(path)
    # open() takes an int as a file descriptor: load_scene(0) read stdin, load_scene(1)
    # closed stdout; None and bytes raised TypeError.
    if not isinstance(path, (str, os.PathLike)):
        raise SceneError(f"load_scene: expected the path of a scene file (str or Path), got "
                         f"{type(path).__name__}")
    if tomllib is None:  # pragma: no cover - Python 3.10 without tomli
        raise SceneError(f"{source}: reading TOML needs Python >= 3.11 or the 'tomli' package")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise SceneError(f"{source}: file not found") from None
    except IsADirectoryError:
        raise SceneError(f"{source}: is a directory, expected a .toml file") from None
    except OSError as exc:
        raise SceneError(f"{source}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise SceneError(f"{source}: invalid TOML: the file is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{source}: invalid TOML: {exc}") from None
    data.setdefault("name", Path(path).stem)
    _mesh_paths_from(Path(path).parent, data)
    return scene_from_dict(data, source=source, overrides=overrides)


def _mesh_paths_from(folder: Path, data: dict) -> None:
    """A scene file's relative mesh paths are from the file's folder (in place)."""
    for listed in _SHAPE_LISTS:
        table, name = listed.split(".")
        shapes = data.get(table, {}).get(name) if isinstance(data.get(table), dict) else None
        for shape in shapes if isinstance(shapes, list) else ():
            if isinstance(shape, dict) and shape.get("type") == "mesh":
                path = shape.get("path")
                if isinstance(path, str) and path and not os.path.isabs(path):
                    shape["path"] = os.path.join(os.path.abspath(folder), path)


def _builtin_dirs() -> list[Any]:
    dirs = []
    try:
        dirs.append(resources.files(__package__ or "vesph") / "scenes")
    except (ModuleNotFoundError, TypeError):
        pass
    dirs.append(Path(__file__).resolve().parents[2] / "scenes")
    return [d for d in dirs if d.is_dir()]


def list_builtin_scenes() -> list[str]:
    """Names of the scenes shipped with vesph (``sphere``, ``dam_break``, ...)."""
    for d in _builtin_dirs():
        names = sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml"))
        if names:
            return names
    return []


def builtin_scene_path(name: str = "sphere") -> Path:
    """Path of a shipped scene file, from the installed package or the source tree."""
    stem = name.removesuffix(".toml")
    for d in _builtin_dirs():
        candidate = d / f"{stem}.toml"
        if candidate.is_file():
            return Path(str(candidate))
    available = ", ".join(list_builtin_scenes()) or "none found"
    raise SceneError(f"unknown built-in scene '{name}' (available: {available})")
