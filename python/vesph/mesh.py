"""Surface meshes of the fluid frames (``vesph mesh RUN_DIR``), through splashsurf.

Marching cubes on the SPH-interpolated colour field, with splashsurf's weighted Laplacian
smoothing (Loeschner, Boettcher, Jeske and Bender 2023), via the optional ``pysplashsurf``
package (pip install pysplashsurf). Meshes go to ``RUN_DIR/mesh/surface_%06d.ply``
(binary PLY: vertex x y z nx ny nz, triangle faces) or ``.obj``, atomically.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vesph.errors import VesphError
from vesph.io import (atomic_open, probe_output_dir, read_frame, read_run, remove_temp_files,
                      remove_unwritten)

MESH_FORMATS = ("ply", "obj")


@dataclass
class MeshSettings:
    """Tunables of the reconstruction, lengths in units of the particle radius r.

    r is the radius of a sphere with the particle's volume, dp (3 / (4 pi))^(1/3).
    """

    smoothing_length: float = 2.0  # SPH smoothing length of the colour field, in r
    cube_size: float = 0.75  # marching-cubes voxel edge, in r
    iso_threshold: float = 0.6  # iso value of the normalised colour field
    smoothing_iterations: int = 25  # weighted Laplacian mesh smoothing steps (0 = off)

    def __post_init__(self) -> None:
        for name, value in (("smoothing length", self.smoothing_length),
                            ("cube size", self.cube_size), ("iso threshold", self.iso_threshold)):
            if not 0.0 < value < math.inf:  # NaN fails too
                raise VesphError(f"mesh {name} must be a finite number > 0, got {value}")
        if self.smoothing_iterations < 0:
            raise VesphError(
                f"mesh smoothing iterations must be >= 0, got {self.smoothing_iterations}")


def _splashsurf():
    try:
        import pysplashsurf
    except ImportError as e:
        raise VesphError(
            f"surface meshes need pysplashsurf ({e}); pip install pysplashsurf"
        ) from None
    return pysplashsurf


def reconstruct_surface(positions, dp: float, settings: MeshSettings | None = None):
    """(vertices (V, 3) float32, normals (V, 3) float32, triangles (T, 3) int32)."""
    s = settings or MeshSettings()
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    pos = pos[np.isfinite(pos).all(axis=1)]
    if len(pos) == 0:
        return (
            np.zeros((0, 3), np.float32),
            np.zeros((0, 3), np.float32),
            np.zeros((0, 3), np.int32),
        )
    radius = dp * (3.0 / (4.0 * math.pi)) ** (1.0 / 3.0)
    mesh, _ = _splashsurf().reconstruction_pipeline(
        pos,
        particle_radius=radius,
        smoothing_length=s.smoothing_length,
        cube_size=s.cube_size,
        iso_surface_threshold=s.iso_threshold,
        mesh_smoothing_iters=s.smoothing_iterations or None,
        mesh_smoothing_weights=True,
        compute_normals=True,
    )
    vertices = np.asarray(mesh.mesh.vertices, dtype=np.float32)
    triangles = np.asarray(mesh.mesh.triangles, dtype=np.int64).astype(np.int32)
    normals = np.asarray(mesh.point_attributes.get("normals", np.zeros_like(vertices)), np.float32)
    return vertices, normals, triangles


def write_mesh(path, vertices, normals, triangles) -> Path:
    """Write a triangle mesh atomically as binary PLY or OBJ (by suffix)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in MESH_FORMATS:
        raise VesphError(f"{path}: unknown mesh format {fmt!r} (expected ply or obj)")
    v, n = np.asarray(vertices, "<f4"), np.asarray(normals, "<f4")
    t = np.asarray(triangles, "<i4")
    with atomic_open(path) as f:
        if fmt == "ply":
            f.write(
                (
                    f"ply\nformat binary_little_endian 1.0\ncomment written by vesph\n"
                    f"element vertex {len(v)}\nproperty float x\nproperty float y\n"
                    f"property float z\nproperty float nx\nproperty float ny\nproperty float nz\n"
                    f"element face {len(t)}\nproperty list uchar int vertex_indices\n"
                    f"end_header\n"
                ).encode("ascii")
            )
            f.write(np.ascontiguousarray(np.hstack([v, n])).tobytes())
            faces = np.empty(len(t), dtype=[("n", "u1"), ("i", "<i4", (3,))])
            faces["n"], faces["i"] = 3, t
            f.write(faces.tobytes())
        else:
            lines = ["# written by vesph"]
            lines += [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in v]
            lines += [f"vn {x:.5g} {y:.5g} {z:.5g}" for x, y, z in n]
            lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in t + 1]
            f.write(("\n".join(lines) + "\n").encode("ascii"))
    return path


def mesh_run(
    run_dir,
    out_dir=None,
    frame: int | None = None,
    fmt: str = "ply",
    settings: MeshSettings | None = None,
    progress: bool = True,
) -> list[Path]:
    """Surface meshes of a run's fluid frames (all, or the one with index ``frame``)."""
    if fmt not in MESH_FORMATS:
        raise VesphError(f"unknown mesh format {fmt!r} (expected ply or obj)")
    _splashsurf()
    info = read_run(run_dir)
    entries = info.select(frame)
    out = Path(out_dir) if out_dir is not None else info.run_dir / "mesh"
    probe_output_dir(out)
    remove_temp_files(out, r"surface_\d+\.(ply|obj)")  # what a killed mesh run left
    written = []
    dp = info.dp
    iterator = entries
    if progress and len(entries) > 1:
        from rich.progress import track

        iterator = track(entries, description="mesh")
    for entry in iterator:
        data = read_frame(entry.file)
        if dp is None:
            from vesph.render.run import estimate_spacing

            dp = estimate_spacing(data.positions)
        v, n, t = reconstruct_surface(data.positions, dp, settings)
        written.append(write_mesh(out / f"surface_{entry.index:06d}.{fmt}", v, n, t))
    if frame is None:  # a whole run: no meshes of an earlier, longer one stay mixed in
        remove_unwritten(out, rf"surface_\d{{6,}}\.{fmt}", written)
    return written


def add_mesh_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add RUN_DIR and the mesh options to ``parser`` (the ``vesph mesh`` sub-command)."""
    d = MeshSettings()
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run directory written by vesph run")
    parser.add_argument("--out", metavar="DIR", help="output folder (default RUN_DIR/mesh)")
    parser.add_argument(
        "--frame", type=int, metavar="N", help="only frame N (negative: from the end)"
    )
    parser.add_argument("--format", choices=MESH_FORMATS, default="ply", help="mesh file format")
    parser.add_argument(
        "--cube-size",
        type=float,
        default=d.cube_size,
        help=f"marching-cubes voxel, in particle radii (default {d.cube_size:g})",
    )
    parser.add_argument(
        "--smoothing-length",
        type=float,
        default=d.smoothing_length,
        help=f"colour-field smoothing length, in radii (default {d.smoothing_length:g})",
    )
    parser.add_argument(
        "--iso",
        type=float,
        default=d.iso_threshold,
        help=f"iso-surface threshold (default {d.iso_threshold:g})",
    )
    parser.add_argument(
        "--smoothing-iterations",
        type=int,
        default=d.smoothing_iterations,
        help=f"mesh smoothing steps (default {d.smoothing_iterations})",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def run_mesh_cli(args: argparse.Namespace) -> int:
    """Run ``vesph mesh`` from parsed arguments; returns 0 (VesphError on bad input)."""
    settings = MeshSettings(
        args.smoothing_length, args.cube_size, args.iso, args.smoothing_iterations
    )
    written = mesh_run(
        args.run_dir, args.out, args.frame, args.format, settings, progress=not args.no_progress
    )
    print(f"wrote {len(written)} mesh{'es' if len(written) != 1 else ''} to {written[0].parent}")
    return 0
