"""Where a result came from: the source commit, for benchmark and validation records."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path


def git_commit() -> str:
    """Short commit of the source tree ("+dirty" with uncommitted changes); VESPH_COMMIT
    when set (a copied tree without .git, as on the GPU machine); else "unknown"."""
    if os.environ.get("VESPH_COMMIT"):
        return os.environ["VESPH_COMMIT"]
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True, cwd=here, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True, cwd=here,
                               timeout=10).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def build_march() -> str:
    """The -march the CPU code was built with (vesph/_build.py, written by CMake; "unknown"
    without it). Read without loading the extension module."""
    try:
        from vesph import _build
    except ImportError:
        return "unknown"
    return _build.MARCH


def cpu_build() -> dict:
    """What the CPU backend was built as: its -march and the instruction set of its 8-lane
    loops ("AVX-512VL", "AVX2", or "" for none), so a CPU timing says which code it timed."""
    from vesph.simulation import _core

    return {"march": build_march(), "lanes": _core().cpu_lane_isa()}
