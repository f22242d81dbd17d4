"""Fluid shapes from triangle meshes (type = "mesh"): the lattice points inside a closed
surface against the analytic shapes, against an independent inside test (the winding
number), and the file's errors as one line naming the key."""

import collections
import json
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
    ijk, bad = fill_mesh(tri, np.zeros(3), 0.01, np.array([10, 10, 10]), 1e-9)
    assert bad == 0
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
            r"fluid\.shapes\.0\.path: the mesh is not a closed surface: 3 of its edges border an "
            r"odd number of triangles")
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
    monkeypatch.setattr("vesph.meshfill._MESHES", collections.OrderedDict())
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
    whole, _ = fill_mesh(tri, np.zeros(3), 0.01, np.array([40, 40, 40]), 1e-9)
    monkeypatch.setattr("vesph.meshfill._CHUNK", 7)
    chunked, _ = fill_mesh(tri, np.zeros(3), 0.01, np.array([40, 40, 40]), 1e-9)
    np.testing.assert_array_equal(chunked, whole)


def lattice(n=40, dp=0.01):
    grid = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return grid, (grid + 0.5) * dp


def on_the_surface(tri, points, eps=1e-9):
    """Points within eps of a triangle's plane and box (a superset of those on it), where
    the winding number's value is rounding's."""
    near = np.zeros(len(points), dtype=bool)
    for a, b, c in tri:
        lo, hi = np.minimum(np.minimum(a, b), c) - eps, np.maximum(np.maximum(a, b), c) + eps
        box = np.all((points >= lo) & (points <= hi), axis=1)
        normal = np.cross(b - a, c - a)
        normal /= np.linalg.norm(normal)
        near[box] |= np.abs((points[box] - a) @ normal) < eps
    return near


def assert_fill_is_the_winding_number(tri, n=40, dp=0.01, oriented=True):
    """fill_mesh's points are exactly those whose winding number is 1 (points on the
    surface, where either answer is right, left out of the comparison: few)."""
    ijk, bad = fill_mesh(tri, np.zeros(3), dp, np.array([n] * 3), 1e-7 * dp, oriented)
    grid, points = lattice(n, dp)
    w = np.abs(winding_number(tri, points))
    doubtful = (np.abs(w - 0.5) < 0.45) | on_the_surface(tri, points)
    assert np.count_nonzero(doubtful) < 0.05 * len(ijk)  # (vertical faces on columns)
    got = np.zeros(len(grid), dtype=bool)
    got[ijk[:, 0] * n * n + ijk[:, 1] * n + ijk[:, 2]] = True
    wrong = (got != (w > 0.5)) & ~doubtful
    assert not wrong.any(), f"{np.count_nonzero(wrong)} points, bad columns {bad}"
    return ijk, bad


@pytest.mark.parametrize("ulps", [0, 1, 3, 30])
def test_vertices_within_ulps_of_the_columns(ulps):
    """An icosphere, turned at random, with half its vertices moved onto lattice columns to
    within a few ulps (a mesh in round numbers lies there): no column lost or doubled."""
    rng = np.random.default_rng(ulps)
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    for _ in range(2):
        v = ball.vertices @ trimesh.transformations.random_rotation_matrix(
            rng.random(3))[:3, :3].T + 0.2
        snap = rng.random(len(v)) < 0.5
        for axis in (0, 1):
            column = (np.floor(v[snap, axis] / 0.01) + 0.5) * 0.01
            for _ in range(ulps):
                column = np.nextafter(column, rng.choice([-1.0, 1.0], len(column)))
            v[snap, axis] = column
        _, bad = assert_fill_is_the_winding_number(v[ball.faces], n=30)
        assert bad == 0


@pytest.mark.parametrize("x_mm", [285, 295, 305])
def test_a_mesh_in_millimetres(tmp_path, x_mm):
    """An octahedron written in whole millimetres, scaled by 0.001: its vertices, edges and
    faces lie on lattice columns and planes (x = 0.285 is the column (28 + 0.5) * 0.01 to one
    ulp): every plane of points is there (x = 0.285 held none)."""
    r, c = 50, np.array([x_mm, 303, 300])
    verts = np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0], [0, 0, r], [0, 0, -r]]) + c
    faces = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5],
             [0, 3, 5]]
    path = tmp_path / "octahedron.obj"
    path.write_text("".join(f"v {a} {b} {z}\n" for a, b, z in verts)
                    + "".join(f"f {a + 1} {b + 1} {z + 1}\n" for a, b, z in faces))
    x = fluid({"type": "mesh", "path": str(path), "scale": 0.001}).astype(np.float64)
    l1 = np.abs(x - c / 1000).sum(axis=1)
    assert np.all(l1 < 0.05 + 1e-9)
    _, points = lattice(60)
    expected = np.count_nonzero(np.abs(points - c / 1000).sum(axis=1) < 0.05 - 1e-9)
    on = np.count_nonzero(np.abs(np.abs(points - c / 1000).sum(axis=1) - 0.05) <= 1e-9)
    assert expected <= len(x) <= expected + on
    assert np.count_nonzero(np.isclose(x[:, 0], x_mm / 1000)) > 0  # its middle plane


def test_overlapping_parts_are_their_union_and_inner_surfaces_holes(tmp_path):
    """Two overlapping balls in one file fill their union (not the parity's XOR); a ball
    with an inner surface facing in is a shell."""
    a = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    b = a.copy()
    a.apply_translation((0.17, 0.2, 0.2))
    b.apply_translation((0.25, 0.2, 0.2))
    both = trimesh.util.concatenate([a, b])
    ijk, _ = assert_fill_is_the_winding_number(both.triangles)
    centres = (ijk + 0.5) * 0.01
    in_a = np.linalg.norm(centres - (0.17, 0.2, 0.2), axis=1) < 0.1
    in_b = np.linalg.norm(centres - (0.25, 0.2, 0.2), axis=1) < 0.1
    assert np.count_nonzero(in_a & in_b) > 500  # the overlap is in
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.15)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.08)
    inner.invert()
    shell = trimesh.util.concatenate([outer, inner])
    shell.apply_translation((0.2, 0.2, 0.2))
    path = tmp_path / "shell.ply"
    shell.export(path)
    x = fluid({"type": "mesh", "path": str(path)}).astype(np.float64)
    r = np.linalg.norm(x - 0.2, axis=1)
    assert r.min() > 0.075 and r.max() < 0.15


def test_inconsistent_winding_falls_back_to_parity(tmp_path):
    """A file whose triangles face every which way: parity, with a warning saying so."""
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    faces = ball.faces.copy()
    faces[::3] = faces[::3, ::-1]
    path = tmp_path / "messy.ply"
    trimesh.Trimesh(ball.vertices + 0.3, faces, process=False).export(path)
    with pytest.warns(UserWarning, match=r"fluid\.shapes\.0: the mesh's triangles are not "
                                         r"consistently oriented"):
        x = fluid({"type": "mesh", "path": str(path)})
    clean = tmp_path / "clean.ply"
    trimesh.Trimesh(ball.vertices + 0.3, ball.faces, process=False).export(clean)
    np.testing.assert_array_equal(x, fluid({"type": "mesh", "path": str(clean)}))


def test_seams_of_textures_and_normals_are_closed(tmp_path):
    """An OBJ cube with texture coordinates (its vertices split at the UV seams) and a
    flat-shaded GLB (split per face) are closed surfaces."""
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)]) * 0.2 + 0.2
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    lines = [f"v {a} {b} {c}\n" for a, b, c in corners] + ["vt 0 0\n", "vt 1 0\n", "vt 1 1\n",
                                                            "vt 0 1\n"]
    for q in quads:
        lines.append("f " + " ".join(f"{v + 1}/{t + 1}" for t, v in enumerate(q)) + "\n")
    obj = tmp_path / "cube_uv.obj"
    obj.write_text("".join(lines))
    expected = fluid({"type": "box", "min": [0.2] * 3, "max": [0.4] * 3})
    np.testing.assert_array_equal(fluid({"type": "mesh", "path": str(obj)}), expected)
    flat = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    flat.apply_translation((0.3, 0.3, 0.3))
    flat = trimesh.Trimesh(flat.triangles.reshape(-1, 3), np.arange(36).reshape(-1, 3),
                           process=False)  # every face its own vertices
    glb = tmp_path / "flat.glb"
    flat.export(glb)
    np.testing.assert_array_equal(fluid({"type": "mesh", "path": str(glb)}), expected)


def test_mesh_scenes_compare_and_copy(tmp_path):
    path = box_file(tmp_path, "b.stl", (0.1, 0.1, 0.1), at=(0.3, 0.3, 0.3))
    a, b = (scene({"type": "mesh", "path": path}) for _ in range(2))
    assert a == b and a != scene({"type": "mesh", "path": path, "scale": 0.5})
    assert a.model_copy(deep=True) == a


def test_a_resume_needs_the_mesh_file_the_run_was_made_from(tmp_path):
    """run.json and the checkpoint record each mesh file's sha256: a resume from the same
    file goes on; one whose file has changed is refused in one line."""
    box_file(tmp_path, "b.stl", (0.1, 0.1, 0.1), at=(0.3, 0.3, 0.1))
    (tmp_path / "s.toml").write_text(
        '[simulation]\ndp = 0.02\nend_time = 0.02\noutput_interval = 0.01\n'
        '[[fluid.shapes]]\ntype = "mesh"\npath = "b.stl"\n')
    out = tmp_path / "run"

    def vesph(*args):
        return subprocess.run([sys.executable, "-m", "vesph.cli", *args], capture_output=True,
                              text=True, timeout=300)

    first = vesph("run", str(tmp_path / "s.toml"), "--backend", "cpu", "--out", str(out),
                  "--quiet")
    assert first.returncode == 0, first.stderr
    meta = json.loads((out / "run.json").read_text())
    assert list(meta["mesh_files"]) == [str(tmp_path / "b.stl")]
    on = vesph("run", "--resume", str(out), "--end-time", "0.03", "--quiet")
    assert on.returncode == 0, on.stderr
    box_file(tmp_path, "b.stl", (0.12, 0.1, 0.1), at=(0.3, 0.3, 0.1))
    changed = vesph("run", "--resume", str(out), "--end-time", "0.04", "--quiet")
    assert changed.returncode == 2
    assert "changed since the run started" in changed.stderr
    assert changed.stderr.count("\n") == 1
