"""Fluid shapes from triangle meshes (type = "mesh"): the lattice points inside a closed
surface against the analytic shapes, against an independent inside test (the winding
number), and the file's errors as one line naming the key."""

import collections
import os
import subprocess
import sys

import numpy as np
import pytest

from vesph.errors import SceneError
from vesph.initial import build_initial_state, estimate_counts
from vesph.meshfill import fill_mesh, placed_triangles
from vesph.scene import load_scene, scene_from_dict

trimesh = pytest.importorskip("trimesh")


def scene(*shapes, dp=0.01, box=0.6):
    return scene_from_dict({"simulation": {"dp": dp}, "domain": {"max": [box] * 3},
                            "fluid": {"correction": 0.0, "shapes": list(shapes)}})


def fluid(*shapes, dp=0.01):
    return build_initial_state(scene(*shapes, dp=dp)).fluid_positions


def box_file(tmp_path, name, extents, at=(0.0, 0.0, 0.0)):
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(at)
    path = tmp_path / name
    mesh.export(path)
    return str(path)


def winding_number(triangles, points):
    """Generalised winding number of a closed surface about each point (the solid angle of
    each triangle, van Oosterom and Strackee 1983): 1 inside, 0 outside."""
    total = np.zeros(len(points))
    for tri in triangles:
        a, b, c = tri[0] - points, tri[1] - points, tri[2] - points
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la)
        total += 2.0 * np.arctan2(num, den)
    return total / (4.0 * np.pi)


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply", "off", "glb"])
def test_a_box_mesh_fills_as_the_box(tmp_path, fmt):
    """Every format trimesh reads; the square faces' diagonals (x = y on the top and bottom
    faces) pass exactly through lattice columns, which must cross the surface once there."""
    path = box_file(tmp_path, f"box.{fmt}", (0.2, 0.2, 0.25), at=(0.2, 0.2, 0.2))
    expected = fluid({"type": "box", "min": [0.1, 0.1, 0.075], "max": [0.3, 0.3, 0.325]})
    got = fluid({"type": "mesh", "path": path})
    assert len(expected) == 20 * 20 * 24
    np.testing.assert_array_equal(got, expected)  # the same points, in the same order


def test_scale_rotate_translate(tmp_path):
    """A unit cube scaled per axis, turned 90 degrees about x (y -> z) and moved is the box."""
    path = box_file(tmp_path, "cube.obj", (1.0, 1.0, 1.0))
    got = fluid({"type": "mesh", "path": path, "scale": [0.3, 0.2, 0.1],
                 "rotate": [90.0, 0.0, 0.0], "translate": [0.3, 0.303, 0.2]})
    expected = fluid({"type": "box", "min": [0.15, 0.253, 0.1], "max": [0.45, 0.353, 0.3]})
    np.testing.assert_array_equal(got, expected)
    one = fluid({"type": "mesh", "path": path, "scale": 0.2, "translate": [0.3, 0.3, 0.3]})
    np.testing.assert_array_equal(
        one, fluid({"type": "box", "min": [0.2, 0.2, 0.2], "max": [0.4, 0.4, 0.4]}))


@pytest.mark.parametrize("seed", range(3))
def test_a_torus_against_the_winding_number(tmp_path, seed):
    """A non-convex surface (a hole and a saddle), turned at random: the points filled are
    exactly those whose winding number is 1, an independent inside test."""
    torus = trimesh.creation.torus(major_radius=0.12, minor_radius=0.05, major_sections=18,
                                   minor_sections=10)
    path = tmp_path / "torus.ply"
    torus.export(path)
    rotate = np.random.default_rng(seed).uniform(0.0, 360.0, 3).tolist() if seed else [0, 0, 0]
    shape = {"type": "mesh", "path": str(path), "rotate": rotate, "translate": [0.2, 0.2, 0.2]}
    sc = scene(shape, dp=0.01, box=0.4)
    state = build_initial_state(sc)
    n = 40
    grid = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    points = (grid + 0.5) * 0.01
    w = winding_number(sc.fluid.shapes[0].triangles, points)
    assert not np.any((np.abs(w) > 0.02) & (np.abs(w) < 0.98))  # no point on the surface
    inside = points[np.abs(w) > 0.5]
    got = state.fluid_positions.astype(np.float64)
    assert len(got) == len(inside) > 4000
    order = np.lexsort((inside[:, 0], inside[:, 1], inside[:, 2]))
    np.testing.assert_allclose(got, inside[order], atol=1e-6)


def test_columns_through_vertices(tmp_path):
    """An octahedron whose six vertices lie on lattice columns and points: columns through a
    vertex cross the surface once there; the fill is |x| + |y| + |z| < r."""
    r, c = 0.105, np.array([0.305, 0.305, 0.305])  # lattice points: 0.005 + 0.01 i
    verts = np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0], [0, 0, r], [0, 0, -r]])
    faces = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5],
             [0, 3, 5]]
    path = tmp_path / "octahedron.stl"
    trimesh.Trimesh(verts + c, faces).export(path)
    got = fluid({"type": "mesh", "path": str(path)}).astype(np.float64)
    n = 60
    grid = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    points = (grid + 0.5) * 0.01
    l1 = np.abs(points - c).sum(axis=1)
    assert np.all(np.abs(got - c).sum(axis=1) < r + 1e-12)  # none outside
    inside = points[l1 < r - 1e-9]
    # The points on the faces (|x| + |y| + |z| = r within rounding) are the surface: out,
    # as on every shape, or in where the rounding of the crossing puts them inside.
    on = np.count_nonzero(np.abs(l1 - r) <= 1e-9)
    assert len(inside) <= len(got) <= len(inside) + on
    def index(p):
        return {tuple(i) for i in np.rint(p / 0.01 - 0.5).astype(int)}

    assert index(inside) <= index(got)


def test_a_sphere_mesh_and_the_counts(tmp_path):
    """An icosphere: its particles lie inside the sphere it is inscribed in, their number is
    its volume over dp^3 (to 1%), and estimate_counts (the memory check's) says so too."""
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
    path = tmp_path / "ball.obj"
    ball.export(path)
    sc = scene({"type": "mesh", "path": str(path), "translate": [0.3, 0.3, 0.3]}, dp=0.005)
    state = build_initial_state(sc)
    assert np.all(np.linalg.norm(state.fluid_positions - 0.3, axis=1) < 0.2)
    assert state.fluid_count == pytest.approx(ball.volume / 0.005**3, rel=0.01)
    assert estimate_counts(sc)[0] == pytest.approx(state.fluid_count, rel=0.01)


def test_fill_clips_to_the_lattice():
    """The part of a surface beyond the lattice's extent is cut off, as the other shapes'."""
    cube = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    tri = placed_triangles(cube.vertices, cube.faces, (1, 1, 1), (0, 0, 0), (0.05, 0.05, 0.1))
    ijk = fill_mesh(tri, np.zeros(3), 0.01, np.array([10, 10, 10]), 1e-9)
    assert len(ijk) == 10 * 10 * 10  # x, y in [-0.05, 0.15] and z in [0, 0.2] cover it all
    assert ijk.min() == 0 and ijk.max() == 9


def test_paths_relative_to_the_scene_file(tmp_path, monkeypatch):
    folder = tmp_path / "project"
    (folder / "meshes").mkdir(parents=True)
    box_file(folder / "meshes", "b.stl", (0.2, 0.2, 0.2), at=(0.3, 0.3, 0.3))
    (folder / "s.toml").write_text(
        '[[fluid.shapes]]\ntype = "mesh"\npath = "meshes/b.stl"\n')
    monkeypatch.chdir(tmp_path)  # not the scene's folder
    sc = load_scene(folder / "s.toml")
    assert sc.fluid.shapes[0].path == str(folder / "meshes" / "b.stl")  # stored absolute
    again = scene_from_dict(sc.to_dict())  # (run.json, checkpoints: any folder)
    np.testing.assert_array_equal(build_initial_state(again).fluid_positions,
                                  build_initial_state(sc).fluid_positions)
    # --set / a dict: from the current folder.
    box_file(tmp_path, "other.stl", (0.1, 0.1, 0.1), at=(0.3, 0.3, 0.3))
    moved = load_scene(folder / "s.toml", overrides={"fluid.shapes.0.path": "other.stl"})
    assert moved.fluid.shapes[0].path == str(tmp_path / "other.stl")


def test_a_changed_file_is_read_again(tmp_path):
    path = box_file(tmp_path, "b.stl", (0.1, 0.1, 0.1), at=(0.3, 0.3, 0.3))
    assert len(fluid({"type": "mesh", "path": path})) == 1000
    box_file(tmp_path, "b.stl", (0.2, 0.2, 0.2), at=(0.3, 0.3, 0.3))
    os.utime(path, ns=(1, 1))  # (even within the file system's time resolution)
    assert len(fluid({"type": "mesh", "path": path})) == 8000


def test_errors_name_the_key(tmp_path, monkeypatch):
    def refused(shape, match):
        with pytest.raises(SceneError, match=match):
            scene(shape)

    refused({"type": "mesh", "path": str(tmp_path / "none.obj")},
            r"fluid\.shapes\.0\.path: file not found, got .*none\.obj")
    refused({"type": "mesh", "path": str(tmp_path)}, r"fluid\.shapes\.0\.path: is not a file")
    refused({"type": "mesh", "path": ""}, r"fluid\.shapes\.0\.path: expected the path of a mesh")
    refused({"type": "mesh"}, r"fluid\.shapes\.0\.path: missing required key")
    garbage = tmp_path / "junk.stl"
    garbage.write_bytes(b"\x00\x01not a mesh" * 3)
    refused({"type": "mesh", "path": str(garbage)}, r"fluid\.shapes\.0\.path: (cannot read the "
            r"mesh|the file holds no triangles)")
    unknown = tmp_path / "mesh.xyz1"
    unknown.write_text("1 2 3\n")
    refused({"type": "mesh", "path": str(unknown)}, r"fluid\.shapes\.0\.path: cannot read")
    cube = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    cube.apply_translation((0.3, 0.3, 0.3))
    open_box = trimesh.Trimesh(cube.vertices, cube.faces[1:], process=False)
    open_path = tmp_path / "open.ply"
    open_box.export(open_path)
    refused({"type": "mesh", "path": str(open_path)},
            r"fluid\.shapes\.0\.path: the mesh is not a closed surface: 3 of its edges")
    path = box_file(tmp_path, "b.stl", (0.1, 0.1, 0.1), at=(0.3, 0.3, 0.3))
    refused({"type": "mesh", "path": path, "scale": 0}, r"fluid\.shapes\.0\.scale: expected a "
            r"number > 0")
    refused({"type": "mesh", "path": path, "scale": [1, -1, 1]}, r"fluid\.shapes\.0\.scale")
    refused({"type": "mesh", "path": path, "translate": [1.0, 0.0, 0.0]},
            r"fluid\.shapes\.0: expected the mesh inside the domain box")
    refused({"type": "mesh", "path": path, "radius": 1.0}, r"unknown key 'fluid\.shapes\.0\."
            r"radius'")
    # Without trimesh: what to install, in one line.
    monkeypatch.setitem(sys.modules, "trimesh", None)
    monkeypatch.setattr("vesph.meshfill._CACHE", collections.OrderedDict())
    refused({"type": "mesh", "path": path}, r"fluid\.shapes\.0\.path: mesh shapes read their "
            r"file with the trimesh package, which is not installed: pip install trimesh")


def test_the_shipped_torus_runs(tmp_path):
    """vesph run of the shipped mesh scene by name (the installed package holds the mesh
    beside the scene): frames of a torus, a hole in the middle."""
    from vesph import io
    from vesph.scene import builtin_scene_path

    assert (builtin_scene_path("gel_torus").parent / "meshes" / "torus.obj").is_file()
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "vesph.cli", "run", "gel_torus", "--backend", "cpu", "--out",
         str(out), "--end-time", "0.02", "--set", "simulation.dp=0.02", "--quiet"],
        capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    frame = io.read_frame(out / "frames" / "fluid_000000.vtp")
    x = frame.positions.astype(np.float64)
    assert len(x) == pytest.approx(2 * np.pi**2 * 0.15 * 0.06**2 / 0.02**3, rel=0.1)
    centre = x.mean(axis=0)
    assert np.min(np.linalg.norm(x - centre, axis=1)) > 0.05  # the hole (radius 0.09)


def test_chunks_change_nothing(monkeypatch):
    """The (triangle, column) candidates are taken in chunks to bound memory: chunks of 7
    fill as one."""
    torus = trimesh.creation.torus(0.12, 0.05, major_sections=18, minor_sections=10)
    tri = placed_triangles(torus.vertices, torus.faces, (1, 1, 1), (20, 30, 40), (0.2, 0.2, 0.2))
    whole = fill_mesh(tri, np.zeros(3), 0.01, np.array([40, 40, 40]), 1e-9)
    monkeypatch.setattr("vesph.meshfill._CHUNK", 7)
    np.testing.assert_array_equal(fill_mesh(tri, np.zeros(3), 0.01, np.array([40, 40, 40]),
                                            1e-9), whole)
