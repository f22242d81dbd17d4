"""Particle frames and run directories (SPEC section 4).

Frames are VTK XML PolyData (``.vtp``, raw appended binary, opens in ParaView)
or binary little-endian PLY (opens in Blender, MeshLab, Houdini). Every write
is atomic: a temp file in the same folder, flushed and fsynced, then renamed
over the target, so a killed run never leaves a half-written file.

Run directory (written by the solver, read by the renderer)::

    RUN_DIR/run.json                 scene, frames, domain, dp, h, counts
    RUN_DIR/frames/fluid_000000.vtp  point data: velocity, density, pressure, id
    RUN_DIR/frames/boundary.vtp      boundary particles once, point data: id
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vesph.errors import FrameError

FORMATS = ("vtp", "ply")

# numpy dtype <-> VTK DataArray type names, and PLY property types (no 64-bit integers).
_VTK_TYPES = {"f4": "Float32", "f8": "Float64", "i1": "Int8", "u1": "UInt8", "i2": "Int16",
              "u2": "UInt16", "i4": "Int32", "u4": "UInt32", "i8": "Int64", "u8": "UInt64"}  # fmt: skip
_VTK_DTYPES = {v: np.dtype("<" + k) for k, v in _VTK_TYPES.items()}
_PLY_TYPES = {"f4": "float", "f8": "double", "i1": "char", "u1": "uchar", "i2": "short",
              "u2": "ushort", "i4": "int", "u4": "uint"}  # fmt: skip
# Both PLY spellings: "float" and "float32", ...
_PLY_DTYPES = {name: np.dtype(k) for k, v in _PLY_TYPES.items() for name in (v, np.dtype(k).name)}
# PLY names of 3-vector point data with a conventional spelling; others are name_0..2.
_PLY_VECTOR_NAMES = {"velocity": ("vx", "vy", "vz"), "normal": ("nx", "ny", "nz")}
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")


@dataclass
class Frame:
    """One particle frame: positions (N, 3) float32 and named point data (N rows each)."""

    positions: np.ndarray
    point_data: dict[str, np.ndarray]
    path: Path | None = None

    @property
    def count(self) -> int:
        return int(self.positions.shape[0])


@dataclass
class FrameEntry:
    """One fluid frame listed in a run directory."""

    index: int
    file: Path  # absolute path
    time: float | None = None
    step: int | None = None


@dataclass
class RunInfo:
    """What the renderer needs from ``RUN_DIR/run.json`` (or from globbing frames/)."""

    run_dir: Path
    frames: list[FrameEntry]
    boundary_file: Path | None = None
    domain_min: tuple[float, float, float] | None = None
    domain_max: tuple[float, float, float] | None = None
    walls: list[str] = field(default_factory=list)
    dp: float | None = None
    h: float | None = None
    fluid_count: int | None = None
    scene: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)  # the whole run.json

    def select(self, frame: int | None) -> list[FrameEntry]:
        """Every frame (None), or the one with index ``frame`` (negative: from the end)."""
        if frame is None:
            return self.frames
        if -len(self.frames) <= frame < 0:
            return [self.frames[frame]]
        return [self.frame(frame)]

    def frame(self, index: int) -> FrameEntry:
        """The frame entry with this index (FrameError naming the run if absent)."""
        for entry in self.frames:
            if entry.index == index:
                return entry
        have = f"{self.frames[0].index}..{self.frames[-1].index}" if self.frames else "none"
        raise FrameError(f"{self.run_dir}: no frame {index} (frames {have})")


# --------------------------------------------------------------------------- atomic files


@contextmanager
def atomic_open(path: Path) -> Iterator[Any]:
    """Binary file handle on a temp file beside ``path``; renamed over it on success.

    On any failure the temp file is removed and ``path`` is left as it was; an OSError
    (disk full, missing folder, permissions) becomes a FrameError naming ``path``.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise FrameError(f"{path}: cannot write ({e.strerror or e})") from e
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644 & ~_umask())  # mkstemp makes 0600; frames are for sharing
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError):
            raise FrameError(f"{path}: cannot write ({e.strerror or e})") from e
        raise


def remove_temp_files(folder: Path, names: str) -> None:
    """Deletes what a writer killed mid-write (kill -9, power lost) left in `folder` of the
    files whose names match the regex `names`: atomic_open's temporary files, which are
    never renamed over the real ones."""
    pattern = re.compile(rf"^\.({names})\.\w+\.tmp$")
    if folder.is_dir():
        for path in folder.iterdir():
            if pattern.match(path.name):
                path.unlink(missing_ok=True)


def remove_unwritten(folder: Path, names: str, written: list[Path]) -> None:
    """Deletes the files in `folder` whose names match the regex `names` (a series vesph
    writes, e.g. frame_NNNNNN.png) that are not in `written`: what an earlier, longer series
    left, so two runs' files are not mixed."""
    pattern = re.compile(rf"^({names})$")
    keep = {Path(p) for p in written}
    for path in folder.iterdir():
        if pattern.match(path.name) and path not in keep:
            path.unlink(missing_ok=True)


def probe_output_dir(out: Path, subdir: str | None = None) -> None:
    """Fails early, in one line, when folder `out` (and `out/subdir`, made if missing) cannot
    take files: a run's frames, a render's images."""
    try:
        if out.exists() and not out.is_dir():
            raise NotADirectoryError(0, "not a folder")
        (out / subdir if subdir else out).mkdir(parents=True, exist_ok=True)
        probe = out / ".vesph-write-probe"
        with open(probe, "wb") as f:
            f.write(b"\0" * 4096)
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as exc:
        raise FrameError(f"{out}: output directory is not writable ({exc.strerror or exc})"
                         ) from None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically (numpy scalars/arrays and Paths allowed)."""
    text = json.dumps(obj, indent=2, default=_json_default) + "\n"
    with atomic_open(Path(path)) as f:
        f.write(text.encode("utf-8"))


# --------------------------------------------------------------------------- writing


def _check_arrays(path: Path, positions: Any, point_data: Mapping[str, Any] | None):
    # (Text, ragged lists or a list of pairs raised numpy's ValueError / AttributeError.)
    try:
        pos = np.ascontiguousarray(positions, dtype="<f4")
    except (TypeError, ValueError) as exc:
        raise FrameError(f"{path}: positions are not an (N, 3) array of numbers ({exc})"
                         ) from None
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise FrameError(f"{path}: positions must have shape (N, 3), got {pos.shape}")
    n = pos.shape[0]
    if point_data is not None and not isinstance(point_data, Mapping):
        raise FrameError(f"{path}: point data must be a dict of names to arrays, got "
                         f"{type(point_data).__name__}")
    data: dict[str, np.ndarray] = {}
    for name, values in (point_data or {}).items():
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise FrameError(f"{path}: point data name {name!r} is not a plain identifier")
        try:
            arr = np.asarray(values)
        except ValueError as exc:
            raise FrameError(f"{path}: point data {name!r} is not an array ({exc})") from None
        if arr.dtype == np.bool_:
            arr = arr.astype(np.uint8)
        if arr.dtype.kind not in "fiu" or arr.dtype.str[1:] not in _VTK_TYPES:
            raise FrameError(f"{path}: point data {name!r} has unsupported dtype {arr.dtype}")
        if arr.ndim not in (1, 2) or arr.shape[0] != n or arr.ndim == 2 and arr.shape[1] == 0:
            raise FrameError(
                f"{path}: point data {name!r} has shape {arr.shape}, expected ({n},) or ({n}, k)"
            )
        data[name] = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))
    return pos, data


def write_frame(
    path: str | os.PathLike,
    positions: Any,
    point_data: Mapping[str, Any] | None = None,
    fmt: str | None = None,
) -> Path:
    """Write one particle frame atomically as VTP or PLY (``fmt`` or the file suffix).

    positions: (N, 3), stored as float32. point_data: name -> array of N rows
    ((N,) or (N, k); float32/float64/int8..int64/uint8..uint64), stored with its dtype.
    """
    path = Path(path)
    fmt = (fmt or path.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise FrameError(f"{path}: unknown frame format {fmt!r} (expected 'vtp' or 'ply')")
    pos, data = _check_arrays(path, positions, point_data)
    with atomic_open(path) as f:
        (_write_vtp if fmt == "vtp" else _write_ply)(f, path, pos, data)
    return path


def _write_vtp(f, path: Path, pos: np.ndarray, data: dict[str, np.ndarray]) -> None:
    n = pos.shape[0]
    # Verts cells, one per point, so ParaView shows the points without a Glyph filter.
    blocks: list[np.ndarray] = []
    offset = 0

    def array_xml(name: str, arr: np.ndarray) -> str:
        nonlocal offset
        ncomp = 1 if arr.ndim == 1 else arr.shape[1]
        blocks.append(arr)
        xml = (
            f'<DataArray type="{_VTK_TYPES[arr.dtype.str[1:]]}" Name="{name}" '
            f'NumberOfComponents="{ncomp}" format="appended" offset="{offset}"/>'
        )
        offset += 8 + arr.nbytes  # UInt64 byte count, then the data
        return xml

    point_xml = "\n        ".join(array_xml(k, v) for k, v in data.items())
    points_xml = array_xml("Points", pos)
    conn_xml = array_xml("connectivity", np.arange(n, dtype="<i8"))
    offs_xml = array_xml("offsets", np.arange(1, n + 1, dtype="<i8"))
    header = f"""<?xml version="1.0"?>
<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">
  <PolyData>
    <Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" NumberOfStrips="0" NumberOfPolys="0">
      <PointData>
        {point_xml}
      </PointData>
      <Points>
        {points_xml}
      </Points>
      <Verts>
        {conn_xml}
        {offs_xml}
      </Verts>
    </Piece>
  </PolyData>
  <AppendedData encoding="raw">
   _"""
    f.write(header.encode("ascii"))
    for arr in blocks:
        f.write(np.uint64(arr.nbytes).astype("<u8").tobytes())
        f.write(arr.reshape(-1).view(np.uint8))
    f.write(b"\n  </AppendedData>\n</VTKFile>\n")


def _ply_columns(path: Path, data: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    """Split point data into PLY scalar properties: velocity -> vx vy vz, vectors -> name_k."""
    columns = []
    for name, arr in data.items():
        if arr.dtype.str[1:] in ("i8", "u8"):
            small = arr.dtype.str[0] + arr.dtype.str[1] + "4"
            if arr.size and (arr.min() < np.iinfo(small).min or arr.max() > np.iinfo(small).max):
                raise FrameError(f"{path}: point data {name!r} does not fit PLY's 32-bit ints")
            arr = arr.astype(small)
        if arr.ndim == 1:
            columns.append((name, arr))
            continue
        k = arr.shape[1]
        names = _PLY_VECTOR_NAMES.get(name) if k == 3 else None
        names = names or tuple(f"{name}_{c}" for c in range(k))
        columns.extend((names[c], arr[:, c]) for c in range(k))
    return columns


def _write_ply(f, path: Path, pos: np.ndarray, data: dict[str, np.ndarray]) -> None:
    columns = [("x", pos[:, 0]), ("y", pos[:, 1]), ("z", pos[:, 2])] + _ply_columns(path, data)
    # PLY has one flat list of names: data "x", or "vx" beside "velocity", raised numpy's
    # "field 'x' occurs more than once".
    names = [name for name, _ in columns]
    if len(set(names)) != len(names):
        twice = next(name for name in names if names.count(name) > 1)
        raise FrameError(f"{path}: PLY property {twice!r} would be written twice (the "
                         f"positions are x y z, 3-vectors name_0.. or vx vy vz, nx ny nz)")
    dtype = np.dtype([(name, col.dtype.newbyteorder("<")) for name, col in columns])
    record = np.empty(pos.shape[0], dtype=dtype)
    for name, col in columns:
        record[name] = col
    props = "".join(f"property {_PLY_TYPES[c.dtype.str[1:]]} {name}\n" for name, c in columns)
    header = (
        f"ply\nformat binary_little_endian 1.0\ncomment written by vesph\n"
        f"element vertex {pos.shape[0]}\n{props}end_header\n"
    )
    f.write(header.encode("ascii"))
    f.write(record.view(np.uint8))


# --------------------------------------------------------------------------- reading


def read_frame(path: str | os.PathLike) -> Frame:
    """Read a VTP or PLY frame back; any problem raises FrameError naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FrameError(f"{path}: frame file not found") from None
    except OSError as e:
        raise FrameError(f"{path}: cannot read frame file ({e.strerror or e})") from None
    if raw.startswith(b"ply"):
        return _read_ply(path, raw)
    if raw.lstrip().startswith((b"<?xml", b"<VTKFile")):
        return _read_vtp(path, raw)
    if not raw:
        raise FrameError(f"{path}: frame file is empty")
    raise FrameError(f"{path}: not a VTP or PLY frame (unrecognised header)")


def _vtp_array(path: Path, el: ET.Element, n: int, appended: bytes | None, header_dt) -> np.ndarray:
    name = el.get("Name", "?")
    vtype = el.get("type", "")
    if vtype not in _VTK_DTYPES:
        raise FrameError(f"{path}: DataArray {name!r} has unsupported type {vtype!r}")
    dt = _VTK_DTYPES[vtype]
    ncomp = int(el.get("NumberOfComponents", "1"))
    want = n * ncomp
    fmt = el.get("format", "")
    if fmt == "appended":
        if appended is None:
            raise FrameError(f"{path}: DataArray {name!r} is appended but there is no AppendedData")
        off = int(el.get("offset", "-1"))
        hsize = header_dt.itemsize
        if off < 0 or off + hsize > len(appended):
            raise FrameError(
                f"{path}: DataArray {name!r} offset {off} is past the end (truncated?)"
            )
        nbytes = int(np.frombuffer(appended, header_dt, 1, off)[0])
        if nbytes != want * dt.itemsize:
            raise FrameError(
                f"{path}: DataArray {name!r} holds {nbytes} bytes, "
                f"expected {want * dt.itemsize} for {n} x {ncomp} {vtype}"
            )
        if off + hsize + nbytes > len(appended):
            raise FrameError(f"{path}: DataArray {name!r} is truncated")
        arr = np.frombuffer(appended, dt, want, off + hsize).copy()
    elif fmt == "ascii":
        arr = np.array((el.text or "").split(), dtype=dt)
        if arr.size != want:
            raise FrameError(f"{path}: DataArray {name!r} has {arr.size} values, expected {want}")
    else:
        raise FrameError(
            f"{path}: DataArray {name!r} format {fmt!r} is not supported "
            "(vesph reads raw appended or ascii)"
        )
    arr = arr.astype(dt.newbyteorder("="))
    return arr.reshape(n, ncomp) if ncomp > 1 else arr


def _read_vtp(path: Path, raw: bytes) -> Frame:
    appended = None
    tag = raw.find(b"<AppendedData")
    xml = raw
    if tag >= 0:
        start = raw.find(b"_", raw.find(b">", tag))
        if start < 0:
            raise FrameError(f"{path}: AppendedData has no '_' marker (truncated?)")
        if b'encoding="raw"' not in raw[tag:start]:
            raise FrameError(f"{path}: only raw AppendedData encoding is supported")
        appended = memoryview(raw)[start + 1 :]
        xml = raw[:tag] + b"</VTKFile>"
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise FrameError(f"{path}: bad VTP header ({e})") from None
    if root.tag != "VTKFile" or root.get("type") != "PolyData":
        raise FrameError(f"{path}: not a VTK PolyData file")
    if root.get("compressor"):
        raise FrameError(f"{path}: compressed VTP is not supported (save uncompressed)")
    if root.get("byte_order", "LittleEndian") != "LittleEndian":
        raise FrameError(f"{path}: big-endian VTP is not supported")
    header_dt = np.dtype("<u8" if root.get("header_type", "UInt32") == "UInt64" else "<u4")
    piece = root.find("PolyData/Piece")
    if piece is None:
        raise FrameError(f"{path}: VTP has no PolyData Piece")
    try:
        n = int(piece.get("NumberOfPoints", ""))
    except ValueError:
        raise FrameError(f"{path}: Piece has no valid NumberOfPoints") from None
    points = piece.find("Points/DataArray")
    if points is None:
        raise FrameError(f"{path}: VTP has no Points array")
    positions = _vtp_array(path, points, n, appended, header_dt)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise FrameError(f"{path}: Points must have 3 components")
    point_data = {
        el.get("Name", f"array{i}"): _vtp_array(path, el, n, appended, header_dt)
        for i, el in enumerate(piece.findall("PointData/DataArray"))
    }
    return Frame(np.ascontiguousarray(positions, dtype=np.float32), point_data, path)


def _read_ply(path: Path, raw: bytes) -> Frame:
    end = raw.find(b"end_header")
    if end < 0:
        raise FrameError(f"{path}: PLY header has no end_header (truncated or corrupt)")
    body_start = raw.find(b"\n", end) + 1
    lines = raw[:end].decode("ascii", "replace").splitlines()
    fmt, n, props, in_vertex, before_vertex = None, None, [], False, False
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            in_vertex = words[1] == "vertex"
            if in_vertex:
                n = int(words[2]) if words[2].isdigit() else -1
            elif n is None and words[2] != "0":
                before_vertex = True
        elif words[0] == "property" and in_vertex:
            if len(words) != 3 or words[1] not in _PLY_DTYPES:
                raise FrameError(f"{path}: unsupported PLY vertex property {line.strip()!r}")
            props.append((words[2], _PLY_DTYPES[words[1]]))
    if n is None or n < 0:
        raise FrameError(f"{path}: PLY has no valid vertex element")
    if before_vertex:
        raise FrameError(f"{path}: PLY elements before 'vertex' are not supported")
    names = [p[0] for p in props]
    if names[:3] != ["x", "y", "z"]:
        raise FrameError(f"{path}: PLY vertex properties must start with x y z, got {names[:3]}")
    if fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(name, dt.newbyteorder(order)) for name, dt in props])
        if len(raw) - body_start < n * dtype.itemsize:
            raise FrameError(
                f"{path}: PLY data is truncated ({len(raw) - body_start} bytes, "
                f"expected {n * dtype.itemsize} for {n} vertices)"
            )
        record = np.frombuffer(raw, dtype, n, body_start)
        cols = {name: record[name].astype(dt) for name, dt in props}
    elif fmt == "ascii":
        rows = raw[body_start:].split(b"\n")[:n]
        values = np.array([r.split() for r in rows], dtype=object) if rows else None
        if values is None or values.shape != (n, len(props)):
            raise FrameError(
                f"{path}: PLY ascii data does not hold {n} rows of {len(props)} values"
            )
        cols = {name: values[:, i].astype(dt) for i, (name, dt) in enumerate(props)}
    else:
        raise FrameError(f"{path}: unsupported PLY format {fmt!r}")
    positions = np.stack([cols.pop("x"), cols.pop("y"), cols.pop("z")], axis=1)
    return Frame(np.ascontiguousarray(positions, np.float32), _ply_group(cols), path)


def _ply_group(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Regroup PLY scalar columns into vectors: vx vy vz -> velocity, name_0.. -> name."""
    out: dict[str, np.ndarray] = {}
    names = list(cols)
    i = 0
    while i < len(names):
        name = names[i]
        vec = next(
            (v for v, parts in _PLY_VECTOR_NAMES.items() if tuple(names[i : i + 3]) == parts), None
        )
        if vec is not None:
            out[vec] = np.stack([cols[c] for c in names[i : i + 3]], axis=1)
            i += 3
            continue
        m = re.match(r"^(.*)_0$", name)
        if m:
            base, k = m.group(1), 0
            while i + k < len(names) and names[i + k] == f"{base}_{k}":
                k += 1
            if k >= 2:
                out[base] = np.stack([cols[names[i + c]] for c in range(k)], axis=1)
                i += k
                continue
        out[name] = cols[name]
        i += 1
    return out


# --------------------------------------------------------------------------- run directories


_FRAME_RE = re.compile(r"^fluid_(\d+)\.(vtp|ply)$")


def _glob_frames(run_dir: Path) -> list[FrameEntry]:
    entries = {}
    for p in (run_dir / "frames").glob("fluid_*.*"):
        m = _FRAME_RE.match(p.name)
        if m:
            entries.setdefault(int(m.group(1)), FrameEntry(int(m.group(1)), p))
    return [entries[k] for k in sorted(entries)]


def _vec3(value: Any) -> tuple[float, float, float] | None:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        return None
    return v if len(v) == 3 else None  # type: ignore[return-value]


_KIND_NAMES = {list: "a list", dict: "an object", str: "a string", int: "an integer",
               float: "a number"}


def read_run(run_dir: str | os.PathLike) -> RunInfo:
    """Parse ``RUN_DIR/run.json``; without it (or without frames) glob frames/fluid_*.*."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        what = "is a file, not a run directory" if run_dir.exists() else "run directory not found"
        raise FrameError(f"{run_dir}: {what}")
    meta: dict[str, Any] = {}
    json_path = run_dir / "run.json"
    if json_path.exists():
        try:
            meta = json.loads(json_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise FrameError(f"{json_path}: cannot parse run.json ({e})") from None
        if not isinstance(meta, dict):
            raise FrameError(f"{json_path}: run.json must hold a JSON object")

    def field(key: str, kinds: tuple, within: dict | None = None, what: str = ""):
        """meta[key] (or within[key]) if of one of `kinds` (None when absent or null)."""
        value = (meta if within is None else within).get(key)
        number = float in kinds and isinstance(value, int) and not isinstance(value, bool)
        if value is None or number or (isinstance(value, kinds) and not isinstance(value, bool)):
            return value
        raise FrameError(f"{json_path}: run.json's {what or key} must be "
                         f"{' or '.join(_KIND_NAMES[k] for k in kinds)}, got {value!r:.40}")

    frames = []
    for i, item in enumerate(field("frames", (list,)) or []):
        if not isinstance(item, dict) or not isinstance(item.get("file"), str):
            raise FrameError(f"{json_path}: frames[{i}] has no 'file'")
        index = field("index", (int,), item, f"frames[{i}].index")
        time = field("time", (float,), item, f"frames[{i}].time")
        step = field("step", (int,), item, f"frames[{i}].step")
        frames.append(FrameEntry(i if index is None else index, run_dir / item["file"],
                                 None if time is None else float(time), step))
    if not frames:
        frames = _glob_frames(run_dir)
    if not frames:
        raise FrameError(
            f"{run_dir}: no fluid frames (no run.json frames, no frames/fluid_*.vtp|ply)"
        )
    boundary = field("boundary_file", (str,))  # null: none written
    if "boundary_file" not in meta or boundary == "":  # not recorded: the conventional file
        found = sorted((run_dir / "frames").glob("boundary.*"))
        boundary_file = found[0] if found else None
    else:
        boundary_file = run_dir / boundary if boundary else None
    domain = field("domain", (dict,)) or {}
    scene = field("scene", (dict,)) or {}
    if not domain:
        domain = field("domain", (dict,), scene, "scene.domain") or {}
    dp = field("dp", (float,))
    if dp is None:
        dp = field("dp", (float,), field("simulation", (dict,), scene, "scene.simulation") or {},
                   "scene.simulation.dp")
    h = field("h", (float,))
    fluid_count = field("fluid_count", (int,))
    walls = field("walls", (list,), domain, "domain.walls") or []
    return RunInfo(
        run_dir=run_dir,
        frames=frames,
        boundary_file=boundary_file,
        domain_min=_vec3(domain.get("min")),
        domain_max=_vec3(domain.get("max")),
        walls=[str(w) for w in walls],
        dp=None if dp is None else float(dp),
        h=None if h is None else float(h),
        fluid_count=fluid_count,
        scene=scene,
        meta=meta,
    )
