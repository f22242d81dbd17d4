"""The pyramid (the paper's Fig. 10): a tetrahedron of gel (c = 0.01) thrown at 10 m/s
against the wall at x = 5 with stick on. Measured: the tip (the particles that start within
0.3 m of the apex (2, 2, 4)), the centre of mass and the stuck particles over time, with
stick on and, for comparison, off. Sag: how far the tip sinks from the moment the body
first sticks to the wall (first boundary connection) to the end; bending: how far it sinks
relative to the centre of mass (the part of the sag that is not the whole body hanging
lower); the centre of mass shows whether the body stays on the wall (stick on) or slides
down to the floor (stick off)."""

from __future__ import annotations

import numpy as np

from . import common

NAME = "pyramid"
TITLE = "Pyramid thrown against a wall, stick on (the paper's Fig. 10)"
APEX = np.array([2.0, 2.0, 4.0])
TIP_DEPTH = 0.3  # m below the apex that count as the tip
WALL_X = 5.0
DP = {"quick": 0.15, "full": 0.05}
T_END = {"quick": 1.0, "full": 1.5}
T_SAMPLE = {"quick": 0.02, "full": 0.01}


def run_one(stick: bool, settings: common.Settings) -> dict:
    dp = DP[settings.mode]
    sc = common.scene("pyramid", {"simulation.dp": dp, "domain.stick": stick})
    with common.Timer() as timer:
        sim = common.simulation(sc, settings)
        z0 = sim.initial.fluid_positions[:, 2]
        tip_ids = np.nonzero(z0 > z0.max() - TIP_DEPTH)[0]

        def measure(s):
            x = s.positions().astype(np.float64)
            ids = s.ids()
            tip = x[np.isin(ids, tip_ids)]
            stats = s.connection_stats()
            return {"tip_x": tip[:, 0].mean() if len(tip) else np.nan,
                    "tip_z": tip[:, 2].mean() if len(tip) else np.nan,
                    "x_cm": x[:, 0].mean(), "z_cm": x[:, 2].mean(), "z_min": x[:, 2].min(),
                    "x_max": x[:, 0].max(), "stuck": stats["stuck_particles"]}

        times = np.arange(0.0, T_END[settings.mode] + 1e-9, T_SAMPLE[settings.mode])
        series, stopped = common.sample(sim, times, measure)
    info = common.run_info(sim, timer.s)
    t = np.array(series["t"])
    tip_z = np.array(series["tip_z"])
    x_max = np.array(series["x_max"])
    stuck = np.array(series["stuck"])
    # Contact: the first stuck particle (stick on) or the front reaching the wall's support.
    hit = np.nonzero(stuck > 0)[0] if stick else np.nonzero(x_max > WALL_X - 3 * dp)[0]
    k = int(hit[0]) if len(hit) else len(t) - 1
    out = {
        "stick": stick, **info, "stopped": stopped, "tip_particles": len(tip_ids),
        "t_contact": float(t[k]), "tip_z_start": float(tip_z[0]),
        "tip_z_contact": float(tip_z[k]), "tip_z_end": float(tip_z[-1]),
        "tip_sag": float(tip_z[k] - tip_z[-1]),
        "tip_bend": float((tip_z[k] - series["z_cm"][k]) - (tip_z[-1] - series["z_cm"][-1])),
        "tip_z_min_after_contact": float(np.nanmin(tip_z[k:])),
        "z_cm_contact": float(series["z_cm"][k]), "z_cm_end": float(series["z_cm"][-1]),
        "x_cm_end": float(series["x_cm"][-1]), "stuck_end": int(stuck[-1]),
        "series": {key: common.round_series(v) for key, v in series.items()},
    }
    settings.log(f"  pyramid stick={stick}: N={info['fluid']}, tip sag {out['tip_sag']:.3f} m,"
                 f" z_cm end {out['z_cm_end']:.3f} m, {timer.s:.1f} s")
    return out


def run(settings: common.Settings) -> dict:
    with common.Timer() as timer:
        runs = [run_one(stick, settings) for stick in (True, False)]
    return common.finish(NAME, settings, timer.s, runs[0]["device"], plot,
                         dp=DP[settings.mode], runs=runs)


def plot(result: dict, settings: common.Settings) -> list[str]:
    plt = common.pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.0))
    for r in result["runs"]:
        s = r["series"]
        label = "stick on" if r["stick"] else "stick off"
        (line,) = ax1.plot(s["t"], s["tip_z"], label=f"tip, {label}")
        ax1.plot(s["t"], s["z_cm"], "--", color=line.get_color(), label=f"centre of mass, {label}")
        ax1.axvline(r["t_contact"], color=line.get_color(), lw=0.8, ls=":")
        ax2.plot(s["t"], s["tip_x"], color=line.get_color(), label=f"tip, {label}")
        ax2.plot(s["t"], s["x_cm"], "--", color=line.get_color(),
                 label=f"centre of mass, {label}")
    ax2.axhline(WALL_X, color="k", lw=1)
    ax1.set(xlabel="t (s)", ylabel="z (m)",
            title=f"heights (dotted: contact with the wall), dp = {result['dp']:g}")
    ax2.set(xlabel="t (s)", ylabel="x (m)", title="x (wall at x = 5)")
    ax1.legend(fontsize=7)
    ax2.legend(fontsize=7)
    return [common.save_figure(fig, settings, "pyramid")]
