"""Does this CPU have the instruction-set extensions vesph's CPU code was compiled for?

The core builds with -march=native by default (CMakeLists.txt), so an install made on one
machine and used from another (a shared file system of a render farm, a container image)
can hold AVX-512 instructions that the other CPU lacks: the extension module would die of an
illegal instruction on import, or later in a step. `check()` runs before the module loads
and turns that into an error that names what is missing and how to rebuild.
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

from vesph.errors import BackendError


def rebuild_hint(march: str) -> str:
    """How to get a build this CPU runs: here, or for a level every such CPU has."""
    level = "x86-64-v2" if march in ("-march=x86-64-v3", "-march=x86-64-v4") else "x86-64-v3"
    what = "any x86-64 CPU since 2009, one particle at a time" if level == "x86-64-v2" else \
        "every CPU with AVX2 + FMA, with the 8-lane loops"
    return (f"rebuild on this machine (pip install .), or for {what}: VESPH_MARCH={level} "
            "pip install . (VESPH_CPU_CHECK=0 skips this check where the kernel does not list "
            "a feature the CPU has)")


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str] | None:
    """The CPU's feature flags as Linux lists them, or None where they cannot be read."""
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return None


def missing_features(required, flags: set[str] | None) -> list[str]:
    """The required features not in flags (none when the flags are unknown)."""
    if flags is None:
        return []
    return [f for f in required if f not in flags]


def check(flags: set[str] | None = None) -> None:
    """Raise BackendError when this CPU lacks an extension the CPU code was built for."""
    if os.environ.get("VESPH_CPU_CHECK", "1") == "0":
        return
    if flags is None and "vesph._core" in sys.modules:  # loaded, so it passed before
        return
    try:
        from vesph import _build
    except ImportError:  # a source tree without a build: nothing to compare
        return
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return
    missing = missing_features(_build.CPU_FEATURES, cpu_flags() if flags is None else flags)
    if missing:
        raise BackendError(
            f"vesph's CPU code was built with {_build.MARCH} for a CPU with "
            f"{', '.join(missing)}, which this CPU lacks: {rebuild_hint(_build.MARCH)}")
