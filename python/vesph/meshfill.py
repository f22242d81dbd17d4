"""Fluid shapes and obstacles from triangle meshes: reading a closed surface and finding the
lattice points inside it.

The file is read with trimesh (OBJ, STL, PLY, OFF, glTF/GLB; optional: ``pip install
trimesh``); vertices split at texture or normal seams are merged by position. Which lattice
points are inside is decided here, one vertical ray per lattice column: each triangle is
rasterised onto the columns under it with edge functions evaluated on vertices translated
to the column (Woop, Benthin and Wald 2013: bitwise antisymmetric, so the triangles sharing
an edge or a vertex agree on which side a column is) and ties broken by a fixed
perturbation of the column, so a column through an edge or a vertex crosses the surface
once there (watertight). A point is inside where the winding number of the crossings below
it is not zero (the union of overlapping parts, holes where an inner surface faces in), or,
for a file whose triangles are not consistently oriented, where their count is odd. A
lattice point within a small tolerance of a crossing above or below it is outside, as on
the other shapes' surfaces; one exactly on a vertical face is in or out by the tie rule.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

_CHUNK = 1 << 20  # (triangle, column) candidates per chunk, to bound memory (~150 B each)
_CACHE_SIZE = 4


class MeshFileError(ValueError):
    """The mesh file cannot be used as a shape (the message is one line)."""


@dataclass(frozen=True)
class MeshData:
    """A closed triangle mesh as read: vertices (V, 3) float64, faces (F, 3) int64, whether
    its triangles are consistently oriented, and the sum of its connected parts' absolute
    volumes (an upper bound of the volume inside it)."""

    vertices: np.ndarray
    faces: np.ndarray
    oriented: bool
    volume_bound: float


_MESHES: OrderedDict[tuple, MeshData] = OrderedDict()
_PLACED: OrderedDict[tuple, np.ndarray] = OrderedDict()


def _remember(cache: OrderedDict, key, value):
    cache[key] = value
    while len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return value


def read_mesh(path: str) -> MeshData:
    """The closed triangle mesh of a file; read once per file version (path, size,
    modification time) and process."""
    try:
        stat = os.stat(path)
    except FileNotFoundError:
        raise MeshFileError("file not found") from None
    except OSError as exc:
        raise MeshFileError(f"cannot read: {exc.strerror or exc}") from None
    if not os.path.isfile(path):
        raise MeshFileError("is not a file")
    key = (path, stat.st_size, stat.st_mtime_ns)
    if key in _MESHES:
        _MESHES.move_to_end(key)
        return _MESHES[key]
    try:
        import trimesh
    except ImportError:
        raise MeshFileError(
            "mesh shapes read their file with the trimesh package, which is not installed: "
            "pip install trimesh") from None
    try:
        mesh = trimesh.load_mesh(path)
        mesh.merge_vertices(merge_tex=True, merge_norm=True)  # seams of UVs and normals
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds; say which, in a line
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise MeshFileError(f"cannot read the mesh ({reason})") from None
    vertices = np.asarray(getattr(mesh, "vertices", ()), dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(mesh, "faces", ()), dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise MeshFileError("the file holds no triangles")
    if not np.isfinite(vertices).all():
        raise MeshFileError("the mesh has vertices that are not finite numbers")
    open_edges = _open_edges(faces)
    if open_edges:
        raise MeshFileError(
            f"the mesh is not a closed surface: {open_edges} of its edges border an odd number "
            f"of triangles (a shape needs a watertight mesh to have an inside)")
    data = MeshData(vertices, faces, _oriented(faces), _volume_bound(vertices, faces))
    return _remember(_MESHES, key, data)


_HASHES: OrderedDict[tuple, str] = OrderedDict()


def file_sha256(path: str) -> str:
    """The sha256 of a mesh file (kept per file version), which a run records so that a
    resume can tell the file it was made from."""
    stat = os.stat(path)
    key = (path, stat.st_size, stat.st_mtime_ns)
    if key not in _HASHES:
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        _remember(_HASHES, key, digest.hexdigest())
    return _HASHES[key]


def _edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The directed edges (a, b) of every triangle."""
    return (np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]]),
            np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]]))


def _open_edges(faces: np.ndarray) -> int:
    """Edges (vertex pairs) that border an odd number of triangles."""
    a, b = _edges(faces)
    n = int(faces.max()) + 1
    _, counts = np.unique(np.minimum(a, b) * n + np.maximum(a, b), return_counts=True)
    return int(np.count_nonzero(counts % 2))


def _oriented(faces: np.ndarray) -> bool:
    """Every edge is run as often one way as the other (consistent winding)."""
    a, b = _edges(faces)
    n = int(faces.max()) + 1
    return bool(np.array_equal(np.sort(a * n + b), np.sort(b * n + a)))


def _volume_bound(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Sum over the connected parts of |the volume their surface encloses|."""
    label = np.arange(len(vertices))
    while True:  # connected components by label propagation with pointer jumping
        low = label[faces].min(axis=1)
        new = label.copy()
        np.minimum.at(new, faces.ravel(), np.repeat(low, 3))
        new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    tri = vertices[faces]
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    _, part = np.unique(label[faces[:, 0]], return_inverse=True)
    return float(np.abs(np.bincount(part, weights=signed)).sum())


def rotation(degrees: tuple[float, float, float]) -> np.ndarray:
    """Rotation matrix of the angles (degrees) about x, then y, then z (fixed axes)."""
    ax, ay, az = (math.radians(d) for d in degrees)
    cx, sx, cy, sy, cz, sz = (math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay),
                              math.cos(az), math.sin(az))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def placed_triangles(vertices: np.ndarray, faces: np.ndarray, scale, rotate,
                     translate) -> np.ndarray:
    """Triangles (F, 3, 3) float64 of the mesh scaled (per axis), then rotated, then moved."""
    placed = (vertices * np.asarray(scale, dtype=np.float64)) @ rotation(rotate).T
    return (placed + np.asarray(translate, dtype=np.float64))[faces]


def placed(path: str, scale, rotate, translate) -> np.ndarray:
    """placed_triangles of a mesh file (kept for the last few placements)."""
    stat = os.stat(path)
    key = (path, stat.st_size, stat.st_mtime_ns, tuple(scale), tuple(rotate), tuple(translate))
    if key in _PLACED:
        _PLACED.move_to_end(key)
        return _PLACED[key]
    data = read_mesh(path)
    return _remember(_PLACED, key, placed_triangles(data.vertices, data.faces, scale, rotate,
                                                    translate))


def _ties(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The sign of the edge function of edge u -> v at a column exactly on its line: that of
    the column perturbed by (e, e^2), e -> 0 (the edge function is affine in the column,
    d/dx = -(v - u)_y, d/dy = (v - u)_x); antisymmetric in u, v."""
    dx, dy = v[:, 0] - u[:, 0], v[:, 1] - u[:, 1]
    return np.where(dy != 0, -np.sign(dy), np.sign(dx))


def fill_mesh(triangles: np.ndarray, lo: np.ndarray, dp: float, n: np.ndarray, tol: float,
              oriented: bool = True) -> tuple[np.ndarray, int]:
    """(integer lattice points (K, 3), x fastest, then y, then z, inside a closed surface:
    point (i, j, k) at lo + ((i, j, k) + 1/2) dp, 0 <= index < n per axis; the number of
    columns whose crossings do not close, which hold no point).

    Inside: a non-zero winding number of the crossings below (``oriented``: the triangles'
    winding is consistent), else an odd number of them. A point within ``tol`` (m) of a
    crossing above or below it is outside.
    """
    tri = triangles
    tx, ty, tz = tri[:, :, 0], tri[:, :, 1], tri[:, :, 2]
    area2 = (tx[:, 1] - tx[:, 0]) * (ty[:, 2] - ty[:, 0]) - (ty[:, 1] - ty[:, 0]) * (
        tx[:, 2] - tx[:, 0])
    # Columns under each triangle's box, one more on each side: a column on the box's edge
    # is the edge functions' to decide, not this rounding's.
    first = np.ceil((tri[:, :, :2].min(axis=1) - lo[:2]) / dp - 0.5).astype(np.int64) - 1
    last = np.floor((tri[:, :, :2].max(axis=1) - lo[:2]) / dp - 0.5).astype(np.int64) + 1
    first = np.maximum(first, 0)
    last = np.minimum(last, np.asarray(n[:2], dtype=np.int64) - 1)
    span = np.maximum(last - first + 1, 0)
    count = span[:, 0] * span[:, 1] * (area2 != 0)  # a triangle seen edge-on crosses nothing
    keep = np.nonzero(count)[0]
    tx, ty, tz, count, first, span = tx[keep], ty[keep], tz[keep], count[keep], first[keep], \
        span[keep]
    xy = tri[keep, :, :2]
    ties = np.stack([_ties(xy[:, 1], xy[:, 2]), _ties(xy[:, 2], xy[:, 0]),
                     _ties(xy[:, 0], xy[:, 1])], axis=1)  # edges opposite vertex 0, 1, 2
    ends = np.cumsum(count)
    begins = ends - count
    total = int(ends[-1]) if len(ends) else 0
    cols, zhit, signs = [], [], []
    for start in range(0, total, _CHUNK):  # candidates in chunks, across triangles
        c = np.arange(start, min(start + _CHUNK, total))
        t = np.searchsorted(ends, c, "right")
        offset = c - begins[t]
        ci = first[t, 0] + offset % span[t, 0]
        cj = first[t, 1] + offset // span[t, 0]
        x = tx[t] - (lo[0] + (ci + 0.5) * dp)[:, None]  # vertices from the column (K, 3)
        y = ty[t] - (lo[1] + (cj + 0.5) * dp)[:, None]
        e = np.stack([x[:, 1] * y[:, 2] - y[:, 1] * x[:, 2],
                      x[:, 2] * y[:, 0] - y[:, 2] * x[:, 0],
                      x[:, 0] * y[:, 1] - y[:, 0] * x[:, 1]], axis=1)
        side = np.where(e != 0, np.sign(e), ties[t])
        up = (side > 0).all(axis=1)  # counter-clockwise seen from above: the normal's z > 0
        hit = up | (side < 0).all(axis=1)
        e, t = e[hit], t[hit]
        weight = e.sum(axis=1)
        z = np.where(weight != 0, (e * tz[t]).sum(axis=1) / np.where(weight != 0, weight, 1.0),
                     tz[t].mean(axis=1))
        cols.append(ci[hit] + n[0] * cj[hit])
        zhit.append(z)
        signs.append(np.where(up[hit], -1, 1))  # up: leaving an outward-facing surface
    if not cols:
        return np.zeros((0, 3), dtype=np.int64), 0
    col, z, sign = np.concatenate(cols), np.concatenate(zhit), np.concatenate(signs)
    order = np.lexsort((z, col))
    col, z, sign = col[order], z[order], sign[order]
    _, start, crossings = np.unique(col, return_index=True, return_counts=True)
    rank = np.arange(len(col)) - np.repeat(start, crossings)  # its number in its column
    if oriented:
        total_before = np.repeat(np.cumsum(sign)[start] - sign[start], crossings)
        after = np.cumsum(sign) - total_before  # winding number above the crossing
    else:
        after = (rank + 1) % 2  # parity
    closes = np.repeat(after[start + crossings - 1] == 0, crossings)
    bad = int(np.count_nonzero(~closes[start]))
    before = np.where(rank > 0, np.roll(after, 1), 0)
    enter = closes & (before == 0) & (after != 0)
    leave = closes & (before != 0) & (after == 0)
    z_in, z_out, col = z[enter], z[leave], col[enter]  # (they alternate in each column)
    # Lattice heights strictly between z_in + tol and z_out - tol.
    k_first = np.floor((z_in + tol - lo[2]) / dp - 0.5).astype(np.int64) + 1
    k_last = np.ceil((z_out - tol - lo[2]) / dp - 0.5).astype(np.int64) - 1
    k_first += lo[2] + (k_first + 0.5) * dp <= z_in + tol  # (rounding of the division)
    k_last -= lo[2] + (k_last + 0.5) * dp >= z_out - tol
    k_first, k_last = np.maximum(k_first, 0), np.minimum(k_last, int(n[2]) - 1)
    runs = np.maximum(k_last - k_first + 1, 0)
    points = int(runs.sum())
    col_of = np.repeat(col, runs)
    k = np.repeat(k_first, runs) + np.arange(points) - np.repeat(np.cumsum(runs) - runs, runs)
    ijk = np.stack([col_of % n[0], col_of // n[0], k], axis=1).astype(np.int64)
    return ijk[np.lexsort((ijk[:, 0], ijk[:, 1], ijk[:, 2]))], bad
