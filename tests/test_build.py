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
    # The build records the commit it was built from (vesph info, bench records): the
    # checkout's, "+dirty" with uncommitted changes.
    def git(*args):
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=ROOT,
                              check=True).stdout.strip()

    commit = git("rev-parse", "--short", "HEAD") + (
        "+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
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
assert build_commit() == COMMIT, (build_commit(), COMMIT)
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
    run = subprocess.run([sys.executable, "-c", check.replace("COMMIT", repr(commit))], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(target)}, cwd=tmp_path,
                         timeout=600)
    assert run.returncode == 0 and run.stdout.startswith("ok"), run.stdout + run.stderr
