"""The `vesph` command: runs, outputs, and one-line errors for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vesph import io

TINY = ["--set", "simulation.dp=0.04", "--set", "simulation.output_interval=0.05"]


def vesph(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "vesph.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


def write(tmp_path: Path, text: str, name="scene.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """
name = "cli_box"
[simulation]
dp = 0.04
end_time = 0.1
output_interval = 0.05
[[fluid.shapes]]
type = "box"
min = [0.1, 0.1, 0.1]
max = [0.3, 0.3, 0.3]
[domain]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.4, 0.4]
"""


@pytest.mark.parametrize("text,key", [
    (GOOD.replace("[simulation]", "[simulation]\nbogus = 1"), "bogus"),
    (GOOD.replace("dp = 0.04", 'dp = "fine"'), "simulation.dp"),
    (GOOD.replace("dp = 0.04", "dp = -0.01"), "simulation.dp"),
    (GOOD.replace("max = [0.3, 0.3, 0.3]", "max = [0.3, 0.3, 0.9]"), "shapes"),
    (GOOD.replace('type = "box"', 'type = "cone"'), "type"),
    (GOOD + "\n[[[broken", "TOML"),
])
def test_bad_scene_gives_one_line_error(tmp_path, text, key):
    path = write(tmp_path, text)
    r = vesph("run", path, "--out", tmp_path / "out", "--quiet")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert str(path.name) in lines[0] and key in lines[0], lines[0]


def test_missing_scene_file(tmp_path):
    r = vesph("run", tmp_path / "nope.toml", "--quiet")
    assert r.returncode == 2
    assert "nope.toml" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_bad_override_and_backend(tmp_path):
    r = vesph("run", "--set", "fluid.nonsense=3", "--quiet", "--out", tmp_path / "o")
    assert r.returncode == 2 and "fluid.nonsense" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = vesph("run", "--set", "simulation.dp=0.05", "--end-time", "0.01", "--backend", "gpu")
    assert r.returncode != 0


def test_run_writes_frames_and_metadata(tmp_path):
    out = tmp_path / "run"
    r = vesph("run", write(tmp_path, GOOD), "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "finished"
    assert meta["backend"] in ("cpu", "cuda")
    if meta["backend"] == "cpu":
        assert meta["cpu_build"]["march"].startswith("-march=")
    assert meta["steps"] > 0 and meta["time"] >= 0.1
    assert meta["fluid_count"] == meta["fluid_count_initial"] == 64
    assert meta["wall_time_s"] > 0 and meta["ms_per_step"] > 0
    frames = meta["frames"]
    assert len(frames) == 3  # t = 0, 0.05, 0.1
    assert [f["index"] for f in frames] == [0, 1, 2]
    first = io.read_frame(out / frames[0]["file"])
    last = io.read_frame(out / frames[-1]["file"])
    assert first.positions.shape == (64, 3)
    assert set(last.point_data) >= {"velocity", "density", "pressure", "id"}
    np.testing.assert_array_equal(last.point_data["id"], np.arange(64))
    # The box fell under gravity between the first and the last frame.
    assert last.positions[:, 2].mean() < first.positions[:, 2].mean() - 0.02
    boundary = io.read_frame(out / meta["boundary_file"])
    assert len(boundary.positions) == meta["boundary_count"]
    assert not list(out.rglob("*.tmp*"))


def test_run_ply_on_request(tmp_path):
    out = tmp_path / "run"
    r = vesph("run", write(tmp_path, GOOD), "--out", out, "--quiet", "--format", "ply",
              "--end-time", "0.05")
    assert r.returncode == 0, r.stderr
    files = sorted((out / "frames").glob("fluid_*.ply"))
    assert len(files) == 2
    assert files[0].read_bytes().startswith(b"ply\nformat binary_little_endian 1.0")



def test_run_help_names_the_format_default():
    """--format's default is the scene's output.format (the help said 'default vtp')."""
    from vesph.cli import build_parser

    run = build_parser()._subparsers._group_actions[0].choices["run"]
    text = " ".join(run.format_help().split())
    assert "default: the scene's output.format" in text and "(default vtp)" not in text


def test_python_dash_m_vesph_is_the_command():
    # (There was no vesph/__main__.py: "No module named vesph.__main__".)
    r = subprocess.run([sys.executable, "-m", "vesph", "--version"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and r.stdout == vesph("--version").stdout != ""
    bad = subprocess.run([sys.executable, "-m", "vesph", "run", "--backend", "gpu"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") <= 3 and "vesph" in bad.stderr


def test_info():
    r = vesph("info", "--json")
    assert r.returncode == 0
    info = json.loads(r.stdout)
    assert "cpu" in info["backends_compiled"] and info["cpu_threads"] >= 1
    # Why there is no CUDA backend, in the runtime's words (none where it runs): the same
    # answer as the device count's.
    from vesph.simulation import _core

    assert (info["cuda_unavailable"] is None) == (_core().cuda_device_count() > 0)
    if info["cuda_unavailable"]:
        assert f"GPUs found: none; {info['cuda_unavailable']}" in vesph("info").stdout
    # make installs the MPI wheels, and vesph reports them without starting MPI.
    assert "mpi4py" in info["mpi"] and "mpich" in info["mpi"]
    # The build's -march and its lane loops: built with AVX2 + FMA (the default build is
    # native, and this CPU has them), the lanes are compiled in; the plain text says which.
    from vesph import _build

    assert info["cpu_build"].startswith("-march=")
    if "avx2" not in _build.CPU_FEATURES or "fma" not in _build.CPU_FEATURES:
        assert info["cpu_lanes"] == ""
        return
    assert info["cpu_lanes"] in ("AVX-512VL", "AVX2")
    text = vesph("info").stdout
    assert f"8-particle lane loops ({info['cpu_lanes']})" in text


def test_cpu_check_names_what_this_cpu_lacks(tmp_path, monkeypatch):
    """An install built for extensions this CPU lacks fails on import with what is missing
    and how to rebuild, not with an illegal instruction (vesph/cpu_check.py)."""
    from vesph import _build, cpu_check
    from vesph.errors import BackendError

    flags = cpu_check.cpu_flags()
    assert flags and "sse2" in flags  # /proc/cpuinfo read
    assert cpu_check.missing_features(_build.CPU_FEATURES, flags) == []  # built here, runs here
    cpu_check.check(flags)  # passes
    if "avx2" not in _build.CPU_FEATURES:
        pytest.skip("a build without AVX2 (VESPH_MARCH / VESPH_NATIVE=OFF)")
    older = flags - {"avx2", "fma", "avx512f", "avx512vl"}
    with pytest.raises(BackendError, match=r"with avx2, fma.*which this CPU lacks") as e:
        cpu_check.check(older)
    hint = "VESPH_MARCH=x86-64-v2" if _build.MARCH == "-march=x86-64-v3" else "VESPH_MARCH=x86-64-v3"
    assert hint in str(e.value) and "\n" not in str(e.value)
    assert "x86-64-v2" in cpu_check.rebuild_hint("-march=x86-64-v3")
    monkeypatch.setenv("VESPH_CPU_CHECK", "0")  # the way out where a kernel hides a flag
    cpu_check.check(older)
    monkeypatch.delenv("VESPH_CPU_CHECK")
    # A /proc/cpuinfo without flags (or none at all): nothing to compare, no error.
    (tmp_path / "cpuinfo").write_text("processor\t: 0\n")
    assert cpu_check.cpu_flags(tmp_path / "cpuinfo") is None
    assert cpu_check.cpu_flags(tmp_path / "absent") is None
    cpu_check.check(set(_build.CPU_FEATURES))


def test_run_a_built_in_scene_by_name(tmp_path):
    r = vesph("run", "sphere_c0.001", "--set", "simulation.dp=0.05", "--end-time", "0.005",
              "--out", tmp_path / "o", "--quiet", "--backend", "cpu")
    assert r.returncode == 0, r.stderr
    meta = json.loads((tmp_path / "o" / "run.json").read_text())
    assert meta["scene"]["name"] == "sphere_c0.001"
    r = vesph("run", "pyramd", "--quiet")  # neither a file nor a built-in scene
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "pyramd" in r.stderr and "pyramid" in r.stderr  # the list to choose from
    # A file of that name in the working folder comes first.
    own = tmp_path / "sphere"
    own.write_text("[simulation]\ndp = 0.05\nend_time = 0.005\n\n[[fluid.shapes]]\n"
                   "type = \"sphere\"\ncenter = [0.5, 0.5, 0.5]\nradius = 0.1\n")
    r = vesph("run", "sphere", "--out", tmp_path / "own", "--quiet", "--backend", "cpu",
              cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "own" / "run.json").read_text())["scene_file"] == "sphere"
