"""`vesph check SCENE`: what a run of a scene would be, without running it.

The scene is validated and its initial state built as `vesph run` builds it (so every
error and warning a run would meet at its start comes here, in the same words); then the
particle counts, the resolution and connections, the speed of sound and the time step,
the steps and frames to the end time, the backend and the memory are printed (or, with
``--json``, written as one JSON object). A scene that would not fit in memory is summed up
from the estimates the memory check uses, then refused as `vesph run` would refuse it.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

from .errors import VesphWarning
from .scene import Scene


def summary(scene: Scene, backend: str = "auto", end_time: float | None = None
            ) -> dict[str, Any]:
    """The facts of a run of `scene` on `backend` to `end_time` (default: the scene's),
    as a JSON-able dict; ``fits`` says whether the host memory holds it (``why`` if not)."""
    from .initial import build_initial_state, estimate_connection_slots, wall_count, wall_layers
    from .simulation import (
        _available_ram,
        _core,
        adaptive_step_bound,
        fastest_body_speeds,
        is_floating,
        memory_need,
        memory_refusal,
        resolve_backend,
        step_count_warning,
        warn_initial_state,
    )

    name = resolve_backend(backend)
    sim, fluid = scene.simulation, scene.fluid
    need, (n_fluid, n_boundary), cells = memory_need(scene, name)
    avail = _available_ram()
    facts: dict[str, Any] = {
        "scene": scene.name, "source": scene.source, "backend": name,
        "cpu_threads": _core().openmp_threads() if name == "cpu" else None,
        "dp": sim.dp, "h": sim.h_factor * sim.dp, "wall_layers": wall_layers(sim.h_factor),
        "shapes": len(fluid.shapes), "obstacles": len(scene.domain.obstacles),
        "moving_obstacles": sum(o.moves for o in scene.domain.obstacles),
        "floating_obstacles": sum(o.floating is not None for o in scene.domain.obstacles),
        "connection_slots": estimate_connection_slots(scene),
        "grid_cells": cells, "host_bytes": need, "host_bytes_available": avail,
        "end_time": float(sim.end_time if end_time is None else end_time),
        "output_interval": sim.output_interval,
    }
    why = (memory_refusal(scene, need, (n_fluid, n_boundary), cells, avail)
           or _core_limits(scene, facts, name))
    if why is not None:
        facts.update(fits=False, why=why, fluid_particles=n_fluid,
                     boundary_particles=n_boundary, exact_counts=False)
        return facts
    init = build_initial_state(scene)
    warn_initial_state(init, scene)
    t_end = facts["end_time"]
    if (msg := step_count_warning(init, 0.0, t_end)) is not None:
        warnings.warn(msg, VesphWarning, stacklevel=2)
    walls = wall_count(scene)
    adaptive = init.dt_fixed <= 0
    dt, bound = adaptive_step_bound(init) if adaptive else (init.dt_fixed, None)
    interval = sim.output_interval
    on_grid = math.floor(t_end / interval + 1e-9) + 1 if interval > 0 else 0
    off_grid = interval > 0 and abs(t_end / interval - round(t_end / interval)) > 1e-9
    # (Prescribed motions only: a floating body's speed is the fluid's doing.)
    speeds = [v for v, m in zip(fastest_body_speeds(init), init.bodies) if not is_floating(m)]
    facts.update(
        fastest_obstacle=max(speeds) if speeds else None,
        fits=True, exact_counts=True, fluid_particles=init.fluid_count,
        boundary_particles=init.boundary_count, wall_particles=walls,
        obstacle_particles=init.boundary_count - walls, materials=len(init.materials),
        c0=init.c0, c0_from="fluid.c0" if fluid.c0 > 0 else "coef_sound",
        dt=dt, dt_adaptive=adaptive, steps=math.ceil(t_end / dt),
        dt_bound=bound,
        frames=on_grid + off_grid)  # (a run writes a frame at an end off the output times)
    return facts


def _core_limits(scene: Scene, facts: dict[str, Any], name: str) -> str | None:
    """Which of the core's limits a run meets once its initial state is built, in its
    words (connection slots a particle, neighbour-grid cells), or None."""
    from .simulation import _core, grid_cells

    core = _core()
    if facts["connection_slots"] > core.max_connection_slots:
        return (f"{scene.source}: fluid.connection_radius gives {facts['connection_slots']} "
                f"connections per particle (at most {core.max_connection_slots})")
    cells = max(grid_cells(scene, name))
    if cells > core.max_grid_cells:
        return (f"{scene.source}: the neighbour grid would have {cells} cells (at most "
                f"{core.max_grid_cells:.0f}): the domain is too large for this particle "
                f"spacing (domain.min, domain.max, simulation.dp)")
    return None


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return ""  # pragma: no cover


def report(facts: dict[str, Any]) -> str:
    """The summary as the lines `vesph check` prints."""
    f = facts
    about = "" if f["exact_counts"] else "about "
    boundary = f"{about}{f['boundary_particles']:,} boundary"
    if f["exact_counts"] and f["obstacles"]:
        moving = f.get("moving_obstacles", 0)
        boundary += (f" ({f['wall_particles']:,} in the walls, {f['obstacle_particles']:,} in "
                     f"{f['obstacles']} obstacle{'s' * (f['obstacles'] > 1)}"
                     + ("" if not moving else ", moving" if f["obstacles"] == 1 else
                        f", {moving} of them moving") + (
                         f", {f['floating_obstacles']} floating" if f.get("floating_obstacles")
                         else "") + ")")
    shapes = f"{f['shapes']} shape{'s' * (f['shapes'] > 1)}"
    lines = [f"{f['scene']} ({f['source']})",
             f"  particles   {about}{f['fluid_particles']:,} fluid in {shapes}, {boundary}",
             f"  resolution  dp = {f['dp']:g} m, h = {f['h']:g} m, walls {f['wall_layers']} "
             f"layers; {f['grid_cells']:,} grid cells; "
             + (f"{f['connection_slots']} connection slots a particle" if f["connection_slots"]
                else "no connections (Newtonian)")]
    if f["fits"]:
        step = (f"adaptive dt <= {f['dt_bound']} = {f['dt']:.3g} s: at least" if f["dt_adaptive"]
                else f"fixed dt = {f['dt']:.3g} s:")
        frames = (f"{f['frames']} frames (every {f['output_interval']:g} s)" if f["frames"]
                  else "no frames (output_interval = 0)")
        how = ("fluid.c0" if f["c0_from"] == "fluid.c0" else
               "coef_sound x max(sqrt(g H), the fastest particle's speed)")
        body = f.get("fastest_obstacle")
        if body is not None:  # what it pushes moves at its speed: a Mach number of its own
            how += f"; moving obstacles up to {body:.3g} m/s, {body / f['c0']:.2g} c0"
        lines += [f"  sound       c0 = {f['c0']:.4g} m/s ({how})",
                  f"  time        0 -> {f['end_time']:g} s, {step} {f['steps']:,} steps; "
                  f"{frames}"]
    threads = f" ({f['cpu_threads']} OpenMP threads)" if f["cpu_threads"] else ""
    avail = f["host_bytes_available"]
    lines += [f"  backend     {f['backend']}{threads}",
              f"  memory      about {_size(f['host_bytes'])} on the host"
              + (f" ({_size(avail)} available)" if avail is not None else "")
              + ("; the GPU's is checked when the run starts" if f["backend"] == "cuda" else "")]
    return "\n".join(lines)
