"""Viscous shear layer (fluid.viscosity against Stokes' viscous diffusion; beyond the
paper): scenes/viscous_shear.toml, a channel of height L = 0.1 m between no-slip walls, the
lower half of the water at +U along x, the upper half at -U, no gravity. Its profile's
sin(2 pi z / L) mode decays as exp(-nu k^2 t), k = 2 pi / L, whatever its other modes do
(they are sin(2 (2n + 1) pi z / L), n >= 1, at least 9 times faster): the mode's amplitude,
projected from v_x of the particles in the channel's middle (a quarter of its length and a
fifth of its width from the walls: the flow there is a plain shear layer for the run's
0.05 s), is fitted by an exponential over t in [0.01, 0.05] s (after the first steps smooth
the jump) and its rate compared with nu k^2 at several resolutions."""

from __future__ import annotations

import numpy as np

from . import common

NAME = "viscous_shear"
TITLE = "Viscous shear layer: the physical viscosity against Stokes' decay"
T_END = 0.05
T_SAMPLE = 0.0025
FIT_FROM = 0.01
RESOLUTIONS = {"quick": (0.01, 0.005), "full": (0.005, 0.0025, 0.00125)}


def mode_amplitude(x: np.ndarray, v: np.ndarray, box_min, box_max) -> float:
    """The sin(2 pi z / L) mode of v_x over the particles in the channel's middle."""
    lo, hi = np.asarray(box_min, float), np.asarray(box_max, float)
    size, mid = hi - lo, 0.5 * (lo + hi)
    inner = (np.abs(x[:, 0] - mid[0]) < size[0] / 4) & (np.abs(x[:, 1] - mid[1]) < size[1] / 5)
    mode = np.sin(2.0 * np.pi * (x[inner, 2] - lo[2]) / size[2])
    return float((v[inner, 0] * mode).sum() / (mode * mode).sum())


def lattice_operator_ratio(h_factor: float, per_wavelength: float) -> float:
    """The viscous term's SPH sum at a particle of an unbounded cubic lattice (spacing dp,
    h = h_factor dp) in the shear flow v = (sin(k z), 0, 0), k = 2 pi / (per_wavelength dp),
    divided by nu laplacian(v) = -nu k^2 sin(k z): what the discrete operator gives in the
    interior, walls and disorder aside (wcsph_pair.h's term, Wendland C2, the 0.01 h^2)."""
    h = float(h_factor)  # in units of dp
    reach = int(np.ceil(2.0 * h))
    g = np.arange(-reach, reach + 1, dtype=np.float64)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)  # x_j - x_i
    r = np.linalg.norm(x, axis=1)
    x, r = x[(r > 0) & (r < 2.0 * h)], r[(r > 0) & (r < 2.0 * h)]
    q = r / h
    grad = -5.0 * 21.0 / (16.0 * np.pi * h**5) * (1.0 - q / 2.0) ** 3  # grad_i W = x_ij grad
    k = 2.0 * np.pi / per_wavelength
    z0 = np.pi / (2.0 * k)  # sin(k z0) = 1
    v_ij_x = 1.0 - np.sin(k * (z0 + x[:, 2]))  # v_i - v_j, x component
    x_ij = -x
    vx = v_ij_x * x_ij[:, 0]
    # a_i = -sum_j m (-10 nu vx / (rho (r^2 + 0.01 h^2))) grad x_ij, m = rho = nu = 1
    a_x = (10.0 * vx / (r**2 + 0.01 * h * h) * grad * x_ij[:, 0]).sum()
    return float(a_x / -(k * k))


def fitted_rate(t, amplitude, t_from: float = FIT_FROM) -> float:
    """-d ln(amplitude) / dt, least squares over t >= t_from."""
    t, a = np.asarray(t, float), np.asarray(amplitude, float)
    keep = t >= t_from - 1e-12
    return float(-np.polyfit(t[keep], np.log(a[keep]), 1)[0])


def run_one(dp: float, settings: common.Settings) -> dict:
    sc = common.scene(NAME, {"simulation.dp": dp})
    nu = sc.fluid.viscosity
    lo, hi = sc.domain.min, sc.domain.max
    k2 = (2.0 * np.pi / (hi[2] - lo[2])) ** 2
    with common.Timer() as timer:
        sim = common.simulation(sc, settings)

        def measure(s):
            x, v = s.positions().astype(np.float64), s.velocities().astype(np.float64)
            return {"amplitude": mode_amplitude(x, v, lo, hi)}

        series, stopped = common.sample(sim, np.arange(0.0, T_END + 1e-9, T_SAMPLE), measure)
    info = common.run_info(sim, timer.s)
    rate = fitted_rate(series["t"], series["amplitude"])
    u = abs(sc.fluid.shapes[0].velocity[0])
    out = {**info, "stopped": stopped, "nu": nu, "k2": k2, "U": u,
           "amplitude_0_expected": 4.0 * u / np.pi,  # the square wave's sin(2 pi z / L) mode
           "rate": rate, "rate_expected": nu * k2, "rate_ratio": rate / (nu * k2),
           "particles_across": round((hi[2] - lo[2]) / dp),
           "series": {k: common.round_series(v) for k, v in series.items()}}
    settings.log(f"  viscous shear dp={dp}: N={info['fluid']}, rate {rate:.3f} /s = "
                 f"{out['rate_ratio']:.3f} nu k^2, {timer.s:.1f} s")
    return out


def run(settings: common.Settings) -> dict:
    with common.Timer() as timer:
        runs = [run_one(dp, settings) for dp in RESOLUTIONS[settings.mode]]
    return common.finish(NAME, settings, timer.s, runs[0]["device"], plot, runs=runs,
                         fit_from=FIT_FROM)


def plot(result: dict, settings: common.Settings) -> list[str]:
    plt = common.pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, r in enumerate(result["runs"]):
        t = np.array(r["series"]["t"], float)
        a = np.array(r["series"]["amplitude"], float)
        ax1.semilogy(t, a / r["amplitude_0_expected"], "-", color=colors[n % len(colors)],
                     label=f"dp = {r['dp']:g} ({r['particles_across']} across)")
    r = result["runs"][-1]
    tt = np.linspace(0.0, T_END, 50)
    ax1.semilogy(tt, np.exp(-r["rate_expected"] * tt), "k:", lw=1.5,
                 label="exp(-nu k^2 t)")
    ax1.axvline(result["fit_from"], color="0.6", lw=0.8)
    ax1.set(xlabel="t (s)", ylabel="amplitude / (4 U / pi)",
            title="the sin(2 pi z / L) mode of v_x")
    n_across = [r["particles_across"] for r in result["runs"]]
    h_factor = r["h"] / r["dp"]
    ax2.semilogx(n_across, [x["rate_ratio"] for x in result["runs"]], "o-",
                 label="measured decay rate / (nu k^2)")
    fine = np.geomspace(min(n_across), max(n_across), 20)
    for f, style in ((h_factor, "k--"), (3.0, "k:")):
        ax2.semilogx(fine, [lattice_operator_ratio(f, n) for n in fine], style, lw=1,
                     label=f"lattice operator / (nu laplacian), h = {f:g} dp")
    ax2.axhline(1.0, color="0.6", lw=0.8)
    ax2.set(xlabel="particles across the channel (L / dp)", ylabel="ratio to Stokes",
            title="the rate against the discrete operator")
    for ax in (ax1, ax2):
        ax.legend(fontsize=7)
    return [common.save_figure(fig, settings, NAME)]
