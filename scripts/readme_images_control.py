"""Renders the README's connection-control pictures (issue 7) and the viscous honey's, and
prints the numbers that show each behaviour: the gel bar that tears, the two gel spheres
that merge, the plastic sphere that stays flat, the stiff gel dropped on the soft one, the
honey that sits on a ball (fluid.viscosity) where a runnier one slides off, and the spoon
(a keyframed obstacle) that pulls strands of slime out of a pool, the floating
bodies (a ball, a board and a stone the water moves), and a ball caught by a gel that
sticks to it.

    python scripts/readme_images_control.py [RUNS_DIR] [docs/images] [PICTURE,...]

Run it from the repository root; RUNS_DIR defaults to runs/. A run missing there (no
finished run.json) is made first, on the CPU, with the `vesph run` command printed (RUNS
below: scene and --set overrides); delete a run directory to make it again. Writes
docs/images/control_*.png, honey.png, spoon.png, floating.png and sticky_wall.png
(three 640x480 stills each, labelled with the time).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

import vesph
from vesph.checkpoint import read_checkpoint
from vesph.io import read_frame, read_run
from vesph.scene import parse_override

sys.path.insert(0, str(Path(__file__).resolve().parent))
from readme_images import labelled_row, still  # noqa: E402

VESPH = Path(sys.executable).with_name("vesph")

# run name: (scene file, --set KEY=VALUE overrides). dp is coarsened where a 2-core CPU
# run at the scene's dp would take more than a few minutes.
RUNS = {
    "gel_tear": ("scenes/gel_tear.toml", ["simulation.output_interval=0.01"]),
    "gel_merge": ("scenes/gel_merge.toml", [
        "simulation.dp=0.0125", "simulation.output_interval=0.02"]),
    # The control: the same collision without merging (only its numbers are used).
    "gel_merge_apart": ("scenes/gel_merge.toml", [
        "simulation.dp=0.0125", "simulation.output_interval=0.1", "fluid.merge=false"]),
    "plastic_sphere": ("scenes/plastic_sphere.toml", [
        "simulation.dp=0.02", "simulation.output_interval=0.02"]),
    # The control: the same drop, elastic.
    "plastic_sphere_elastic": ("scenes/plastic_sphere.toml", [
        "simulation.dp=0.02", "simulation.output_interval=0.05",
        "fluid.yield_ratio=0", "fluid.plasticity_rate=0"]),
    "two_gels": ("scenes/two_gels.toml", [
        "simulation.dp=0.015", "simulation.output_interval=0.02"]),
    "honey": ("scenes/honey.toml", ["simulation.output_interval=0.05"]),
    "spoon": ("scenes/spoon.toml", []),
    "floating": ("scenes/floating.toml", [
        "simulation.dp=0.015", "simulation.output_interval=0.05"]),
    "sticky_wall": ("scenes/sticky_wall.toml", []),
    # The control: the same throw at gel that does not stick (only its numbers are used).
    "sticky_wall_loose": ("scenes/sticky_wall.toml", [
        "domain.stick=false", "simulation.output_interval=0.05"]),
    # The control: a runnier honey (only its numbers are used).
    "honey_runny": ("scenes/honey.toml", [
        "simulation.output_interval=0.05", "fluid.viscosity=0.02"]),
}

# picture (docs/images/<picture>.png): (run, times of the three stills (s), camera)
STRIPS = {
    "control_gel_tear": ("gel_tear", (0.0, 0.07, 0.2),
                 {"camera_pos": (0.35, -0.38, 0.5), "camera_target": (0.35, 0.23, 0.23)}),
    "control_gel_merge": ("gel_merge", (0.0, 0.06, 1.5),
                  {"camera_pos": (0.33, -0.5, 0.42), "camera_target": (0.33, 0.3, 0.2)}),
    "control_plastic_sphere": ("plastic_sphere", (0.1, 0.3, 1.5),
                       {"camera_pos": (0.3, -0.55, 0.5), "camera_target": (0.3, 0.3, 0.2)}),
    "control_two_gels": ("two_gels", (0.1, 0.2, 1.5),
                         {"camera_pos": (0.3, -0.42, 0.3), "camera_target": (0.3, 0.3, 0.14)}),
    "honey": ("honey", (0.3, 1.0, 3.0),
              {"camera_pos": (0.3, -0.42, 0.42), "camera_target": (0.3, 0.3, 0.14),
               "fluid_color": (0.85, 0.50, 0.08), "absorption": (1.5, 5.0, 16.0),
               "obstacle_color": (0.55, 0.58, 0.63)}),
    "spoon": ("spoon", (0.4, 1.0, 1.8),
              {"camera_pos": (0.2, -0.45, 0.4), "camera_target": (0.2, 0.15, 0.08)}),
    "floating": ("floating", (0.1, 0.25, 3.0),
                 {"camera_pos": (0.3, -0.55, 0.55), "camera_target": (0.3, 0.15, 0.15)}),
    "sticky_wall": ("sticky_wall", (0.1, 0.2, 1.5),
                    {"camera_pos": (0.2, -0.45, 0.35), "camera_target": (0.4, 0.15, 0.12)}),
}


def ensure_run(runs: Path, name: str) -> Path:
    run = runs / name
    meta = run / "run.json"
    if meta.exists() and json.loads(meta.read_text()).get("status") == "finished":
        return run
    scene, sets = RUNS[name]
    cmd = [str(VESPH), "run", scene, "--backend", "cpu", "--out", str(run), "--quiet"]
    for kv in sets:
        cmd += ["--set", kv]
    print("+", " ".join(cmd), flush=True)
    # Passive OpenMP waiting: much faster when the cores are shared with other work.
    subprocess.run(cmd, check=True, env={"OMP_WAIT_POLICY": "passive", **os.environ})
    return run


def initial_sim(name: str) -> vesph.Simulation:
    """The run's scene at t = 0 (initial positions by id, initial connection count)."""
    scene, sets = RUNS[name]
    overrides = dict(parse_override(kv) for kv in sets)
    return vesph.Simulation(vesph.load_scene(scene, overrides=overrides), backend="cpu")


def frame_at(run: Path, t: float):
    """(index, time, positions by id (NaN where removed)) of the frame nearest time t."""
    info = read_run(run)
    entry = min(info.frames, key=lambda f: abs(f.time - t))
    frame = read_frame(entry.file)
    ids = frame.point_data["id"].astype(int)
    x = np.full((max(info.fluid_count or 0, ids.max() + 1), 3), np.nan)  # (some removed)
    x[ids] = frame.positions
    return entry.index, entry.time, x


def connections(state: dict, group: np.ndarray) -> tuple[int, int]:
    """(connections in use, of which across the two groups of particles) in a solver state
    (`Simulation.save_state()` or a checkpoint's); each connection counted once."""
    nf = len(group)
    stride = len(state["conn_partner"]) // nf
    partner = state["conn_partner"].reshape(nf, stride).astype(int)
    rest = state["conn_rest"].reshape(nf, stride)
    used = (np.arange(stride)[None] < state["conn_count"][:, None]) & (rest >= 0)
    cross = used & (group[:, None] != group[partner])
    return int(used.sum()) // 2, int(cross.sum()) // 2


def final_state(run: Path) -> dict:
    """The solver state at the run's end (its last checkpoint)."""
    return read_checkpoint(run / "checkpoint.npz")[0]


def run_json(run: Path) -> dict:
    return json.loads((run / "run.json").read_text())


def measure(runs: Path) -> dict[str, str]:
    lines = {}
    # Tear: connections (all, and across the middle) before and after; the gap between
    # the two halves.
    sim = initial_sim("gel_tear")
    left = sim.initial.fluid_positions[:, 0] < 0.35
    (n0, c0), (n1, c1) = (connections(s, left) for s in
                          (sim.save_state(), final_state(runs / "gel_tear")))
    _, t, x = frame_at(runs / "gel_tear", 1e9)
    gap = np.nanmin(x[~left, 0]) - np.nanmax(x[left, 0])
    lines["gel_tear"] = (f"connections {n0} -> {n1}, across the middle {c0} -> {c1}; gap "
                         f"between the halves at t = {t:.2f} s: {gap * 100:.1f} cm")
    # Merge: connections across the two spheres, and their centres' distance, with and
    # without merging.
    out = []
    for name in ("gel_merge", "gel_merge_apart"):
        a = initial_sim(name).initial.fluid_positions[:, 0] < 0.325
        _, cross = connections(final_state(runs / name), a)
        _, t, x = frame_at(runs / name, 1e9)
        d = np.linalg.norm(np.nanmean(x[a], axis=0) - np.nanmean(x[~a], axis=0))
        out.append(f"{name} (dp {run_json(runs / name)['dp']}): {cross} connections across "
                   f"the spheres, centres {d * 100:.1f} cm apart at t = {t:.2f} s")
    lines["gel_merge"] = "; ".join(out)
    # Plastic: the top of the blob after landing, plastic vs elastic.
    out = []
    for name in ("plastic_sphere", "plastic_sphere_elastic"):
        info = read_run(runs / name)
        tops = [np.nanmax(frame_at(runs / name, f.time)[2][:, 2])
                for f in info.frames if f.time >= 0.5 - 1e-6]
        out.append(f"{name}: top {min(tops):.3f}..{max(tops):.3f} m over t = 0.5..1.5 s, "
                   f"{tops[-1]:.3f} m at the end")
    lines["plastic_sphere"] = "; ".join(out)
    # Two gels: the stiff sphere keeps its shape, the soft slab gives way under it.
    sim = initial_sim("two_gels")
    x0 = sim.initial.fluid_positions
    stiff = sim.initial.fluid_material != sim.initial.fluid_material[0]
    _, cross = connections(final_state(runs / "two_gels"), stiff)
    _, t, x = frame_at(runs / "two_gels", 1e9)
    h0, h1 = np.ptp(x0[stiff, 2]), np.nanmax(x[stiff, 2]) - np.nanmin(x[stiff, 2])
    under = (~stiff) & (np.hypot(x0[:, 0] - 0.3, x0[:, 1] - 0.3) < 0.03)
    w0, w1 = np.ptp(x0[~stiff, 0]), np.nanmax(x[~stiff, 0]) - np.nanmin(x[~stiff, 0])
    lines["two_gels"] = (f"stiff sphere height {h0 * 100:.1f} -> {h1 * 100:.1f} cm; soft slab "
                         f"top under it {np.max(x0[under, 2]) * 100:.1f} -> "
                         f"{np.nanmax(x[under, 2]) * 100:.1f} cm, its width {w0 * 100:.1f} -> "
                         f"{w1 * 100:.1f} cm; {cross} connections between the two gels at "
                         f"t = {t:.2f} s")
    return lines


def honey_numbers(runs: Path) -> str:
    """Thick and runny honey over time: the highest fluid (the ball's top is at 0.24 m), the
    share of it above the ball's centre (z > 0.12 m) and on the floor (z < 0.03 m)."""
    out = []
    for name in ("honey", "honey_runny"):
        parts = []
        for t in (0.5, 1.0, 2.0, 3.0):
            z = frame_at(runs / name, t)[2][:, 2]
            parts.append(f"{t:g} s: top {np.nanmax(z) * 100:.1f} cm, {np.mean(z > 0.12):.0%} "
                         f"above the ball's centre, {np.mean(z < 0.03):.0%} on the floor")
        nu = run_json(runs / name)["scene"]["fluid"]["viscosity"]  # as the run recorded it
        out.append(f"nu = {nu:g}: " + "; ".join(parts))
    return " | ".join(out)


def spoon_numbers(runs: Path) -> str:
    """The slime the spoon pulls up: particles above 0.12 m (the pool is 0.08 m deep) and
    the highest, over time."""
    parts = []
    for t in (1.0, 1.3, 1.6, 2.0):
        z = frame_at(runs / "spoon", t)[2][:, 2]
        parts.append(f"{t:g} s: {int((z > 0.12).sum())} particles above 12 cm, top "
                     f"{np.nanmax(z) * 100:.1f} cm")
    return "; ".join(parts)


def floating_numbers(runs: Path) -> str:
    """The floating bodies' centres of mass over the run (run.json's floating records):
    the ball's lowest and highest after it falls in, each body's mean height over the last
    second and how far it still moves."""
    frames = [f for f in json.loads((runs / "floating" / "run.json").read_text())["frames"]
              if "floating" in f]
    t = np.array([f["time"] for f in frames])
    z = np.array([[b["center"][2] for b in f["floating"]] for f in frames])
    late = t >= t[-1] - 1.0
    fell = t > 0.1
    parts = [f"ball: lowest {z[fell, 0].min() * 100:.1f} cm at {t[fell][z[fell, 0].argmin()]:.2f}"
             f" s, then up to {z[t > t[fell][z[fell, 0].argmin()], 0].max() * 100:.1f} cm"]
    for k, name in enumerate(("ball", "board", "stone")):
        parts.append(f"{name} over the last second: {z[late, k].mean() * 100:.2f} cm "
                     f"(+- {np.ptp(z[late, k]) * 50:.2f} cm)")
    return "; ".join(parts)


def sticky_wall_numbers(runs: Path) -> str:
    """The thrown ball's centre (run.json's floating records) at the end, and how far it
    fell and came back from the wall, at gel that sticks and at gel that does not."""
    parts = []
    for name in ("sticky_wall", "sticky_wall_loose"):
        frames = [f for f in json.loads((runs / name / "run.json").read_text())["frames"]
                  if "floating" in f]
        t = np.array([f["time"] for f in frames])
        c = np.array([f["floating"][0]["center"] for f in frames])
        late = t > 0.3
        speed = np.linalg.norm(frames[-1]["floating"][0]["velocity"])
        parts.append(f"{name}: at the end x {c[-1, 0] * 100:.1f} cm, z {c[-1, 2] * 100:.1f} "
                     f"cm, moving {speed * 100:.1f} cm/s; after 0.3 s z down to "
                     f"{c[late, 2].min() * 100:.1f} cm, x back to {c[late, 0].min() * 100:.1f} cm")
    return "; ".join(parts)


def save_small(image: Image.Image, path: Path, limit: int = 400_000) -> None:
    image.save(path, optimize=True)
    if path.stat().st_size > limit:
        image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)


def main(runs: Path, out: Path, only: list[str] | None = None) -> None:
    """Every picture, or the pictures `only` names (and the runs they and their numbers
    need)."""
    out.mkdir(parents=True, exist_ok=True)
    strips = {k: v for k, v in STRIPS.items() if only is None or k in only}
    for name in RUNS:
        if only is None or any(name.startswith(strips[p][0]) for p in strips):
            ensure_run(runs, name)
    tmp = out / ".stills"
    for picture, (name, times, camera) in strips.items():
        run = runs / name
        stills, labels = [], []
        for t in times:
            index, time, _ = frame_at(run, t)
            stills.append(still(run, index, tmp, **camera))
            labels.append(f"t = {time:.2f} s")
        save_small(labelled_row(stills, labels), out / f"{picture}.png")
    for p in sorted(tmp.rglob("*.png")):
        p.unlink()
    for d in sorted(tmp.rglob("*"), reverse=True):
        d.rmdir()
    tmp.rmdir()
    if all(p in strips for p in STRIPS if p.startswith("control_")):
        for name, line in measure(runs).items():
            print(f"{name}: {line}")
    if "honey" in strips:
        print(f"honey: {honey_numbers(runs)}")
    if "spoon" in strips:
        print(f"spoon: {spoon_numbers(runs)}")
    if "floating" in strips:
        print(f"floating: {floating_numbers(runs)}")
    if "sticky_wall" in strips:
        print(f"sticky_wall: {sticky_wall_numbers(runs)}")
    print("wrote", *sorted(str(out / f"{p}.png") for p in strips))


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs"),
         Path(sys.argv[2] if len(sys.argv) > 2 else "docs/images"),
         sys.argv[3].split(",") if len(sys.argv) > 3 else None)
