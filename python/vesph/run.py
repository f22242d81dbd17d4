"""`vesph run`: a scene simulated to its end time, frames and run.json written as it goes.

Frames are written by a background thread while the solver steps on (the solver releases
the GIL), every file atomically (temp file, then rename), and run.json is rewritten after
each frame, so a killed run leaves only whole files behind.
"""

from __future__ import annotations

import math
import platform
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from vesph import io
from vesph.scene import Scene
from vesph.simulation import Simulation


def _frame_fields(sim: Simulation) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    return sim.positions(), {
        "velocity": sim.velocities(),
        "density": sim.densities(),
        "pressure": sim.pressures(),
        "id": sim.ids().astype(np.int32),
    }


def run_metadata(sim: Simulation) -> dict:
    """Everything about a run that does not change as it steps."""
    init = sim.initial
    scene = sim.scene
    return {
        "vesph_version": _version(),
        "scene": scene.to_dict(),
        "scene_file": str(scene.source),
        "backend": sim.backend,
        "device": sim.device,
        "host": platform.node(),
        "dp": init.dp,
        "h": init.h,
        "c0": init.c0,
        "rho0": init.rho0,
        "mass": init.mass,
        "dt_fixed": init.dt_fixed,
        "cfl": init.cfl,
        "connection_radius": init.connection_radius,
        "domain": {
            "min": [float(v) for v in init.domain_min],
            "max": [float(v) for v in init.domain_max],
            "walls": list(init.walls),
        },
        "fluid_count_initial": sim.initial_fluid_count,
        "boundary_count": sim.boundary_count,
        "bytes_allocated": sim.bytes_allocated,
    }


def _version() -> str:
    from vesph import __version__

    return __version__


class _Progress:
    """A rich progress bar over simulated time (steps/s and ETA in the columns)."""

    def __init__(self, end_time: float, enabled: bool, label: str):
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import (BarColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self._p = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(),
            TextColumn("t={task.completed:.4f}/{task.total:.4f} s"),
            TextColumn("{task.fields[rate]:>8.1f} steps/s"),
            TextColumn("step {task.fields[step]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), transient=False)
        self._task = self._p.add_task(label, total=end_time, rate=0.0, step=0)
        self._p.start()

    def update(self, t: float, step: int, rate: float) -> None:
        if self.enabled:
            self._p.update(self._task, completed=t, step=step, rate=rate)

    def close(self) -> None:
        if self.enabled:
            self._p.stop()


def run_scene(scene: Scene, out_dir: str | Path | None = None, backend: str = "auto",
              end_time: float | None = None, fmt: str | None = None, progress: bool = True,
              threads: int | None = None) -> dict:
    """Simulates `scene` to its end time; returns the run.json contents."""
    t_wall0 = time.perf_counter()
    sim = Simulation(scene, backend=backend, threads=threads)
    init = sim.initial
    t_end = float(end_time if end_time is not None else init.end_time)
    fmt = fmt or scene.output.format
    out = Path(out_dir) if out_dir is not None else Path("runs") / scene.name
    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)

    meta = run_metadata(sim)
    meta.update({"end_time": t_end, "format": fmt, "frames": [], "boundary_file": None,
                 "status": "running"})
    if scene.output.boundary and sim.boundary_count > 0:
        name = f"frames/boundary.{fmt}"
        bpos = sim.boundary_positions()
        ids = np.arange(sim.initial_fluid_count, sim.initial_fluid_count + len(bpos),
                        dtype=np.int32)
        io.write_frame(out / name, bpos, {"id": ids}, fmt)
        meta["boundary_file"] = name
    io.write_json_atomic(out / "run.json", meta)

    interval = init.output_interval
    writer = ThreadPoolExecutor(max_workers=1)
    pending: Future | None = None
    bar = _Progress(t_end, progress, scene.name)
    step_wall = 0.0

    def emit_frame() -> None:
        nonlocal pending
        index = len(meta["frames"])
        name = f"frames/fluid_{index:06d}.{fmt}"
        positions, fields = _frame_fields(sim)
        if pending is not None:
            pending.result()  # one frame in flight at a time; re-raises write errors
        meta["frames"].append({"index": index, "time": sim.time, "step": sim.step_count,
                               "file": name, "fluid_count": int(len(positions))})
        record = {**meta, "frames": list(meta["frames"])}

        def write() -> None:
            io.write_frame(out / name, positions, fields, fmt)
            io.write_json_atomic(out / "run.json", record)

        pending = writer.submit(write)

    try:
        if interval > 0:
            emit_frame()
        next_out = interval if interval > 0 else math.inf
        while sim.time < t_end:
            target = min(next_out, t_end)
            t0 = time.perf_counter()
            steps0 = sim.step_count
            # Advance in slices so the progress bar moves during long intervals.
            while sim.time < target:
                sim.advance_to(target, max_steps=max(1, 200))
                bar.update(sim.time, sim.step_count,
                           (sim.step_count - steps0) / max(time.perf_counter() - t0, 1e-9))
            step_wall += time.perf_counter() - t0
            if interval > 0 and sim.time >= next_out - 1e-12:
                emit_frame()
                next_out = interval * (math.floor(sim.time / interval + 1e-9) + 1)
        if interval > 0 and meta["frames"][-1]["step"] != sim.step_count:
            emit_frame()
        if pending is not None:
            pending.result()
    finally:
        bar.close()
        writer.shutdown(wait=True)

    meta.update({
        "status": "finished",
        "time": sim.time,
        "steps": sim.step_count,
        "fluid_count": sim.fluid_count,
        "removed_count": sim.removed_count,
        "connections": sim.connection_stats(),
        "wall_time_s": time.perf_counter() - t_wall0,
        "step_time_s": step_wall,
        "ms_per_step": 1e3 * step_wall / max(sim.step_count, 1),
    })
    io.write_json_atomic(out / "run.json", meta)
    meta["out_dir"] = str(out)
    return meta
