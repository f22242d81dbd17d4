"""A build without CUDA (a laptop with no nvcc) is a working CPU-only package (issue 3)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_cpu_only_build_works(tmp_path):
    # About a minute on two cores: the CPU backend and the bindings, no CUDA, in a build
    # folder of its own (the package's build/ keeps its CUDA build).
    target = tmp_path / "site"
    env = {**{k: v for k, v in os.environ.items() if k != "VESPH_COMMIT"}, "VESPH_CUDA": "OFF",
           "CMAKE_BUILD_PARALLEL_LEVEL": str(os.cpu_count() or 2)}
    build = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-build-isolation", "--no-deps",
         "--target", str(target), "-C", f"build-dir={tmp_path / 'build'}", str(ROOT)],
        capture_output=True, text=True, env=env, timeout=1800)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    check = """
import vesph
from vesph.simulation import available_backends
from vesph.errors import BackendError
from vesph.scene import builtin_scene_path
assert available_backends() == ["cpu"], available_backends()
from vesph.provenance import build_commit
assert build_commit() == os.environ["EXPECTED_COMMIT"], build_commit()
scene = vesph.load_scene(builtin_scene_path("sphere"), overrides={"simulation.dp": 0.05})
sim = vesph.Simulation(scene)  # auto: the CPU
sim.step(5)
assert sim.backend == "cpu" and sim.fluid_count > 100 and sim.time > 0
try:
    vesph.Simulation(scene, backend="cuda")
except BackendError as e:
    assert "built without CUDA" in str(e), e
else:
    raise AssertionError("a CPU-only build ran the cuda backend")
print("ok", sim.fluid_count)
"""
    # The build records the commit it was built from (vesph info, bench records).
    run = subprocess.run([sys.executable, "-c", "import os\n" + check],
                         capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(target),
                              "EXPECTED_COMMIT": build_commit_of(ROOT, env)}, cwd=tmp_path,
                         timeout=600)
    assert run.returncode == 0 and run.stdout.startswith("ok"), run.stdout + run.stderr


def build_commit_of(source: Path, env: dict | None = None) -> str:
    """What cmake/build_commit.cmake makes of `source` (CMake's script mode)."""
    r = subprocess.run(["cmake", f"-DSOURCE_DIR={source}", "-P",
                        str(ROOT / "cmake" / "build_commit.cmake")],
                       capture_output=True, text=True, env=env, timeout=60, check=True)
    return r.stderr.strip()


def test_build_commit(tmp_path):
    """The commit a build records: git's where the source is a checkout's top ("+dirty"
    with changes), VESPH_COMMIT where set, else "unknown" — also for a vesph tarball
    unpacked inside another project's checkout (it took that project's HEAD)."""
    env = {k: v for k, v in os.environ.items() if k != "VESPH_COMMIT"}

    def git(where: Path, *args: str) -> str:
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                              cwd=where, capture_output=True, text=True, check=True,
                              env=env).stdout.strip()

    outer, inner = tmp_path / "other_project", tmp_path / "other_project" / "vesph-0.1.0"
    inner.mkdir(parents=True)
    (inner / "CMakeLists.txt").write_text("# a tarball's\n")
    assert build_commit_of(inner, env) == "unknown"  # no git around it
    git(outer, "init", "-q")
    (outer / "README").write_text("another project\n")
    git(outer, "add", "README")
    git(outer, "commit", "-qm", "theirs")
    assert build_commit_of(inner, env) == "unknown"  # not the other project's HEAD
    git(inner, "init", "-q")
    git(inner, "add", "CMakeLists.txt")
    git(inner, "commit", "-qm", "ours")
    head = git(inner, "rev-parse", "--short", "HEAD")
    assert build_commit_of(inner, env) == head
    (inner / "CMakeLists.txt").write_text("# changed\n")
    assert build_commit_of(inner, env) == head + "+dirty"
    assert build_commit_of(inner, {**env, "VESPH_COMMIT": "abc1234"}) == "abc1234"
