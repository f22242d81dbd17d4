"""Pinhole camera (z up) and the automatic framing of a box."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vesph.errors import VesphError


@dataclass
class Camera:
    """A look-at camera: ``position`` looks at ``target``; ``fov`` is vertical, degrees."""

    position: np.ndarray
    target: np.ndarray
    fov: float = 40.0
    near: float = 0.01
    far: float = 100.0
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=np.float64).reshape(3)
        self.target = np.asarray(self.target, dtype=np.float64).reshape(3)
        if not (np.isfinite(self.position).all() and np.isfinite(self.target).all()):
            raise VesphError(f"camera position and target must be finite, got "
                             f"{self.position.tolist()} and {self.target.tolist()}")
        if np.linalg.norm(self.target - self.position) == 0.0:
            raise VesphError("camera position and target coincide")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) unit vectors in world space."""
        fwd = self.target - self.position
        fwd /= np.linalg.norm(fwd)
        up = np.asarray(self.up, dtype=np.float64)
        if abs(np.dot(fwd, up)) > 0.999:  # looking straight up or down
            up = np.array([0.0, 1.0, 0.0])
        right = np.cross(fwd, up)
        right /= np.linalg.norm(right)
        return right, np.cross(right, fwd), fwd

    def view(self) -> np.ndarray:
        """World -> eye matrix (4x4, row-major; the eye looks down -z)."""
        right, up, fwd = self.basis()
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = right, up, -fwd
        m[:3, 3] = -m[:3, :3] @ self.position
        return m

    def view_to_world(self) -> np.ndarray:
        """Eye -> world rotation (3x3)."""
        return self.view()[:3, :3].T

    def projection(self, aspect: float) -> np.ndarray:
        """OpenGL perspective matrix (4x4, row-major), clip z in [-w, w]."""
        f = 1.0 / math.tan(math.radians(self.fov) / 2.0)
        n, fa = self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0], m[1, 1] = f / aspect, f
        m[2, 2], m[2, 3] = (fa + n) / (n - fa), 2.0 * fa * n / (n - fa)
        m[3, 2] = -1.0
        return m

    def fit_clip_planes(self, points: np.ndarray) -> None:
        """Set near/far so that ``points`` (M, 3) lie well inside the depth range."""
        _, _, fwd = self.basis()
        depth = (np.asarray(points, dtype=np.float64) - self.position) @ fwd
        far = max(float(depth.max()) * 1.5, 1e-3)
        self.far = far
        self.near = max(float(depth.min()) * 0.5, far * 1e-4)


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 8 corners of an axis-aligned box, (8, 3)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])


def auto_camera(
    lo: np.ndarray,
    hi: np.ndarray,
    aspect: float,
    fov: float = 40.0,
    azimuth: float = -35.0,
    elevation: float = 28.0,
    fill: float = 0.92,
    target: np.ndarray | None = None,
) -> Camera:
    """Camera on a raised front-side view of the box [lo, hi], as close as keeps it in view.

    azimuth 0 looks along +y (the camera stands on the -y side), positive turns it
    towards +x; elevation is above the horizontal. The distance is the smallest at which
    every corner projects inside ``fill`` of the view.
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    center = (lo + hi) / 2.0 if target is None else np.asarray(target, dtype=np.float64)
    az, el = math.radians(azimuth), math.radians(elevation)
    fwd = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), -math.sin(el)])
    cam = Camera(center - fwd, center, fov=fov)
    right, up, fwd = cam.basis()
    tan_y = math.tan(math.radians(fov) / 2.0) * fill
    tan_x = tan_y * aspect
    rel = box_corners(lo, hi) - center
    x, y, z = rel @ right, rel @ up, rel @ fwd
    # A corner at depth dist + z projects inside when |x| <= tan_x (dist + z), same for y.
    dist = float(np.max(np.maximum(np.abs(x) / tan_x, np.abs(y) / tan_y) - z))
    dist = max(dist, 1e-6 + float(np.max(np.linalg.norm(rel, axis=1))) * 0.1)
    cam.position = center - fwd * dist
    cam.fit_clip_planes(box_corners(lo, hi))
    return cam
