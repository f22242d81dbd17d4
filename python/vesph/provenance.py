"""Where a result came from: the source commit, for benchmark and validation records."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path


def git_commit() -> str:
    """Short commit of the source tree ("+dirty" with uncommitted changes); VESPH_COMMIT
    when set (a copied tree without .git, as on the GPU machine); else "unknown".

    An installed copy inside a checkout (`make install`'s .venv) takes the checkout's commit
    only while its Python files are the checkout's: an install of an older commit, or of
    another project's checkout, gave that checkout's HEAD. (The compiled core cannot be
    compared: build_commit says which commit it was built from.)"""
    if os.environ.get("VESPH_COMMIT"):
        return os.environ["VESPH_COMMIT"]
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, check=True,
                              cwd=here, timeout=10).stdout.strip()

    try:
        top = Path(git("rev-parse", "--show-toplevel"))
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
        try:
            git("ls-files", "--error-unmatch", "--", "__init__.py")
        except subprocess.CalledProcessError:  # not the checkout's own package
            if not _same_sources(here, top / "python" / "vesph"):
                return "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _same_sources(installed: Path, tree: Path) -> bool:
    """The installed package's .py files are the tree's, by name and bytes (_build.py is
    the build's own)."""
    def sources(root: Path) -> dict[str, Path]:
        return {str(p.relative_to(root)): p for p in root.rglob("*.py")
                if "__pycache__" not in p.parts and p.relative_to(root) != Path("_build.py")}

    mine, theirs = sources(installed), sources(tree)
    return bool(mine) and mine.keys() == theirs.keys() and all(
        mine[k].read_bytes() == theirs[k].read_bytes() for k in mine)


def _build_value(name: str) -> str:
    """A value vesph/_build.py (written by CMake) holds; "unknown" without it or an older one
    without the name. Read without loading the extension module."""
    try:
        from vesph import _build
    except ImportError:
        return "unknown"
    return getattr(_build, name, "unknown")


def build_march() -> str:
    """The -march the CPU code was built with."""
    return _build_value("MARCH")


def build_commit() -> str:
    """The commit the compiled core was built from ("+dirty" with uncommitted changes): the
    Python files' commit (git_commit) can be newer than the last build's."""
    return _build_value("COMMIT")


def cpu_build() -> dict:
    """What the CPU backend was built as: its -march and the instruction set of its 8-lane
    loops ("AVX-512VL", "AVX2", or "" for none), so a CPU timing says which code it timed."""
    from vesph.simulation import _core

    return {"march": build_march(), "lanes": _core().cpu_lane_isa()}
