"""Viscous film on an incline (fluid.viscosity with a no-slip floor and a free surface;
beyond the paper): scenes/viscous_film.toml, a slab H = 0.03 m deep of liquid with
nu = 0.05 m^2/s on a floor, gravity tilted by 30 degrees. After a few viscous times
4 H^2 / (pi^2 nu) (7 ms) its middle flows as Nusselt's film,

    u(z) = (g sin th / nu) (H z - z^2 / 2),   mean g sin th H^2 / (3 nu),

z from the floor's surface (dp/2 above the top wall layer; the fluid's lowest layer sits
at dp/2). Measured at t = 0.1 s over the particles in the slab's middle (0.05 m either side
of its median x, its middle fifth in y): the mean downslope speed against Nusselt's, and
the profile by particle layer against u(z) at the layer's mean height. Configurations:
"adami" (the scene as shipped: Adami's walls, no-slip at the floor's surface) and
"dynamic" (the seed's walls, the viscosity seeing the wall particles at rest)."""

from __future__ import annotations

import math

import numpy as np

from . import common

NAME = "viscous_film"
TITLE = "Viscous film on an incline against Nusselt"
T_END = 0.1
TIMES = (0.025, 0.05, 0.075, 0.1)
CONFIGS = {"adami": {}, "dynamic": {"simulation.boundary": "dynamic"}}
CONFIG_TEXT = {
    "adami": "the scene as shipped: Adami's walls (`simulation.boundary = \"adami\"`)",
    "dynamic": "the seed's dynamic walls",
}
RESOLUTIONS = {"quick": {"adami": (0.01, 0.0075, 0.005), "dynamic": (0.01, 0.005)},
               "full": {"adami": (0.005, 0.0025, 0.00167), "dynamic": (0.005, 0.0025)}}


def geometry(sc) -> tuple[float, float, float]:
    """(depth H, slope angle, |g|) of the film scene."""
    shape = sc.fluid.shapes[0]
    g = np.asarray(sc.simulation.gravity, float)
    return (float(shape.max[2] - shape.min[2]), math.atan2(math.hypot(g[0], g[1]), -g[2]),
            float(np.linalg.norm(g)))


def nusselt(z, depth: float, slope: float, g: float, nu: float):
    """Nusselt's u(z) (m/s)."""
    z = np.asarray(z, float)
    return g * math.sin(slope) / nu * (depth * z - 0.5 * z * z)


def middle(x: np.ndarray, sc) -> np.ndarray:
    """The particles in the slab's middle: within 0.05 m of its median x, in the middle
    fifth of its width."""
    lo, hi = sc.fluid.shapes[0].min, sc.fluid.shapes[0].max
    y0, w = 0.5 * (lo[1] + hi[1]), hi[1] - lo[1]
    return (np.abs(x[:, 0] - np.median(x[:, 0])) < 0.05) & (np.abs(x[:, 1] - y0) < w / 10)


def profile(x: np.ndarray, v: np.ndarray, mid: np.ndarray, dp: float, depth: float):
    """(mean height, mean downslope speed) of each particle layer (dp thick) of the middle."""
    z, u = x[mid, 2], v[mid, 0]
    rows = []
    for k in range(int(round(depth / dp)) + 1):
        layer = (z >= k * dp) & (z < (k + 1) * dp)
        if layer.sum() >= 3:
            rows.append((float(z[layer].mean()), float(u[layer].mean())))
    return rows


def run_one(dp: float, settings: common.Settings, config: str = "adami") -> dict:
    sc = common.scene(NAME, {"simulation.dp": dp, **CONFIGS[config]})
    depth, slope, g = geometry(sc)
    nu = sc.fluid.viscosity
    mean_ref = g * math.sin(slope) * depth**2 / (3.0 * nu)
    with common.Timer() as timer:
        sim = common.simulation(sc, settings)

        def measure(s):
            x, v = s.positions().astype(np.float64), s.velocities().astype(np.float64)
            return {"mean_ratio": float(v[middle(x, sc), 0].mean()) / mean_ref}

        series, stopped = common.sample(sim, np.array(TIMES), measure)
        x, v = sim.positions().astype(np.float64), sim.velocities().astype(np.float64)
    mid = middle(x, sc)
    rows = profile(x, v, mid, dp, depth)
    z = np.array([r[0] for r in rows])
    u = np.array([r[1] for r in rows])
    ref = nusselt(z, depth, slope, g, nu)
    surface = float(nusselt(depth, depth, slope, g, nu))
    info = common.run_info(sim, timer.s)
    out = {**info, "config": config, "stopped": stopped, "nu": nu, "depth": depth,
           "slope_deg": math.degrees(slope), "mean_ref": mean_ref, "surface_ref": surface,
           "series": {k: common.round_series(v_) for k, v_ in series.items()},
           "profile_z": common.round_series(z.tolist()),
           "profile_u": common.round_series(u.tolist()),
           "mean_ratio": float(v[mid, 0].mean()) / mean_ref,
           "bottom_ratio": float(u[0] / ref[0]) if len(u) else None,
           "max_profile_error": float(np.abs(u - ref).max() / surface) if len(u) else None,
           "layers": len(rows)}
    settings.log(f"  viscous film {config} dp={dp}: N={info['fluid']}, mean / Nusselt "
                 f"{out['mean_ratio']:.3f}, bottom layer {out['bottom_ratio']:.3f}, "
                 f"{timer.s:.1f} s")
    return out


def run(settings: common.Settings) -> dict:
    with common.Timer() as timer:
        runs = [run_one(dp, settings, config)
                for config, dps in RESOLUTIONS[settings.mode].items() for dp in dps]
    return common.finish(NAME, settings, timer.s, runs[0]["device"], plot, runs=runs,
                         config_text=CONFIG_TEXT, t_end=T_END)


def plot(result: dict, settings: common.Settings) -> list[str]:
    plt = common.pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    r0 = result["runs"][0]
    zz = np.linspace(0.0, r0["depth"], 50)
    ax1.plot(nusselt(zz, r0["depth"], math.radians(r0["slope_deg"]), common.G, r0["nu"])
             / r0["surface_ref"], zz / r0["depth"], "k-", lw=1.5, label="Nusselt")
    for n, r in enumerate(result["runs"]):
        c = colors[n % len(colors)]
        style = "o-" if r["config"] == "adami" else "s--"
        label = f"{r['config']}, dp = {r['dp']:g}"
        ax1.plot(np.array(r["profile_u"]) / r["surface_ref"],
                 np.array(r["profile_z"]) / r["depth"], style, ms=3, color=c, label=label)
        ax2.plot(r["series"]["t"], r["series"]["mean_ratio"], style, ms=3, color=c,
                 label=label)
    ax1.set(xlabel="u / u_surface (Nusselt)", ylabel="z / H",
            title=f"profile at t = {result['t_end']:g} s")
    ax2.axhline(1.0, color="k", lw=0.8)
    ax2.set(xlabel="t (s)", ylabel="mean speed / Nusselt's", title="mean downslope speed")
    for ax in (ax1, ax2):
        ax.legend(fontsize=7)
    return [common.save_figure(fig, settings, NAME)]
