"""Viscous spreading (fluid.viscosity with a free surface and a no-slip floor; beyond the
paper): scenes/viscous_spread.toml, a ball of liquid with nu = 0.05 m^2/s resting on the
floor, slumps into an axisymmetric viscous gravity current. Once it is thin (lubrication:
Reynolds number << 1) its front follows Huppert's (1982, J. Fluid Mech. 121) similarity
solution for a constant volume V,

    r_N(t) = 0.894 (g V^3 t / (3 nu))^(1/8),

0.894 = (1024 / (81 pi^3))^(1/8) from h^3 ~ (1 - r^2 / r_N^2) and the volume. The front is
the largest distance from the ball's axis of a particle with at least 3 neighbours within
2h (a detached droplet is not the current); V = N dp^3, the lattice's volume. Measured: the
front against r_N over time, and the spreading exponent d ln r / d ln t fitted over
t >= 1 s against 1/8.

Configurations: "adami", the scene as shipped (Adami's walls, delta-SPH 0.1), and
"dynamic", the same liquid on the seed's dynamic walls without delta-SPH (the scene before
it changed), whose walls keep the pressure the ball once put on them: the current floats
on them and slips."""

from __future__ import annotations

import numpy as np

from . import common

NAME = "viscous_spread"
TITLE = "Viscous spreading: a viscous gravity current against Huppert (1982)"
ETA_N = (1024.0 / (81.0 * np.pi**3)) ** 0.125  # 0.8939
CONFIGS = {
    "adami": {},
    "dynamic": {"simulation.boundary": "dynamic", "fluid.density_diffusion": 0.0},
}
CONFIG_TEXT = {
    "adami": "the scene as shipped: Adami's walls (`simulation.boundary = \"adami\"`), "
             "delta-SPH 0.1",
    "dynamic": "the seed's dynamic walls, no delta-SPH (the scene before)",
}
RESOLUTIONS = {"quick": {"adami": (0.01,), "dynamic": (0.01,)},
               "full": {"adami": (0.005, 0.0035), "dynamic": (0.005,)}}
TIMES = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)  # both modes
FIT_FROM = 1.0


def huppert_front(t, volume: float, nu: float, g: float = common.G):
    """Huppert's r_N(t) (m) for a constant volume (m^3) of kinematic viscosity nu."""
    return ETA_N * (g * volume**3 * np.asarray(t, float) / (3.0 * nu)) ** 0.125


def front_radius(x: np.ndarray, axis_xy, radius: float) -> float:
    """The largest distance from the vertical axis through axis_xy of a particle with at
    least 3 neighbours within `radius` (only the outermost tenth is counted: a stray
    particle far out does not hide the front)."""
    r = np.hypot(x[:, 0] - axis_xy[0], x[:, 1] - axis_xy[1])
    outer = np.flatnonzero(r >= np.percentile(r, 90.0))
    counts = common.neighbour_counts(x, radius, subset=outer)
    held = outer[counts >= 3]
    return float(r[held].max()) if len(held) else float("nan")


def floor_load(sim, x: np.ndarray, centre, front: float, floor: np.ndarray, rb: np.ndarray,
               dp: float) -> dict[str, float]:
    """Under the inner three quarters of the current (r < 0.75 front): the mean pressure of
    the floor's top layer of wall particles, and the weight of the liquid above it per area
    down to that layer, rho0 g (V_inner / area + dp/2) (what a hydrostatic wall holds)."""
    if not np.isfinite(front):
        return {"wall_pressure": float("nan"), "liquid_load": float("nan")}
    inner = 0.75 * front
    r = np.hypot(x[:, 0] - centre[0], x[:, 1] - centre[1])
    pressure = sim.boundary_pressures().astype(np.float64)
    under = floor & (rb < inner)
    depth = (r < inner).sum() * dp**3 / (np.pi * inner**2)
    rho0 = sim.scene.fluid.rho0
    return {"wall_pressure": float(pressure[under].mean()) if under.any() else float("nan"),
            "liquid_load": float(rho0 * common.G * (depth + dp / 2))}


def run_one(dp: float, settings: common.Settings, config: str = "adami",
            times: tuple[float, ...] = TIMES) -> dict:
    sc = common.scene(NAME, {"simulation.dp": dp, **CONFIGS[config]})
    nu = sc.fluid.viscosity
    centre = sc.fluid.shapes[0].center
    with common.Timer() as timer:
        sim = common.simulation(sc, settings)
        h = sim.initial.h

        xb = sim.boundary_positions().astype(np.float64)
        floor = xb[:, 2] > -dp  # the floor's top layer (z = -dp/2)
        rb = np.hypot(xb[:, 0] - centre[0], xb[:, 1] - centre[1])

        def measure(s):
            x = s.positions().astype(np.float64)
            front = front_radius(x, centre, 2.0 * h)
            return {"front": front, "top": float(x[:, 2].max()),
                    "v_max": float(np.abs(s.velocities()).max()),
                    **floor_load(s, x, centre, front, floor, rb, dp)}

        series, stopped = common.sample(sim, np.array(times), measure)
    info = common.run_info(sim, timer.s)
    out = {**info, "config": config, "stopped": stopped, "nu": nu,
           "volume": sim.initial_fluid_count * dp**3,
           "series": {k: common.round_series(v) for k, v in series.items()}}
    out.update(summarise(out))
    ratio, exponent = out["front_ratio"], out["exponent"]
    settings.log(f"  viscous spread {config} dp={dp}: N={info['fluid']}, front / Huppert "
                 + ", ".join("-" if r is None else f"{r:.3f}" for r in ratio)
                 + (f", exponent {exponent:.3f}" if exponent is not None else "")
                 + f", {timer.s:.1f} s")
    return out


def summarise(run: dict) -> dict:
    """A run's measures from its series (dp, nu, volume, series): the front against
    Huppert's at each time, the largest late error, the exponent fitted over t >= FIT_FROM,
    and at the last time with a front the current's mean thickness (in dp) and Reynolds
    number (Huppert's front speed x mean thickness / nu)."""
    t = np.array(run["series"]["t"], float)
    front = np.array([np.nan if f is None else f for f in run["series"]["front"]], float)
    volume, nu, dp = run["volume"], run["nu"], run["dp"]
    ref = huppert_front(t, volume, nu)
    ratio = front / ref
    late = (t >= FIT_FROM - 1e-9) & np.isfinite(front)
    exponent = (float(np.polyfit(np.log(t[late]), np.log(front[late]), 1)[0])
                if late.sum() >= 3 else None)
    k = int(np.flatnonzero(np.isfinite(front))[-1])
    speed = ETA_N * 0.125 * (common.G * volume**3 / (3.0 * nu)) ** 0.125 * t[k] ** -0.875
    thickness = volume / (np.pi * front[k] ** 2)
    return {"front_huppert": common.round_series(ref.tolist()),
            "front_ratio": [None if not np.isfinite(v) else round(float(v), 4) for v in ratio],
            "max_abs_error_late": float(np.nanmax(np.abs(ratio[late] - 1.0)))
            if late.any() else None,
            "exponent": exponent, "t_end_measured": float(t[k]),
            "wall_load_ratio_end": _ratio_at(run, k),
            "thickness_end_dp": float(thickness / dp),
            "reynolds_end": float(speed * thickness / nu)}


def _ratio_at(run: dict, k: int) -> float | None:
    """The floor's pressure under the current over the liquid's weight at sample k."""
    series = run["series"]
    if "wall_pressure" not in series:
        return None
    p, load = series["wall_pressure"][k], series["liquid_load"][k]
    return None if p is None or load is None or not load > 0 else float(p / load)


def run(settings: common.Settings) -> dict:
    with common.Timer() as timer:
        runs = [run_one(dp, settings, config)
                for config, dps in RESOLUTIONS[settings.mode].items() for dp in dps]
    return common.finish(NAME, settings, timer.s, runs[0]["device"], plot, runs=runs,
                         fit_from=FIT_FROM, eta_n=ETA_N, config_text=CONFIG_TEXT)


def plot(result: dict, settings: common.Settings) -> list[str]:
    plt = common.pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, r in enumerate(result["runs"]):
        c = colors[n % len(colors)]
        t = np.array(r["series"]["t"], float)
        config = r.get("config", "dynamic")  # (results from before the configurations)
        style = "o-" if config == "adami" else "s--"
        label = f"{config}, dp = {r['dp']:g}"
        ax1.loglog(t, r["series"]["front"], style, ms=3, color=c, label=label)
        ax2.semilogx(t, r["front_ratio"], style, ms=3, color=c, label=label)
    r = result["runs"][0]
    tt = np.geomspace(0.2, max(r["series"]["t"]), 50)
    ax1.loglog(tt, huppert_front(tt, r["volume"], r["nu"]), "k:", lw=1.5,
               label="Huppert: 0.894 (g V^3 t / 3 nu)^(1/8)")
    ax1.set(xlabel="t (s)", ylabel="front radius (m)", title="viscous gravity current")
    ax2.axhline(1.0, color="k", lw=0.8)
    ax2.axvline(result["fit_from"], color="0.6", lw=0.8)
    ax2.set(xlabel="t (s)", ylabel="front / Huppert", title="front against the similarity solution")
    for ax in (ax1, ax2):
        ax.legend(fontsize=7)
        ax.xaxis.set_minor_formatter(plt.NullFormatter())
    return [common.save_figure(fig, settings, NAME)]
