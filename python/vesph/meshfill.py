"""Fluid shapes from triangle meshes: reading a closed surface and finding the lattice points
inside it.

The file is read with trimesh (OBJ, STL, PLY, OFF, glTF/GLB; optional: ``pip install
trimesh``). Which lattice points are inside is decided here, by the parity of a vertical
ray's crossings of the surface, one ray per lattice column: each triangle is rasterised
onto the columns below it with edge functions evaluated the same way for the two
triangles that share an edge (its endpoints in a fixed order) and ties broken by a fixed
perturbation of the column, so a column through an edge or a vertex crosses the surface
once there, not zero or two times (watertight, after Woop, Benthin and Wald 2013). A
lattice point within a small tolerance of a crossing above or below it is outside, as on
the other shapes' surfaces.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict

import numpy as np

_CACHE: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
_CACHE_SIZE = 4
_CHUNK = 1 << 22  # (triangle, column) candidates per chunk, to bound memory


class MeshFileError(ValueError):
    """The mesh file cannot be used as a fluid shape (the message is one line)."""


def read_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a closed triangle mesh file.

    Read once per file version (path, size, modification time) and process.
    """
    try:
        stat = os.stat(path)
    except FileNotFoundError:
        raise MeshFileError("file not found") from None
    except OSError as exc:
        raise MeshFileError(f"cannot read: {exc.strerror or exc}") from None
    if not os.path.isfile(path):
        raise MeshFileError("is not a file")
    key = (path, stat.st_size, stat.st_mtime_ns)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    try:
        import trimesh
    except ImportError:
        raise MeshFileError(
            "mesh shapes read their file with the trimesh package, which is not installed: "
            "pip install trimesh") from None
    try:
        mesh = trimesh.load_mesh(path)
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
            f"the mesh is not a closed surface: {open_edges} of its edges do not belong to "
            f"exactly two triangles (a fluid shape needs a watertight mesh to have an inside)")
    _CACHE[key] = (vertices, faces)
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return vertices, faces


def _open_edges(faces: np.ndarray) -> int:
    """Edges (vertex pairs) that are not shared by exactly two triangles."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.count_nonzero(counts != 2))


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


def enclosed_volume(triangles: np.ndarray) -> float:
    """Volume (m^3) inside a closed surface (the divergence theorem; either orientation)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    return abs(float(np.einsum("ij,ij->", a, np.cross(b, c)))) / 6.0


def _edge(u: np.ndarray, v: np.ndarray):
    """An edge's endpoints in a fixed (lexicographic xy) order, whichever triangle names it,
    so the two triangles sharing it evaluate it bit for bit alike: (ux, uy, dx, dy, flip,
    tie); flip = -1 where the triangle runs the edge the other way, tie = the sign of the
    edge function at a column exactly on it (the column perturbed by (e, e^2))."""
    swap = (u[:, 0] > v[:, 0]) | ((u[:, 0] == v[:, 0]) & (u[:, 1] > v[:, 1]))
    a = np.where(swap[:, None], v, u)
    b = np.where(swap[:, None], u, v)
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    tie = np.where(dy != 0, -np.sign(dy), np.sign(dx))
    return a[:, 0], a[:, 1], dx, dy, np.where(swap, -1.0, 1.0), tie


def fill_mesh(triangles: np.ndarray, lo: np.ndarray, dp: float, n: np.ndarray,
              tol: float) -> np.ndarray:
    """Integer lattice points (K, 3), x fastest, then y, then z, strictly inside a closed
    surface: point (i, j, k) at lo + ((i, j, k) + 1/2) dp, 0 <= index < n per axis.

    A point within ``tol`` (m) of a crossing above or below it is outside; a column whose
    crossings do not pair up (it grazes a vertical face within rounding) holds no point.
    """
    tri = triangles
    ax, ay = tri[:, 0, 0], tri[:, 0, 1]
    area2 = (tri[:, 1, 0] - ax) * (tri[:, 2, 1] - ay) - (tri[:, 1, 1] - ay) * (tri[:, 2, 0] - ax)
    lo_xy, hi_xy = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    first = np.ceil((lo_xy - lo[:2]) / dp - 0.5).astype(np.int64)
    last = np.floor((hi_xy - lo[:2]) / dp - 0.5).astype(np.int64)
    first = np.maximum(first, 0)
    last = np.minimum(last, np.asarray(n[:2], dtype=np.int64) - 1)
    span = np.maximum(last - first + 1, 0)
    count = span[:, 0] * span[:, 1] * (area2 != 0)  # a triangle seen edge-on crosses nothing
    keep = np.nonzero(count)[0]
    # Edges opposite vertex 0, 1, 2: (1, 2), (2, 0), (0, 1).
    edges = [_edge(tri[keep, m], tri[keep, o]) for m, o in ((1, 2), (2, 0), (0, 1))]
    zs = tri[keep, :, 2]
    count, first, span = count[keep], first[keep], span[keep]

    cols, zhit = [], []
    ends = np.cumsum(count)
    begins = ends - count  # each triangle's first candidate
    start = 0
    while start < len(keep):  # chunks of triangles holding at most _CHUNK candidates
        stop = max(int(np.searchsorted(ends, begins[start] + _CHUNK, "right")), start + 1)
        sel = np.arange(start, stop)
        t = np.repeat(sel, count[sel])
        offset = np.arange(len(t)) - np.repeat(begins[sel] - begins[start], count[sel])
        ci = first[t, 0] + offset % span[t, 0]
        cj = first[t, 1] + offset // span[t, 0]
        px = lo[0] + (ci + 0.5) * dp  # (the lattice's own coordinates)
        py = lo[1] + (cj + 0.5) * dp
        w = []
        inside_pos = np.ones(len(t), dtype=bool)
        inside_neg = np.ones(len(t), dtype=bool)
        for ux, uy, dx, dy, flip, tie in edges:
            value = dx[t] * (py - uy[t]) - dy[t] * (px - ux[t])
            side = np.where(value != 0, np.sign(value), tie[t]) * flip[t]
            inside_pos &= side > 0
            inside_neg &= side < 0
            w.append(value * flip[t])
        hit = inside_pos | inside_neg
        wa, wb, wc = (x[hit] for x in w)
        z = (wa * zs[t[hit], 0] + wb * zs[t[hit], 1] + wc * zs[t[hit], 2]) / (wa + wb + wc)
        cols.append(ci[hit] + n[0] * cj[hit])
        zhit.append(z)
        start = stop
    if not cols:
        return np.zeros((0, 3), dtype=np.int64)
    col, z = np.concatenate(cols), np.concatenate(zhit)
    order = np.lexsort((z, col))
    col, z = col[order], z[order]
    _, crossings = np.unique(col, return_counts=True)  # (col is sorted: counts in order)
    even = np.repeat(crossings % 2 == 0, crossings)
    col, z = col[even], z[even]
    z_in, z_out, col = z[0::2], z[1::2], col[0::2]
    # Lattice heights strictly between z_in + tol and z_out - tol.
    k_first = np.floor((z_in + tol - lo[2]) / dp - 0.5).astype(np.int64) + 1
    k_last = np.ceil((z_out - tol - lo[2]) / dp - 0.5).astype(np.int64) - 1
    k_first += lo[2] + (k_first + 0.5) * dp <= z_in + tol  # (rounding of the division)
    k_last -= lo[2] + (k_last + 0.5) * dp >= z_out - tol
    k_first, k_last = np.maximum(k_first, 0), np.minimum(k_last, int(n[2]) - 1)
    runs = np.maximum(k_last - k_first + 1, 0)
    total = int(runs.sum())
    col_of = np.repeat(col, runs)
    k = np.repeat(k_first, runs) + np.arange(total) - np.repeat(np.cumsum(runs) - runs, runs)
    ijk = np.stack([col_of % n[0], col_of // n[0], k], axis=1).astype(np.int64)
    return ijk[np.lexsort((ijk[:, 0], ijk[:, 1], ijk[:, 2]))]
