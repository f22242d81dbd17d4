"""`vesph bench`: the paper's Table 1 (sphere, c = 0.01, 100k..1M fluid particles) on the
chosen backends, plus the peer comparison case (a c = 0 dam break with h = 2 dp).

Time per step = neighbour grid + interactions + integration (the whole step), measured
after a warm-up as the median of many steps: CUDA events on the GPU, a steady clock on
the CPU.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import os
import platform
from pathlib import Path

import numpy as np

from vesph import __version__
from vesph.errors import BackendError, VesphError
from vesph.io import write_json_atomic
from vesph.provenance import build_commit, cpu_build, git_commit
from vesph.scene import builtin_scene_path, load_scene
from vesph.simulation import (Simulation, available_backends, check_memory,
                              resolve_backend)

# SPEC §3: dp = 0.2 (4 pi / (3 N))^(1/3) puts N fluid particles in the r = 0.2 sphere.
TABLE1 = {"100k": 100_000, "300k": 300_000, "500k": 500_000, "750k": 750_000, "1M": 1_000_000}
TABLE1_SIZES = ",".join(TABLE1)  # the default --sizes
# The paper's anchors (GTX 960 and i7-4790 OpenMP), ms/step.
PAPER_GPU = {"100k": 64.0, "1M": 670.0}
PAPER_CPU = {"100k": 461.0, "1M": 5368.0}


# Issue 7's cost case: every connection-control feature on (breaking, Clavet plasticity,
# merging); the sphere stays whole at these values, so the cost is the checks themselves.
CONTROL_OVERRIDES = {"fluid.break_stretch": 3.0, "fluid.yield_ratio": 0.1,
                     "fluid.plasticity_rate": 1.0, "fluid.merge": True}


def sphere_dp(n: int) -> float:
    return 0.2 * (4.0 * math.pi / (3.0 * n)) ** (1.0 / 3.0)


def _size(text: str) -> int:
    """'100k', '1.37M', '5000' -> a particle count; VesphError for anything but a count >= 1."""
    t = text.strip().lower()
    mult = 1
    if t.endswith("k"):
        mult, t = 1_000, t[:-1]
    elif t.endswith("m"):
        mult, t = 1_000_000, t[:-1]
    try:
        n = float(t) * mult
    except ValueError:
        n = math.nan
    if not (math.isfinite(n) and n >= 1):
        raise VesphError(f"particle count {text!r}: expected a number >= 1, optionally with "
                         "k or M (100k, 1.37M)")
    return int(n)


def _backends(text: str | None) -> list[str]:
    """--backends as backend names ("auto" resolved: the rows, --cpu-steps and the speed-up
    line go by the backend that ran); VesphError for one unknown, unavailable or repeated."""
    if text is None:
        return available_backends()
    try:
        names = [resolve_backend(b.strip()) for b in text.split(",")]
    except BackendError as exc:
        raise VesphError(f"--backends {text!r}: {exc}") from None
    if len(set(names)) < len(names):
        raise VesphError(f"--backends {text!r} names a backend twice (auto is "
                         f"{resolve_backend('auto')} here)")
    return names


def _labels(text: str) -> list[str]:
    """--sizes as its labels, each stripped ("100k, 1M"); '' (an unset variable) is no size
    (it ran the whole Table 1)."""
    return [t.strip() for t in text.split(",")]


def _table1_key(label: str) -> str | None:
    """Table 1's name of a size however it was written (1m, 1000000: the paper's column)."""
    n = _size(label)
    return next((k for k, v in TABLE1.items() if v == n), None)


def _knobs() -> dict[str, str]:
    """The environment settings that change the code timed (VESPH_*: docs/ARCHITECTURE.md's
    knobs; OMP_*/GOMP_*: threads, binding, waiting): two results files of one commit with
    different knobs said nothing of them."""
    return {k: v for k, v in sorted(os.environ.items())
            if k.startswith(("VESPH_", "OMP_", "GOMP_"))}


def _cpu_name() -> str:
    """The CPU model ('model name' of /proc/cpuinfo on Linux, where platform.processor()
    is empty), else what platform knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and ":" in line:
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _probe_json(path: Path) -> None:
    """Fails before the benchmark, in one line, when the results file cannot be written."""
    existed = path.exists()
    try:
        with open(path, "a"):
            pass
        if not existed:
            path.unlink()
    except OSError as exc:
        raise VesphError(f"--json {path}: cannot write the results ({exc.strerror or exc})"
                         ) from None


def dam_break_overrides(total: int) -> dict:
    """The peer case: DualSPHysics' 3D dam break style (scenes/dam_break.toml's settings:
    XSPH off, artificial viscosity 0.01, delta-SPH 0.1), c = 0, h = 2 dp, ~`total` particles.

    A column 0.4 x 0.67 x 0.3 m (x, y, z) in a 1.6 x 0.67 x 0.4 m tank walled on five faces;
    dp is chosen so fluid + boundary is about `total`.
    """
    tank = np.array([1.6, 0.67, 0.4])
    col = np.array([0.4, 0.67, 0.3])
    lo, hi = 1e-3, 0.05
    for _ in range(60):  # bisection on dp for the particle count (walls 4 layers at h = 2dp)
        dp = 0.5 * (lo + hi)
        layers = 4
        fluid = np.prod(np.floor(col / dp))
        inner = np.floor(tank / dp)
        outer = inner + np.array([2 * layers, 2 * layers, layers])
        n = fluid + np.prod(outer) - np.prod(inner)
        lo, hi = (dp, hi) if n > total else (lo, dp)
    return {
        "name": "dam_break_peer",
        "simulation.dp": float(dp), "simulation.h_factor": 2.0,
        # The scene's DualSPHysics-like settings: alpha, delta-SPH, the Verlet integrator
        # (the paper's step is unstable for water without XSPH).
        "fluid.correction": 0.0,
        "fluid.shapes.0.min": [0.0, 0.0, 0.0], "fluid.shapes.0.max": col.tolist(),
        "domain.min": [0.0, 0.0, 0.0], "domain.max": tank.tolist(),
    }


def interleaved(sims: dict, steps: int, reps: int, warmup: int = 20) -> dict:
    """A/B timing of several simulations (scripts/bench_*.py): each warmed up, then `reps`
    rounds that time `steps` steps of each in turn (the core's timed steps: CUDA events on
    the GPU), so a drift of the machine falls on all alike. The record's ms_per_step
    (median of the rounds' means) and runs_ms (every round's), by name, and its fluid and
    boundary counts."""
    ms = {k: [] for k in sims}
    for s in sims.values():
        s._solver.timed_steps(warmup)
    for _ in range(reps):
        for k, s in sims.items():
            ms[k].append(float(np.mean(s._solver.timed_steps(steps))))
    return {"fluid": {k: s.fluid_count for k, s in sims.items()},
            "boundary": {k: s.boundary_count for k, s in sims.items()},
            "ms_per_step": {k: float(np.median(v)) for k, v in ms.items()}, "runs_ms": ms}


def measure(scene, backend: str, steps: int, warmup: int, threads: int | None = None,
            settle: float = 0.0) -> dict:
    sim = Simulation(scene, backend=backend, threads=threads)
    if settle > 0.0:  # e.g. after the sphere landed: a disordered state, not the lattice
        sim.advance_to(settle)
    sim._solver.timed_steps(warmup)
    sim._solver.stage_times()  # the sums start with the timed steps
    ms = np.asarray(sim._solver.timed_steps(steps))
    # Mean wall time per step of each stage (CPU; the GPU's step is asynchronous).
    stages = {name: t / steps for name, t in sim._solver.stage_times()}
    total = sim.initial_fluid_count + sim.boundary_count
    return {
        "backend": sim.backend, "device": sim.device,
        "fluid": sim.initial_fluid_count, "boundary": sim.boundary_count,
        "dp": sim.initial.dp, "h": sim.initial.h,
        "integrator": scene.simulation.integrator,
        "density_update": scene.simulation.density_update,
        "walls": scene.simulation.boundary,
        "steps": int(steps), "warmup": int(warmup), "settle_s": float(settle),
        "ms_median": float(np.median(ms)), "ms_p10": float(np.percentile(ms, 10)),
        "ms_p90": float(np.percentile(ms, 90)), "ms_mean": float(ms.mean()),
        "stages_ms_mean": stages,
        "bytes_allocated": sim.bytes_allocated,
        "bytes_per_particle": sim.bytes_allocated / total,
        "connections_per_particle": sim.connection_stats()["connections_per_particle"],
    }


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    from vesph.cli import non_negative_float, non_negative_int, positive_int

    p.add_argument("--sizes", default=None,
                   help="fluid particle counts of the sphere and control cases, e.g. 100k,1M "
                        f"(default {TABLE1_SIZES})")
    p.add_argument("--backends", default=None,
                   help="cpu,cuda or auto (the GPU if found, else the CPU); default: all "
                        "available")
    p.add_argument("--steps", type=positive_int, default=100,
                   help="timed steps per size (default 100)")
    p.add_argument("--warmup", type=non_negative_int, default=10,
                   help="untimed steps before the timed ones (default 10)")
    p.add_argument("--cpu-steps", type=positive_int, default=None,
                   help="timed steps on the CPU backend (default: --steps)")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="CPU threads (default: OMP_NUM_THREADS, else all cores)")
    p.add_argument("--case", default="sphere", choices=["sphere", "control", "dambreak"],
                   help="sphere: the paper's Table 1; control: the same spheres with connection "
                        "control on (breaking, plasticity, merging); dambreak: the peer case "
                        "(c = 0, h = 2dp); default sphere")
    p.add_argument("--dambreak-particles", default=None,
                   help="particles of the dam break case, fluid and walls together (default "
                        "1.37M, DualSPHysics' published run)")
    p.add_argument("--density-update", default=None, choices=["seed", "symplectic"],
                   help="the Euler step's density update (implies --integrator euler unless "
                        "given; default: the case's own)")
    p.add_argument("--integrator", default=None, choices=["euler", "verlet"],
                   help="the time integration (default: the case's own: euler for the spheres, "
                        "verlet, DualSPHysics' scheme with one neighbour sweep per step, for "
                        "the dam break, whose euler rows use the symplectic density update)")
    p.add_argument("--boundary", default=None, choices=["dynamic", "adami"],
                   help="the walls (simulation.boundary; default: the case's own, dynamic): "
                        "adami adds a pass over the wall particles each step")
    p.add_argument("--settle", type=non_negative_float, default=0.0,
                   help="simulated seconds to run before timing (default 0: from the start, "
                        "as the paper's Table 1)")
    p.add_argument("--json", default=None, help="write results here (default bench.json)")


def run_bench_cli(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    backends = _backends(args.backends)
    for option, value in (("--threads", args.threads), ("--cpu-steps", args.cpu_steps)):
        if value is not None and "cpu" not in backends:  # it changed nothing timed
            raise VesphError(f"{option} is for the CPU backend; --backends is "
                             f"{','.join(backends)}")
    if args.json is not None and not args.json.strip():  # `--json "$OUT"`, OUT unset
        raise VesphError(f"--json is empty ({args.json!r}): give the results file's path")
    out = Path(args.json or "bench.json")
    _probe_json(out)
    rows = []
    # A density update is a choice of the Euler step's; Verlet integrates rho itself, and
    # the dam break's water is stable on the Euler step with the density from v*.
    integrator = args.integrator or ("euler" if args.density_update else None)
    chosen = {}
    if integrator:
        euler_default = "symplectic" if args.case == "dambreak" else "seed"
        chosen = {"simulation.integrator": integrator, "simulation.density_update":
                  args.density_update or ("seed" if integrator == "verlet" else euler_default)}
    if args.boundary:
        chosen["simulation.boundary"] = args.boundary
    if args.case == "dambreak" and args.sizes is not None:
        raise VesphError("--sizes sets the sphere cases' sizes; the dam break's is "
                         "--dambreak-particles")
    if args.case != "dambreak" and args.dambreak_particles is not None:
        raise VesphError(f"--dambreak-particles sets the dam break's size (--case dambreak); "
                         f"the {args.case} case's are --sizes")
    if args.case in ("sphere", "control"):
        base = builtin_scene_path("sphere")
        extra = CONTROL_OVERRIDES if args.case == "control" else {}
        labels = _labels(TABLE1_SIZES if args.sizes is None else args.sizes)
        counts = [_size(label) for label in labels]
        if len(set(counts)) != len(counts):  # timed twice, the second row replaced the first
            raise VesphError(f"--sizes names a size twice: {args.sizes!r}")
        cases = [(label, load_scene(base, overrides={"simulation.dp": sphere_dp(n),
                                                     "fluid.correction": 0.01, **extra,
                                                     **chosen}))
                 for label, n in zip(labels, counts)]
    else:
        # '' (an unset variable) fell back to 1.37M; '1M,2M' kept the first silently.
        labels = _labels("1.37M" if args.dambreak_particles is None else args.dambreak_particles)
        if len(labels) != 1:
            raise VesphError(f"--dambreak-particles is one size, got {args.dambreak_particles!r}")
        label = labels[0]
        overrides = {**dam_break_overrides(_size(label)), **chosen}
        cases = [(label,
                  load_scene(builtin_scene_path("dam_break"), overrides=overrides))]
    for _, scene in cases:  # refused before any timing: a size that cannot fit in RAM
        for b in backends:
            check_memory(scene, b)
    # Wide enough that the table's headers are never cut ("ms/st..."), piped or not.
    console = Console(width=max(120, Console().width))
    for label, scene in cases:
        for b in backends:
            steps = args.cpu_steps if (b == "cpu" and args.cpu_steps) else args.steps
            r = measure(scene, b, steps, args.warmup, args.threads, args.settle)
            r["size"] = label
            r["case"] = args.case
            rows.append(r)
            console.print(f"{label} {b}: {r['ms_median']:.3f} ms/step "
                          f"({r['fluid']} fluid + {r['boundary']} boundary)")
            if r["stages_ms_mean"]:
                console.print(f"{label} {b} stages (mean ms): " + ", ".join(
                    f"{name} {t:.2f}" for name, t in r["stages_ms_mean"].items()),
                    soft_wrap=True)
    # What was timed, as the JSON says it: the steps after the warm-up, from which time.
    start = f", timed from t = {args.settle:g} s" if args.settle > 0.0 else ""
    table = Table(title=f"vesph bench ({args.case}{start}), ms/step (median)")
    for col in ("size", "fluid", "boundary", "backend", "device", "steps", "ms/step",
                "p10-p90", "B/particle", "paper"):
        table.add_column(col, overflow="fold")
    for r in rows:
        anchors = PAPER_GPU if r["backend"] == "cuda" else PAPER_CPU
        paper = (anchors.get(_table1_key(r["size"]))
                 if r["case"] == "sphere" else None)  # the paper timed fixed connections only
        table.add_row(r["size"], str(r["fluid"]), str(r["boundary"]), r["backend"], r["device"],
                      f"{r['steps']} after {r['warmup']}", f"{r['ms_median']:.3f}",
                      f"{r['ms_p10']:.3f}-{r['ms_p90']:.3f}",
                      f"{r['bytes_per_particle']:.0f}", f"{paper:g}" if paper else "")
    console.print(table)
    if knobs := _knobs():  # the table's numbers are for these settings
        console.print("settings: " + " ".join(f"{k}={v}" for k, v in knobs.items()),
                      soft_wrap=True)
    by = {(r["size"], r["backend"]): r for r in rows}
    for label, _ in cases:
        if (label, "cpu") in by and (label, "cuda") in by:
            console.print(f"{label}: CUDA speedup over CPU "
                          f"{by[(label, 'cpu')]['ms_median'] / by[(label, 'cuda')]['ms_median']:.1f}x")
    # Temp file then rename: a bench killed (or a disk full) while writing leaves the last
    # results file whole, never half of one.
    write_json_atomic(out, {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "commit": git_commit(), "build_commit": build_commit(), "host": platform.node(),
        "cpu": _cpu_name(), "cpu_build": cpu_build(), "version": __version__, "env": knobs,
        "results": rows})
    console.print(f"wrote {out}")
    return 0
