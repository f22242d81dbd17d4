"""A solid shape's volume, centre of mass and inertia (a floating obstacle's mass
properties, scene.Floating): closed forms for the sphere and the box, the exact integrals
over the tetrahedra of a closed triangle surface for the tetrahedron and the mesh."""

from __future__ import annotations

import numpy as np


def solid_properties(shape) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume (m^3), centre of mass (3,), inertia tensor (3, 3) about it at unit density
    (m^5)) of the solid shape (scene.Sphere, Box, Tetrahedron or Mesh)."""
    kind = shape.type
    if kind == "sphere":
        r = float(shape.radius)
        volume = 4.0 / 3.0 * np.pi * r**3
        return volume, np.asarray(shape.center, np.float64), np.eye(3) * (0.4 * volume * r**2)
    if kind == "box":
        lo, hi = np.asarray(shape.min, np.float64), np.asarray(shape.max, np.float64)
        size = hi - lo
        volume = float(np.prod(size))
        sq = size**2
        inertia = np.diag([sq[1] + sq[2], sq[0] + sq[2], sq[0] + sq[1]]) * (volume / 12.0)
        return volume, (lo + hi) / 2.0, inertia
    if kind == "tetrahedron":
        v = np.asarray(shape.vertices, np.float64)
        faces = v[[[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]]
        return polyhedron_properties(faces)
    if kind == "mesh":
        return polyhedron_properties(np.asarray(shape.triangles, np.float64))
    raise ValueError(f"no mass properties for a {kind}")


def polyhedron_properties(triangles: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume, centre of mass, inertia about it at unit density) of the solid a closed
    triangle surface (F, 3, 3) bounds (either winding): the sum over the tetrahedra from a
    point o to each triangle (a, b, c) of their signed volumes v = det(a, b, c) / 6, first
    moments v (a + b + c) / 4 and second moments v / 20 (a a^T + b b^T + c c^T + s s^T),
    s = a + b + c (positions from o), then I = tr(C) 1 - C of the second moment C about
    the centre."""
    t = np.asarray(triangles, np.float64)
    origin = t.reshape(-1, 3).mean(axis=0)  # (near the solid: less cancellation)
    a, b, c = (t[:, k] - origin for k in range(3))
    v = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    volume = float(v.sum())
    if volume < 0.0:  # inward normals
        v, volume = -v, -volume
    if not volume > 0.0:
        raise ValueError("the surface encloses no volume")
    s = a + b + c
    first = (v[:, None] * s).sum(axis=0) / 4.0
    second = sum(np.einsum("i,ij,ik->jk", v, x, x) for x in (a, b, c, s)) / 20.0
    centre = first / volume
    second_c = second - volume * np.outer(centre, centre)
    inertia = np.trace(second_c) * np.eye(3) - second_c
    return volume, centre + origin, inertia
