"""Shared pieces of the validation cases: run settings, sampling a run over time, particle
measurements (fronts, neighbour counts, connection pairs, energies) and result files."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

import vesph
from vesph.provenance import git_commit
from vesph.scene import Scene, builtin_scene_path, load_scene
from vesph.simulation import _core

G = 9.81  # |gravity| of every validation scene (m/s^2)
GAMMA = 7.0  # Tait exponent (seed Eq. 3)


@dataclass
class Settings:
    """How a validation run is made: "quick" (coarse, CPU-friendly) or "full" resolution."""

    mode: str = "quick"  # "quick" | "full"
    backend: str = "cpu"  # "cpu" | "cuda" | "auto"
    threads: int | None = None  # CPU threads; None = all cores
    out: Path | None = None  # results folder (JSON + PNG); None = nothing written
    plots: bool = True
    log: Callable[[str], None] = field(default=lambda msg: None)  # progress lines


def scene(name: str, overrides: dict[str, Any] | None = None) -> Scene:
    """A shipped scene with frames off and the given dotted-key overrides."""
    over = {"simulation.output_interval": 0.0, **(overrides or {})}
    return load_scene(builtin_scene_path(name), overrides=over)


def simulation(scene_: Scene, settings: Settings) -> vesph.Simulation:
    return vesph.Simulation(scene_, backend=settings.backend, threads=settings.threads)


def sample(
    sim: vesph.Simulation,
    times: np.ndarray,
    measure: Callable[[vesph.Simulation], dict[str, float]],
    dt_floor: float = 0.02,
    max_removed: float = 0.05,
) -> tuple[dict[str, list[float]], str | None]:
    """Advance to each time and record measure(sim) (plus "t"); stop early when the run
    blows up: dt below dt_floor times its first value or more than max_removed of the fluid
    removed. Returns the series (lists by key) and the reason it stopped early, or None."""
    series: dict[str, list[float]] = {"t": []}
    dt0 = sim.dt
    n0 = sim.initial_fluid_count
    stopped = None
    for t in times:
        budget = int((float(t) - sim.time) / (dt_floor * dt0)) + 10
        sim.advance_to(float(t), max_steps=max(budget, 1))
        row = measure(sim)
        series["t"].append(sim.time)
        for key, value in row.items():
            series.setdefault(key, []).append(float(value))
        if sim.dt < dt_floor * dt0 or sim.time < float(t) - 1e-9:
            stopped = f"time step collapsed to {sim.dt:.3g} s at t = {sim.time:.3g} s"
        elif sim.removed_count > max_removed * n0:
            stopped = f"{sim.removed_count} of {n0} fluid particles left the domain"
        if stopped:
            break
    return series, stopped


def run_info(sim: vesph.Simulation, wall_s: float) -> dict[str, Any]:
    """What a run was: resolution, counts, backend, steps, wall time."""
    init = sim.initial
    return {
        "dp": init.dp,
        "h": init.h,
        "c0": init.c0,
        "fluid": sim.initial_fluid_count,
        "boundary": sim.boundary_count,
        "removed": sim.removed_count,
        "steps": sim.step_count,
        "end_time": sim.time,
        "backend": sim.backend,
        "device": sim.device,
        "wall_s": round(wall_s, 3),
    }


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.s = time.perf_counter() - self.t0


# ----------------------------------------------------------------------------- measurements


def neighbour_counts(x: np.ndarray, radius: float, subset: np.ndarray | None = None) -> np.ndarray:
    """Number of other particles within `radius` of each particle of `subset` (all by
    default), by a cell list of `radius`-wide cells (exact, brute force inside 27 cells)."""
    x = np.asarray(x, dtype=np.float64)
    idx = np.arange(len(x)) if subset is None else np.asarray(subset)
    if len(x) == 0 or len(idx) == 0:
        return np.zeros(len(idx), dtype=np.int64)
    lo = x.min(axis=0)
    cell = np.floor((x - lo) / radius).astype(np.int64)
    dims = cell.max(axis=0) + 3
    key = (cell[:, 0] + 1) + dims[0] * ((cell[:, 1] + 1) + dims[1] * (cell[:, 2] + 1))
    order = np.argsort(key, kind="stable")
    skey = key[order]
    counts = np.zeros(len(idx), dtype=np.int64)
    r2 = radius * radius
    for dz in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                k = key[idx] + dx + dims[0] * (dy + dims[1] * dz)
                start = np.searchsorted(skey, k, side="left")
                stop = np.searchsorted(skey, k, side="right")
                width = stop - start
                for m in range(int(width.max(initial=0))):
                    has = width > m
                    j = order[start[has] + m]
                    i = idx[has]
                    d2 = ((x[i] - x[j]) ** 2).sum(axis=1)
                    counts[has] += (d2 < r2) & (i != j)
    return counts


def connected_front(x: np.ndarray, radius: float, min_neighbours: int = 3, axis: int = 0) -> float:
    """Largest coordinate along `axis` of a particle with at least `min_neighbours` others
    within `radius`: the front of the connected liquid, ignoring detached droplets."""
    order = np.argsort(-x[:, axis])
    for start in range(0, len(order), 256):
        cand = order[start : start + 256]
        near = np.nonzero(x[:, axis] >= x[cand[-1], axis] - radius)[0]  # candidates' neighbours
        local = np.searchsorted(near, cand, sorter=None)
        ok = neighbour_counts(x[near], radius, local) >= min_neighbours
        if ok.any():
            return float(x[cand[np.argmax(ok)], axis])
    return float(x[:, axis].max())


def lattice_pairs(x0: np.ndarray, dp: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i < j) of initial particles within `radius` (those at it too, to the core's
    connection_radius_slack, as the core takes them): the fluid connections (SPEC §1 builds
    them at t = 0 from the initial positions, which sit on a dp lattice)."""
    reach2 = (radius * (1.0 + _core().connection_radius_slack)) ** 2
    ijk = np.rint((x0 - x0.min(axis=0)) / dp).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = ijk[:, 0] + dims[0] * (ijk[:, 1] + dims[1] * ijk[:, 2])
    order = np.argsort(key)
    skey = key[order]
    reach = int(math.floor(radius / dp))
    first, second = [], []
    for dz in range(-reach, reach + 1):
        for dy in range(-reach, reach + 1):
            for dx in range(-reach, reach + 1):
                # Each offset once (lexicographically positive), within the radius.
                if (dx, dy, dz) <= (0, 0, 0) or (dx * dx + dy * dy + dz * dz) * dp**2 > reach2:
                    continue
                target = ijk + np.array([dx, dy, dz])
                inside = np.all((target >= 0) & (target < dims), axis=1)
                tkey = target[:, 0] + dims[0] * (target[:, 1] + dims[1] * target[:, 2])
                pos = np.clip(np.searchsorted(skey, tkey), 0, len(skey) - 1)
                hit = inside & (skey[pos] == tkey)
                first.append(np.nonzero(hit)[0])
                second.append(order[pos[hit]])
    if not first:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(first), np.concatenate(second)


def compression_energy(rho: np.ndarray, rho0: float, B: float, mass: float) -> float:
    """Elastic energy of the weakly compressible fluid, sum_i m e(rho_i) with
    e(rho) = int_rho0^rho P/rho'^2 drho' for the Tait EOS, x = rho/rho0:
    e = (B/rho0) ((x^(gamma-1) - 1)/(gamma-1) + 1/x - 1)  (>= 0, zero at rest density)."""
    x = np.asarray(rho, dtype=np.float64) / rho0
    e = (B / rho0) * ((x ** (GAMMA - 1.0) - 1.0) / (GAMMA - 1.0) + 1.0 / x - 1.0)
    return float(mass * e.sum())


def interp_at(t_ref: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Simulated curve y(t) at the reference times (linear); NaN outside the simulated range."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    out = np.interp(t_ref, t, y)
    out[(t_ref < t[0]) | (t_ref > t[-1])] = np.nan
    return out


# ----------------------------------------------------------------------------- results


def result_header(case: str, settings: Settings, wall_s: float, device: str) -> dict[str, Any]:
    return {
        "case": case,
        "mode": settings.mode,
        "backend": settings.backend,
        "device": device,
        "threads": settings.threads,
        "vesph": vesph.__version__,
        "commit": git_commit(),
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "wall_s": round(wall_s, 2),
    }


def finish(case: str, settings: Settings, wall_s: float, device: str, plot, **fields) -> dict:
    """A case's result: the header, its fields, and (plots on) the plot files."""
    result = {**result_header(case, settings, wall_s, device), **fields}
    if settings.plots:
        result["plots"] = plot(result, settings)
    return result


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def round_series(values: list[float], digits: int = 6) -> list[float]:
    return [float(f"{v:.{digits}g}") if v is not None and math.isfinite(v) else None
            for v in values]


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write atomically (temporary name, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_clean(data), indent=1) + "\n")
    os.replace(tmp, path)


def read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def pyplot():
    """matplotlib's pyplot on the Agg backend (matplotlib is the optional `plot` extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "savefig.dpi": 110, "font.size": 9,
                         "axes.grid": True, "grid.alpha": 0.3,
                         "figure.constrained_layout.use": True})
    return plt


def save_figure(fig, settings: Settings, name: str) -> str | None:
    """Save a figure as out/<name>.png (atomically); returns the file name."""
    if settings.out is None:
        return None
    settings.out.mkdir(parents=True, exist_ok=True)
    path = settings.out / f"{name}.png"
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, bbox_inches="tight")
    os.replace(tmp, path)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name
