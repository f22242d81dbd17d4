"""`vesph run`: a scene simulated to its end time, frames, checkpoints and run.json written
as it goes.

What survives a kill (kill -9 included): every file is written to a temp name and renamed,
so frames, run.json and checkpoints are whole or absent; `vesph run --resume DIR` goes on
from the last checkpoint (on the CPU bitwise as if never stopped), and removes what a kill
left of a file being written. Ctrl-C / SIGTERM finish the current step, write the frame
and a checkpoint, and exit 130 / 143; that frame, off the output times, is left out when
the run is resumed (the next one takes its number), so a resumed run's frames are those
of a run never stopped. Resuming a finished run does nothing. A numerical
blow-up (non-finite values, a particle faster than c0, a collapsed time step) stops the
run at the next frame, keeping the last good frame and checkpoint.

Under `mpirun -n K` (`ranks` of vesph.distributed) the run is a `DistributedSimulation`:
every rank steps its slab, rank 0 writes the files and shows the bar, and the decisions that
end a run (a signal, a blow-up) are taken on every rank alike, so none is left waiting.
"""

from __future__ import annotations

import json
import math
import platform
import re
import signal
import threading
import time
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from vesph import io
from vesph.checkpoint import BY_ID_FORMAT, CheckpointError, read_checkpoint, write_checkpoint
from vesph.distributed import DistributedError, DistributedSimulation, SerialRanks
from vesph.errors import VesphError, VesphWarning
from vesph.provenance import cpu_build
from vesph.scene import Scene, scene_from_dict
from vesph.simulation import Simulation, check_memory, step_count_warning

CHECKPOINT = "checkpoint.npz"


class RunInterrupted(VesphError):
    """The run stopped on a signal after saving; `exit_code` is 128 + the signal."""

    all_ranks = True  # every rank of a decomposed run raises it
    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


class InstabilityError(VesphError):
    """The simulation blew up; the last good frame and checkpoint are kept."""

    all_ranks = True


class ResumeError(VesphError):
    """A resume asked to change what the run was started with."""

    all_ranks = True  # every rank reads the same checkpoint header


def _version() -> str:
    from vesph import __version__

    return __version__


def run_metadata(sim: Simulation | DistributedSimulation) -> dict:
    """Everything about a run that does not change as it steps."""
    init = sim.initial
    return {
        "vesph_version": _version(),
        "scene": sim.scene.to_dict(),
        "scene_file": str(sim.scene.source),
        "mesh_files": sim.scene.mesh_files(),
        "backend": sim.backend,
        "device": sim.device,
        "cpu_build": cpu_build() if sim.backend == "cpu" else None,
        "host": platform.node(),
        "dp": init.dp, "h": init.h, "c0": init.c0, "rho0": init.rho0, "mass": init.mass,
        "dt_fixed": init.dt_fixed, "cfl": init.cfl,
        "connection_radius": init.connection_radius,
        "domain": {"min": [float(v) for v in init.domain_min],
                   "max": [float(v) for v in init.domain_max], "walls": list(init.walls)},
        "fluid_count_initial": sim.initial_fluid_count,
        "boundary_count": sim.boundary_count,
        "moving_bodies": len(init.bodies),
        "bytes_allocated": sim.bytes_allocated,
        "ranks": getattr(getattr(sim, "ranks", None), "size", 1),
    }


def moving_mask(sim: Simulation | DistributedSimulation) -> np.ndarray:
    """Each boundary particle's moving body (M,) int32, 0 for the fixed ones."""
    bodies = getattr(sim, "boundary_bodies", None)
    return bodies() if bodies else np.zeros(sim.boundary_count, np.int32)


class _Progress:
    """A rich progress bar over simulated time (steps/s and ETA in the columns)."""

    def __init__(self, start: float, end_time: float, enabled: bool, label: str):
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
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
        self._task = self._p.add_task(label, total=end_time, completed=start, rate=0.0,
                                      step=0)
        self._p.start()

    def update(self, t: float, step: int, rate: float) -> None:
        if self.enabled:
            self._p.update(self._task, completed=t, step=step, rate=rate)

    def close(self) -> None:
        if self.enabled:
            self._p.stop()


class _Signals:
    """SIGINT/SIGTERM set a flag the loop checks between slices of steps."""

    def __init__(self):
        self.received: int | None = None
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):  # noqa: ARG002
        self.received = signum

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _read_resume(out: Path) -> tuple[dict, dict, dict]:
    state, header = read_checkpoint(out / CHECKPOINT)
    try:
        meta = json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        meta = None
    if not isinstance(meta, dict) or not _frame_list(meta.get("frames")):
        # run.json lost or damaged: the checkpoint alone is enough to go on, and its list of
        # frames (or, from an older checkpoint, the frame files on disk) keeps the numbering.
        frames = header.get("frames")
        if frames is None:
            frames = [{"index": e.index, "time": None, "step": None,
                       "file": e.file.relative_to(out).as_posix()}
                      for e in io._glob_frames(out)]
        meta = {"frames": frames, "resumed": header.get("resumed", 0)}
    return state, header, meta


def _remedy(problem: str) -> str:
    """What to try after a blow-up: a flow faster than c0 also needs a faster c0."""
    if "speed of sound" in problem:
        return ("try a larger fluid.c0 or fluid.coef_sound, or a smaller simulation.cfl or "
                "simulation.dt")
    return "try a smaller simulation.cfl or simulation.dt"


def _reached(time, end_time) -> bool:
    """Is a run that stopped at `time` at its end time already?"""
    try:
        return float(time) >= float(end_time) * (1.0 - 1e-12)
    except (TypeError, ValueError):
        return False


def _frame_list(frames) -> bool:
    """Is this run.json's "frames" a list of {index, file, step, ...} records?"""
    return isinstance(frames, list) and all(
        isinstance(f, dict) and isinstance(f.get("index"), int)
        and isinstance(f.get("file"), str) and isinstance(f.get("step"), (int, type(None)))
        for f in frames)


# The temporary files of io.atomic_open (".NAME.XXXXXXXX.tmp") for vesph's own files.
_RUN_FILES = (r"fluid_\d+\.(vtp|ply)|bodies_\d+\.(vtp|ply)|boundary\.(vtp|ply)|run\.json|"
              r"checkpoint\.npz")


def remove_temp_files(out: Path) -> None:
    """Deletes what a run killed mid-write (kill -9, power lost) left of a frame, run.json
    or the checkpoint: their temporary files, never renamed over the real ones."""
    for folder in (out, out / "frames"):
        io.remove_temp_files(folder, _RUN_FILES)


def remove_stale_frames(out: Path) -> None:
    """Deletes the frame files of an earlier run in `out` (frames/fluid_NNNNNN.vtp|ply and
    frames/boundary.vtp|ply, vesph's own names only), so a new run's series is not mixed
    with them, and its checkpoint, so a later --resume cannot continue the old run over the
    new one's frames."""
    stale = [e.file for e in io._glob_frames(out)]
    stale += [out / "frames" / f"boundary.{fmt}" for fmt in ("vtp", "ply")]
    stale += [p for p in (out / "frames").glob("bodies_*.*")
              if re.fullmatch(r"bodies_\d+\.(vtp|ply)", p.name)]
    stale.append(out / CHECKPOINT)
    for path in stale:
        path.unlink(missing_ok=True)


def run_scene(scene: Scene | None = None, out_dir: str | Path | None = None,
              backend: str = "auto", end_time: float | None = None, fmt: str | None = None,
              progress: bool = True, threads: int | None = None,
              resume: bool = False, ranks: SerialRanks | None = None) -> dict:
    """Simulates `scene` to its end time (or, with resume, continues the run in
    `out_dir` from its checkpoint); returns the run.json contents.

    `ranks` (vesph.distributed.make_ranks()) with more than one rank decomposes the run;
    call it on every rank. A checkpoint of a decomposed run resumes on any number of ranks,
    one included."""
    t_wall0 = time.perf_counter()
    ranks = ranks if ranks is not None else SerialRanks()
    root = ranks.rank == 0
    state = None
    if resume:
        out = Path(out_dir)
        loaded = ranks.root_call(lambda: _read_resume(out))
        state = loaded[0] if root else None
        header, meta = ranks.bcast(loaded[1:] if root else None)
        scene = scene_from_dict(header["scene"], source=header.get("scene_file", str(out)))
        now = scene.mesh_files()
        for path, digest in (header.get("mesh_files") or {}).items():
            if now.get(path) != digest:
                raise ResumeError(f"{out}: the mesh file {path} changed since the run started "
                                  f"(its sha256 is not the run's): a resume needs the file the "
                                  f"run was made from")
        end_time = end_time if end_time is not None else header.get("end_time")
        if fmt and header.get("format") and fmt != header["format"]:
            raise ResumeError(f"{out}: the run writes {header['format']} frames; a resume "
                              f"keeps its format (got {fmt!r}), give no --format")
        fmt = fmt or header.get("format")
    else:
        out = Path(out_dir) if out_dir is not None else Path("runs") / scene.name
    ranks.root_call(lambda: io.probe_output_dir(out, "frames"))
    ranks.root_call(lambda: remove_temp_files(out))
    if resume and meta.get("status") == "finished" and (
            _reached(meta.get("time"), end_time) or meta.get("stopped_early")):
        return {**meta, "out_dir": str(out), "already_finished": True}
    t_checkpoint = header.get("time") if resume else None
    # Refused: an end before the checkpoint, unless the checkpoint is its run's end (written
    # by the step that passed it) and the end asked for is that run's (nothing left to do).
    if isinstance(t_checkpoint, (int, float)) and end_time is not None and not _reached(
            end_time, t_checkpoint) and not (_reached(t_checkpoint, header.get("end_time"))
                                             and _reached(end_time, header.get("end_time"))):
        raise ResumeError(f"{out}: --end-time {end_time:g} s is before the checkpoint at "
                          f"t={t_checkpoint:.6g} s, where the resume would start (give a "
                          f"later --end-time)")
    by_id = ranks.size > 1 or (resume and header.get("checkpoint_format") == BY_ID_FORMAT)
    if by_id:  # (a Simulation checks the memory itself)
        ranks.root_call(lambda: check_memory(scene, backend))
        try:
            sim = DistributedSimulation(scene, backend=backend, threads=threads, ranks=ranks,
                                        state=state if resume else None)
        except DistributedError as exc:  # the checkpoint's state does not fit: name the file
            if not resume:
                raise
            error = CheckpointError(f"{out / CHECKPOINT}: {exc}")
            error.all_ranks = getattr(exc, "all_ranks", False)  # raised on every rank alike
            raise error from exc
    else:
        sim = Simulation(scene, backend=backend, threads=threads)
    if not resume:  # only now: a run refused above (backend, memory) leaves the old one whole
        ranks.root_call(lambda: remove_stale_frames(out))
    init = sim.initial
    t_end = float(end_time if end_time is not None else init.end_time)
    if root and (msg := step_count_warning(init, sim.time, t_end)) is not None:
        warnings.warn(msg, VesphWarning, stacklevel=2)
    fmt = fmt or scene.output.format
    interval = init.output_interval
    every = scene.output.checkpoint_every
    moving = moving_mask(sim)  # each boundary particle's moving body, 0: fixed

    if resume:
        if not by_id:
            try:
                sim.load_state(state)
            except VesphError as exc:
                raise CheckpointError(f"{out / CHECKPOINT}: {exc}") from exc
        # Frames past the checkpoint are made again; those of unknown step (found on disk)
        # are kept, and the numbering goes on after them. The frame an interruption wrote
        # off the output times goes, as does a finished run's frame at an end time off them
        # when the run is taken on: its number is the next frame's, so the frames are those
        # of a run never stopped.
        frames = [f for f in meta.get("frames", [])
                  if (f.get("step") is None or f["step"] <= sim.step_count)
                  and not f.get("interrupted") and not f.get("end")]
        resumed = int(meta.get("resumed") or 0) + 1
        meta = {**run_metadata(sim), **{k: v for k, v in meta.items() if k in ("boundary_file",)}}
        meta["frames"] = frames
        meta["resumed"] = resumed
        meta["checkpoint"] = {"file": CHECKPOINT, "time": sim.time, "step": sim.step_count}
    else:
        meta = run_metadata(sim)
        meta.update({"frames": [], "boundary_file": None})
        if scene.output.boundary and sim.boundary_count > 0:
            # The fixed boundary particles, once (a moving body's are in every frame's
            # bodies file).
            name = f"frames/boundary.{fmt}"
            fixed = moving == 0
            ids = sim.initial_fluid_count + np.nonzero(fixed)[0].astype(np.int32)
            if root:
                io.write_frame(out / name, sim.boundary_positions()[fixed], {"id": ids}, fmt)
            meta["boundary_file"] = name
    meta.update({"end_time": t_end, "format": fmt, "status": "running"})
    if isinstance((meta.get("scene") or {}).get("simulation"), dict):
        meta["scene"]["simulation"]["end_time"] = t_end  # --end-time: the scene as it ran

    def write_json(record: dict) -> None:
        if root:  # a decomposed run: rank 0 writes every file
            io.write_json_atomic(out / "run.json", record)

    write_json(meta)

    writer = ThreadPoolExecutor(max_workers=1)
    pending: list[Future] = []
    unwritten: set[int] = set()  # frames whose write failed: not listed in run.json
    bar = _Progress(sim.time, t_end, progress and root, scene.name)

    def wait_writes() -> None:
        while pending:
            pending.pop(0).result()  # re-raises write errors

    def save_checkpoint() -> None:
        wait_writes()
        header = {"scene": scene.to_dict(), "scene_file": str(scene.source), "end_time": t_end,
                  "mesh_files": meta["mesh_files"], "format": fmt, "time": sim.time,
                  "step": sim.step_count,
                  "backend": sim.backend, "ranks": ranks.size,
                  "frames": meta["frames"], "resumed": meta.get("resumed", 0)}
        state = sim.save_state()  # collective in a decomposed run: the global state on rank 0
        if root:
            write_checkpoint(out / CHECKPOINT, state, header, by_id=by_id)
        meta["checkpoint"] = {"file": CHECKPOINT, "time": sim.time, "step": sim.step_count}
        write_json(meta)

    moving_ids = sim.initial_fluid_count + np.nonzero(moving)[0].astype(np.int32)

    def emit_frame(force_checkpoint: bool = False, interrupted: bool = False,
                   end: bool = False) -> None:
        problem = sim.health()
        if problem:
            good = meta["frames"][-1]["file"] if meta["frames"] else "none"
            ck = meta.get("checkpoint", {}).get("time")
            raise InstabilityError(
                f"numerical blow-up at t={sim.time:.6g} s, step {sim.step_count}: {problem}; "
                f"last good frame {good}, checkpoint at t={ck if ck is not None else 'none'} "
                f"({_remedy(problem)})")
        index = meta["frames"][-1]["index"] + 1 if meta["frames"] else 0
        name = f"frames/fluid_{index:06d}.{fmt}"
        positions = sim.positions()  # a decomposed run gathers them on rank 0
        fields = {"velocity": sim.velocities(), "density": sim.densities(),
                  "pressure": sim.pressures(), "id": sim.ids().astype(np.int32)}
        bodies_name = f"frames/bodies_{index:06d}.{fmt}" if moving.any() else None
        if bodies_name:  # the moving obstacles' particles where they are now
            bodies_pos = sim.boundary_positions()[moving > 0]
            bodies_fields = {"id": moving_ids, "body": moving[moving > 0]}
        floating = getattr(sim, "floating_bodies", list)()
        wait_writes()  # one frame in flight at a time
        meta["frames"].append({"index": index, "time": sim.time, "step": sim.step_count,
                               "file": name, "fluid_count": int(sim.fluid_count),
                               **({"bodies": bodies_name} if bodies_name else {}),
                               **({"floating": floating} if floating else {}),
                               **({"interrupted": True} if interrupted else {}),
                               **({"end": True} if end else {})})
        record = {**meta, "frames": list(meta["frames"])}

        def write() -> None:
            try:
                io.write_frame(out / name, positions, fields, fmt)
                if bodies_name:
                    io.write_frame(out / bodies_name, bodies_pos, bodies_fields, fmt)
            except BaseException:
                unwritten.add(index)
                raise
            io.write_json_atomic(out / "run.json", record)

        if root:
            pending.append(writer.submit(write))
        if force_checkpoint or (every > 0 and index % every == 0):
            save_checkpoint()

    step_wall = 0.0
    steps_at_start = sim.step_count
    try:
        with _Signals() as sigs:
            if interval > 0 and not meta["frames"]:
                emit_frame()
            next_out = (interval * (math.floor(sim.time / interval + 1e-9) + 1)
                        if interval > 0 else math.inf)
            slice_steps = 4
            stop: int | None = None  # the signal, once every rank knows of it
            # Nothing left to simulate: the run stops (checked where a frame or the health
            # check has just read the state, so it costs no copy), unless within a step of
            # its end, which it then reaches.
            emptied = False

            def no_fluid_left() -> bool:
                return sim.fluid_count == 0 and t_end - sim.time > sim.dt

            while sim.time < t_end:
                target = min(next_out, t_end)
                t0 = time.perf_counter()
                s0 = sim.step_count
                # Slices of about 0.3 s of wall time: the bar moves and signals are seen.
                while sim.time < target and stop is None and not emptied:
                    ts = time.perf_counter()
                    sim.advance_to(target, max_steps=slice_steps)
                    took = time.perf_counter() - ts
                    slice_steps = int(min(max(slice_steps * 0.3 / max(took, 1e-4), 1), 10_000))
                    # Ranks agree on both: a signal seen by any, rank 0's slice length.
                    stop, slice_steps = ranks.agree_stop(sigs.received, slice_steps)
                    bar.update(sim.time, sim.step_count,
                               (sim.step_count - s0) / max(time.perf_counter() - t0, 1e-9))
                    if interval <= 0 and (problem := sim.health()):
                        raise InstabilityError(f"numerical blow-up at t={sim.time:.6g} s, "
                                               f"step {sim.step_count}: {problem}")
                    emptied = interval <= 0 and no_fluid_left()
                step_wall += time.perf_counter() - t0
                if stop is not None:
                    if interval > 0:  # flagged when off the output times (see resume)
                        emit_frame(force_checkpoint=True,
                                   interrupted=sim.time < next_out - 1e-12)
                    else:
                        save_checkpoint()
                    sig = stop
                    meta["status"] = "interrupted"
                    wait_writes()
                    write_json(meta)
                    raise RunInterrupted(
                        f"interrupted by {signal.Signals(sig).name} at t={sim.time:.6g} s "
                        f"(step {sim.step_count}); resume with: vesph run --resume {out}",
                        128 + sig)
                if interval > 0 and sim.time >= next_out - 1e-12:
                    emit_frame()
                    next_out = interval * (math.floor(sim.time / interval + 1e-9) + 1)
                    emptied = no_fluid_left()
                if emptied:
                    break
            if interval > 0 and meta["frames"][-1]["step"] != sim.step_count:
                emit_frame(end=True)  # off the output times: the end time is not on them
            # A checkpoint at the end, so `--resume --end-time T` takes the run on from where
            # it ended: the last one could be up to checkpoint_every frames back (with the
            # default 10 and fewer frames, at t = 0), whose frames the resume made again.
            if every > 0 and meta.get("checkpoint", {}).get("step") != sim.step_count:
                save_checkpoint()
            wait_writes()
    except InstabilityError:
        meta["status"] = "unstable"
        wait_writes()
        write_json(meta)
        raise
    except RunInterrupted:
        raise
    except Exception as exc:  # e.g. a frame write that failed (disk full): say so in run.json
        for future in pending:
            future.exception()  # let the writer finish; its error is the one raised below
        pending.clear()
        meta["frames"] = [f for f in meta["frames"] if f["index"] not in unwritten]
        meta["status"] = "failed"
        meta["error"] = " ".join(str(exc).split()) or type(exc).__name__
        try:
            write_json(meta)
        except OSError:
            pass  # the disk that failed may take nothing more
        raise
    finally:
        bar.close()
        writer.shutdown(wait=True)

    steps = sim.step_count - steps_at_start
    if emptied:
        meta["stopped_early"] = (f"every fluid particle left the domain by t={sim.time:.6g} s "
                                 f"(end time {t_end:g} s)")
    connections = sim.connection_stats()  # collective: brings a decomposed run's counts up to date
    meta.update({
        "status": "finished", "time": sim.time, "steps": sim.step_count,
        "fluid_count": sim.fluid_count, "removed_count": sim.removed_count,
        "connections": connections,
        "wall_time_s": time.perf_counter() - t_wall0, "step_time_s": step_wall,
        "ms_per_step": 1e3 * step_wall / max(steps, 1),
    })
    if by_id:
        meta["decomposition"] = sim.decomposition_stats()
    if root:  # frames a killed run wrote past its checkpoint that this resume did not reach
        io.remove_unwritten(out / "frames", r"(fluid|bodies)_\d+\.(vtp|ply)",
                            [out / f[k] for f in meta["frames"] for k in ("file", "bodies")
                             if k in f])
    write_json(meta)
    meta["out_dir"] = str(out)
    return meta
