"""Frame files (VTP, PLY) and run directories: round trips, atomic writes, clear errors."""

import json
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from vesph.errors import FrameError
from vesph.io import read_frame, read_run, write_frame, write_json_atomic


def sample(n=257, seed=0):
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(n, 3)).astype(np.float32)
    point_data = {
        "velocity": rng.normal(size=(n, 3)).astype(np.float32),
        "density": (1000 + rng.normal(size=n)).astype(np.float32),
        "pressure": rng.normal(size=n).astype(np.float32),
        "id": rng.permutation(n).astype(np.int32),
        "flags": rng.integers(0, 2**32, size=n, dtype=np.uint32),
    }
    return positions, point_data


@pytest.mark.parametrize("fmt", ["vtp", "ply"])
def test_round_trip_is_exact(tmp_path, fmt):
    positions, point_data = sample()
    path = write_frame(tmp_path / f"fluid_000000.{fmt}", positions, point_data)
    frame = read_frame(path)
    assert frame.path == path
    assert frame.positions.dtype == np.float32
    np.testing.assert_array_equal(frame.positions, positions)
    assert list(frame.point_data) == list(point_data)
    for name, values in point_data.items():
        got = frame.point_data[name]
        assert got.dtype == values.dtype, name
        assert got.shape == values.shape, name
        np.testing.assert_array_equal(got, values, err_msg=name)


@pytest.mark.parametrize("fmt", ["vtp", "ply"])
def test_empty_frame_and_explicit_format(tmp_path, fmt):
    path = write_frame(
        tmp_path / "frame.bin", np.zeros((0, 3)), {"id": np.zeros(0, np.int32)}, fmt=fmt
    )
    frame = read_frame(path)
    assert frame.positions.shape == (0, 3)
    assert frame.point_data["id"].shape == (0,)


def test_ply_header_uses_conventional_names(tmp_path):
    positions, point_data = sample(5)
    point_data["normal"] = point_data["velocity"] * 2
    point_data["stress"] = np.ones((5, 6), np.float32)
    path = write_frame(tmp_path / "f.ply", positions, point_data)
    header = path.read_bytes().split(b"end_header")[0].decode()
    assert "format binary_little_endian 1.0" in header
    assert "element vertex 5" in header
    for line in (
        "property float x",
        "property float vx",
        "property float vz",
        "property float density",
        "property float pressure",
        "property int id",
        "property uint flags",
        "property float nx",
        "property float stress_5",
    ):
        assert line in header, line
    frame = read_frame(path)
    assert frame.point_data["stress"].shape == (5, 6)
    np.testing.assert_array_equal(frame.point_data["normal"], point_data["normal"])


def test_ply_int64_ids_are_stored_as_int(tmp_path):
    path = write_frame(tmp_path / "f.ply", np.zeros((3, 3)), {"id": np.arange(3)})
    assert read_frame(path).point_data["id"].dtype == np.int32
    with pytest.raises(FrameError, match="32-bit"):
        write_frame(tmp_path / "g.ply", np.zeros((1, 3)), {"id": np.array([2**40])})


def test_vtp_structure_offsets_and_counts(tmp_path):
    """Parse the XML and walk the appended blocks by hand, as vtkXMLPolyDataReader does."""
    positions, point_data = sample(100)
    raw = write_frame(tmp_path / "f.vtp", positions, point_data).read_bytes()
    tag = raw.index(b"<AppendedData")
    root = ET.fromstring(raw[:tag] + b"</VTKFile>")
    assert root.attrib == {
        "type": "PolyData",
        "version": "1.0",
        "byte_order": "LittleEndian",
        "header_type": "UInt64",
    }
    piece = root.find("PolyData/Piece")
    assert piece.get("NumberOfPoints") == "100" and piece.get("NumberOfVerts") == "100"
    start = raw.index(b"_", tag) + 1
    assert raw[tag:start].startswith(b'<AppendedData encoding="raw">')
    arrays = root.iter("DataArray")
    offsets = []
    expected_types = {
        "velocity": "Float32",
        "density": "Float32",
        "pressure": "Float32",
        "id": "Int32",
        "flags": "UInt32",
        "Points": "Float32",
        "connectivity": "Int64",
        "offsets": "Int64",
    }
    for el in arrays:
        name = el.get("Name")
        assert el.get("type") == expected_types[name]
        assert el.get("format") == "appended"
        ncomp = int(el.get("NumberOfComponents", "1"))
        assert ncomp == (3 if name in ("velocity", "Points") else 1)
        off = int(el.get("offset"))
        offsets.append(off)
        nbytes = int(np.frombuffer(raw, "<u8", 1, start + off)[0])
        itemsize = 8 if el.get("type") == "Int64" else 4
        assert nbytes == 100 * ncomp * itemsize, name
        block = raw[start + off + 8 : start + off + 8 + nbytes]
        if name == "connectivity":
            np.testing.assert_array_equal(np.frombuffer(block, "<i8"), np.arange(100))
        if name == "offsets":
            np.testing.assert_array_equal(np.frombuffer(block, "<i8"), np.arange(1, 101))
        if name == "Points":
            np.testing.assert_array_equal(np.frombuffer(block, "<f4").reshape(-1, 3), positions)
    assert offsets == sorted(offsets) and offsets[0] == 0
    end = start + offsets[-1] + 8 + 800
    assert raw[end:].split() == [b"</AppendedData>", b"</VTKFile>"]


@pytest.mark.parametrize("fmt", ["vtp", "ply"])
def test_frame_opens_in_vtk(tmp_path, fmt):
    # VTK's readers (ParaView's, and an implementation independent of ours). Its PLY reader
    # keeps positions only (the per-particle properties are ours, not PLY's standard ones).
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    positions, point_data = sample(64)
    path = write_frame(tmp_path / f"f.{fmt}", positions, point_data)
    reader = vtk.vtkXMLPolyDataReader() if fmt == "vtp" else vtk.vtkPLYReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()
    assert poly.GetNumberOfPoints() == 64
    np.testing.assert_array_equal(vtk_to_numpy(poly.GetPoints().GetData()), positions)
    if fmt == "vtp":
        assert poly.GetNumberOfVerts() == 64
        for name, values in point_data.items():
            np.testing.assert_array_equal(vtk_to_numpy(poly.GetPointData().GetArray(name)),
                                          values)


@pytest.mark.parametrize("fmt", ["vtp", "ply"])
def test_atomic_write_leaves_no_temp_file(tmp_path, fmt):
    positions, point_data = sample(10)
    write_frame(tmp_path / f"a.{fmt}", positions, point_data)
    write_frame(tmp_path / f"a.{fmt}", positions * 2, point_data)  # overwrite in place
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"a.{fmt}"]
    np.testing.assert_array_equal(read_frame(tmp_path / f"a.{fmt}").positions, positions * 2)


def test_failing_write_keeps_the_old_file(tmp_path, monkeypatch):
    positions, point_data = sample(10)
    path = write_frame(tmp_path / "a.vtp", positions, point_data)
    before = path.read_bytes()

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(FrameError, match=r"a\.vtp: cannot write \(No space left on device\)"):
        write_frame(path, positions * 3, point_data)
    with pytest.raises(FrameError, match=r"run\.json: cannot write"):
        write_json_atomic(tmp_path / "run.json", {"a": 1})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.vtp"]


def test_bad_input_to_writer_names_the_file(tmp_path):
    with pytest.raises(FrameError, match=r"a\.vtp.*shape"):
        write_frame(tmp_path / "a.vtp", np.zeros((4, 2)))
    with pytest.raises(FrameError, match=r"a\.vtp.*'density'"):
        write_frame(tmp_path / "a.vtp", np.zeros((4, 3)), {"density": np.zeros(3)})
    with pytest.raises(FrameError, match="format"):
        write_frame(tmp_path / "a.xyz", np.zeros((4, 3)))
    with pytest.raises(FrameError, match=r"nope.a\.vtp: cannot write"):
        write_frame(tmp_path / "nope" / "a.vtp", np.zeros((4, 3)))
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("positions, point_data, message", [
    # Each raised from numpy or Python instead: ValueError, AttributeError, TypeError.
    ([["a", "b", "c"]], None, "positions are not an"),
    ([[1, 2, 3], [1, 2]], None, "positions are not an"),
    (np.zeros((4, 3)), [("density", np.zeros(4))], "point data must be a dict"),
    (np.zeros((4, 3)), {1: np.zeros(4)}, "point data name 1 is not"),
    (np.zeros((4, 3)), {"d": [[1.0], [2.0, 3.0], [], [4.0]]}, "point data 'd' is not"),
    (np.zeros((4, 3)), {"e": np.zeros((4, 0))}, r"point data 'e' has shape \(4, 0\)"),
])
def test_writer_refuses_what_is_not_arrays_of_numbers(tmp_path, positions, point_data, message):
    for fmt in ("vtp", "ply"):
        with pytest.raises(FrameError, match=rf"a\.{fmt}: {message}"):
            write_frame(tmp_path / f"a.{fmt}", positions, point_data)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("point_data, twice", [
    ({"x": np.zeros(4)}, "x"),  # the positions' own names
    ({"velocity": np.zeros((4, 3)), "vx": np.zeros(4)}, "vx"),
    ({"a": np.zeros((4, 2)), "a_1": np.zeros(4)}, "a_1"),
])
def test_ply_names_written_twice_are_refused(tmp_path, point_data, twice):
    # PLY's names are one flat list: numpy raised "field 'x' occurs more than once".
    with pytest.raises(FrameError, match=rf"a\.ply: PLY property '{twice}' would be written"):
        write_frame(tmp_path / "a.ply", np.zeros((4, 3)), point_data)
    frame = read_frame(write_frame(tmp_path / "a.vtp", np.zeros((4, 3)), point_data))
    assert set(frame.point_data) == set(point_data)  # VTP names its arrays apart


@pytest.mark.parametrize("fmt", ["vtp", "ply"])
def test_truncated_and_corrupt_frames_raise_frame_error(tmp_path, fmt):
    positions, point_data = sample(50)
    good = write_frame(tmp_path / f"good.{fmt}", positions, point_data).read_bytes()
    cases = {
        "truncated": good[: len(good) // 2],
        "header_only": good[: good.index(b'raw">' if fmt == "vtp" else b"end_header") + 16],
        "garbage": b"\x00\x01 this is not a frame",
        "empty": b"",
    }
    if fmt == "vtp":
        cases["bad_xml"] = good.replace(b"<PolyData>", b"<PolyData", 1)
        cases["wrong_count"] = good.replace(b'NumberOfPoints="50"', b'NumberOfPoints="51"')
    else:
        cases["bad_format"] = good.replace(b"binary_little_endian", b"binary_middle_endian")
        cases["no_xyz"] = good.replace(b"property float x\n", b"property float q\n")
    for name, data in cases.items():
        path = tmp_path / f"{name}.{fmt}"
        path.write_bytes(data)
        with pytest.raises(FrameError) as info:
            read_frame(path)
        message = str(info.value)
        assert str(path) in message, name
        assert "\n" not in message, name


def test_missing_frame_names_the_file(tmp_path):
    with pytest.raises(FrameError, match=r"fluid_000007\.vtp: frame file not found"):
        read_frame(tmp_path / "fluid_000007.vtp")


def test_write_json_atomic_handles_numpy(tmp_path):
    path = tmp_path / "run.json"
    write_json_atomic(
        path, {"n": np.int64(3), "x": np.float32(0.5), "v": np.arange(3), "p": tmp_path}
    )
    assert json.loads(path.read_text()) == {"n": 3, "x": 0.5, "v": [0, 1, 2], "p": str(tmp_path)}
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]


def make_run(tmp_path, with_json=True, fmt="vtp"):
    (tmp_path / "frames").mkdir()
    frames = []
    for i in range(3):
        f = f"frames/fluid_{i:06d}.{fmt}"
        write_frame(
            tmp_path / f, np.full((4, 3), i, np.float32), {"id": np.arange(4, dtype=np.int32)}
        )
        frames.append({"index": i, "time": 0.02 * i, "step": 7 * i, "file": f})
    write_frame(tmp_path / f"frames/boundary.{fmt}", np.zeros((2, 3)), {"id": np.arange(2)})
    if with_json:
        write_json_atomic(
            tmp_path / "run.json",
            {
                "scene": {"name": "t"},
                "frames": frames,
                "boundary_file": f"frames/boundary.{fmt}",
                "domain": {"min": [0, 0, 0], "max": [1, 2, 3], "walls": ["z-", "x+"]},
                "dp": 0.01,
                "h": 0.015,
                "fluid_count": 4,
            },
        )
    return tmp_path


def test_read_run_from_run_json(tmp_path):
    info = read_run(make_run(tmp_path))
    assert [f.index for f in info.frames] == [0, 1, 2]
    assert info.frames[2].time == pytest.approx(0.04) and info.frames[2].step == 14
    assert info.frames[1].file == tmp_path / "frames/fluid_000001.vtp"
    assert info.boundary_file == tmp_path / "frames/boundary.vtp"
    assert info.domain_min == (0, 0, 0) and info.domain_max == (1, 2, 3)
    assert info.walls == ["z-", "x+"]
    assert (info.dp, info.h, info.fluid_count) == (0.01, 0.015, 4)
    assert info.frame(2).file.name == "fluid_000002.vtp"
    with pytest.raises(FrameError, match="no frame 9"):
        info.frame(9)


def test_read_run_globs_frames_without_run_json(tmp_path):
    info = read_run(make_run(tmp_path, with_json=False, fmt="ply"))
    assert [f.file.name for f in info.frames] == [f"fluid_{i:06d}.ply" for i in range(3)]
    assert info.boundary_file == tmp_path / "frames/boundary.ply"
    assert info.dp is None and info.domain_min is None


def test_read_run_errors(tmp_path):
    with pytest.raises(FrameError, match="run directory not found"):
        read_run(tmp_path / "nope")
    (tmp_path / "run.json").write_text("{}")  # given the file, not its folder: not "not found"
    with pytest.raises(FrameError, match=r"run\.json: is a file, not a run directory"):
        read_run(tmp_path / "run.json")
    (tmp_path / "run.json").unlink()
    with pytest.raises(FrameError, match="no fluid frames"):
        read_run(tmp_path)
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(FrameError, match=r"run\.json"):
        read_run(tmp_path)
