"""The paper's drops as measurements: the sphere (Fig. 8) with c = 0.01, 0.001, 0.0005 and
stick off, the same sphere (c = 0.01) with stick on, and the cube (Fig. 9).

Measured every 0.01 s: centre-of-mass height z_cm, lowest and highest particle, blob height
(z extent + dp) and width (x extent + dp). From the series:
- first landing: the first minimum of z_cm (the blob at its deepest after the first impact);
- bounce: the rise of z_cm after that minimum (max z_cm afterwards - z_cm at the minimum);
- lift-off: the rise of the lowest particle after the landing (0 when it stays on the floor);
- final shape: height, width and height/width averaged over the last 0.2 s.
The paper's claims: with stick off the c = 0.01 sphere bounces and keeps its shape, lower c
spreads flatter; with stick on the sphere does not rebound.
"""

from __future__ import annotations

import numpy as np

from . import common

NAME = "drops"
TITLE = "Sphere and cube drops (the paper's Figs. 8 and 9)"
T_SAMPLE = 0.01
DP = {"quick": 0.03, "full": 0.01}
T_END = {"quick": 1.5, "full": 2.0}
CASES = {  # label: (scene, overrides)
    "sphere c=0.01": ("sphere", {"fluid.correction": 0.01}),
    "sphere c=0.001": ("sphere", {"fluid.correction": 0.001}),
    "sphere c=0.0005": ("sphere", {"fluid.correction": 0.0005}),
    "sphere c=0.01 stick": ("sphere_stick", {"fluid.correction": 0.01}),
    "cube c=0.01": ("cube", {"fluid.correction": 0.01}),
}
FINAL_WINDOW = 0.2  # s at the end over which the final shape is averaged


def blob_measure(dp: float):
    def measure(s):
        x = s.positions().astype(np.float64)
        return {"z_cm": x[:, 2].mean(), "z_min": x[:, 2].min(), "z_max": x[:, 2].max(),
                "height": np.ptp(x[:, 2]) + dp, "width": np.ptp(x[:, 0]) + dp,
                "x_cm": x[:, 0].mean()}

    return measure


def first_landing(z_cm: np.ndarray, t: np.ndarray, tol: float) -> int:
    """Index of the first minimum of z_cm after it started to fall (its deepest point after
    the first impact); the last index when it never rises again by more than tol."""
    falling = np.nonzero(z_cm < z_cm[0] - tol)[0]
    start = int(falling[0]) if len(falling) else 0
    for i in range(start, len(z_cm) - 1):
        if z_cm[i + 1] > z_cm[i] + tol:
            return i
    return len(z_cm) - 1


def summarize(series: dict, dp: float) -> dict:
    t = np.array(series["t"])
    z_cm, z_min = np.array(series["z_cm"]), np.array(series["z_min"])
    h, w = np.array(series["height"]), np.array(series["width"])
    land = first_landing(z_cm, t, tol=1e-4)
    final = t >= t[-1] - FINAL_WINDOW
    return {
        "t_landing": float(t[land]),
        "z_cm_landing": float(z_cm[land]),
        "bounce": float(z_cm[land:].max() - z_cm[land]),
        "lift_off": float(z_min[land:].max() - z_min[land]),
        "lift_off_dp": float((z_min[land:].max() - z_min[land]) / dp),
        "min_height": float(h.min()),
        "max_width": float(w.max()),
        "initial_height": float(h[0]),
        "initial_width": float(w[0]),
        "final_height": float(h[final].mean()),
        "final_width": float(w[final].mean()),
        "final_aspect": float((h[final] / w[final]).mean()),
        "final_z_cm": float(z_cm[final].mean()),
    }


def run_one(label: str, settings: common.Settings) -> dict:
    name, over = CASES[label]
    dp = DP[settings.mode]
    sc = common.scene(name, {"simulation.dp": dp, **over})
    with common.Timer() as timer:
        sim = common.simulation(sc, settings)
        times = np.arange(0.0, T_END[settings.mode] + 1e-9, T_SAMPLE)
        series, stopped = common.sample(sim, times, blob_measure(dp))
    info = common.run_info(sim, timer.s)
    out = {"label": label, "scene": name, "correction": over["fluid.correction"],
           "stick": bool(sim.initial.stick), **info, "stopped": stopped,
           "connections": sim.connection_stats(), **summarize(series, dp),
           "series": {k: common.round_series(v) for k, v in series.items()}}
    settings.log(f"  {label}: N={info['fluid']}, bounce={out['bounce']:.4f} m, lift-off="
                 f"{out['lift_off_dp']:.2f} dp, final H/W={out['final_aspect']:.3f}, "
                 f"{timer.s:.1f} s")
    return out


def run(settings: common.Settings) -> dict:
    with common.Timer() as timer:
        runs = [run_one(label, settings) for label in CASES]
    return common.finish(NAME, settings, timer.s, runs[0]["device"], plot,
                         dp=DP[settings.mode], runs=runs)


def plot(result: dict, settings: common.Settings) -> list[str]:
    plt = common.pyplot()
    runs = {r["label"]: r for r in result["runs"]}
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.0))
    for label in ("sphere c=0.01", "sphere c=0.001", "sphere c=0.0005"):
        s = runs[label]["series"]
        (line,) = ax1.plot(s["t"], s["height"], label=f"height, {label}")
        ax1.plot(s["t"], s["width"], "--", color=line.get_color(), label=f"width, {label}")
        ax2.plot(s["t"], np.array(s["height"]) / np.array(s["width"]), color=line.get_color(),
                 label=label)
    ax1.set(xlabel="t (s)", ylabel="m", title=f"sphere: blob height (z extent) and width "
            f"(x extent), dp = {result['dp']:g}")
    ax2.set(xlabel="t (s)", ylabel="height / width", title="aspect ratio (1 = round)")
    ax1.legend(fontsize=7)
    ax2.legend(fontsize=7)

    fig2, (ax3, ax4) = plt.subplots(1, 2, figsize=(11, 4.0))
    for label in ("sphere c=0.01", "sphere c=0.01 stick", "sphere c=0.0005"):
        r = runs[label]
        s = r["series"]
        (line,) = ax3.plot(s["t"], s["z_cm"], label=label)
        ax3.plot([r["t_landing"]], [r["z_cm_landing"]], "o", color=line.get_color(), ms=4)
        ax4.plot(s["t"], 1000 * (np.array(s["z_min"]) - s["z_min"][-1]),
                 color=line.get_color(), label=label)
    ax3.set(xlabel="t (s)", ylabel="z_cm (m)",
            title="centre of mass (dot: first landing); bounce = rise after it")
    ax4.set(xlabel="t (s)", ylabel="z_min - final z_min (mm)", ylim=(-5, 40),
            title="lowest particle: lift-off from the floor")
    ax3.legend(fontsize=7)
    ax4.legend(fontsize=7)

    fig3, ax5 = plt.subplots(figsize=(6, 4.0))
    s = runs["cube c=0.01"]["series"]
    ax5.plot(s["t"], s["height"], label="height")
    ax5.plot(s["t"], s["width"], label="width")
    ax5.plot(s["t"], s["z_cm"], label="z_cm")
    ax5.set(xlabel="t (s)", ylabel="m", title=f"cube, c = 0.01, dp = {result['dp']:g}")
    ax5.legend(fontsize=7)
    return [common.save_figure(fig, settings, "drops_shape"),
            common.save_figure(fig2, settings, "drops_bounce"),
            common.save_figure(fig3, settings, "cube")]
