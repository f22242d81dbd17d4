"""docs/VALIDATION.md, generated from the results JSON of every case (never edited by hand):
what ran where (mode, backend, device, commit), tables of the measured numbers, the plots,
and what the numbers say."""

from __future__ import annotations

import math

import os
from pathlib import Path

import numpy as np

from . import (CASES, common, conservation, dam_break, drops, pyramid, still_water, viscous_film,
               viscous_shear, viscous_spread)


def _pct(v, digits: int = 1, sign: bool = False) -> str:
    if v is None:
        return "n/a"
    return f"{100 * v:+.{digits}f}%" if sign else f"{100 * v:.{digits}f}%"


def _num(v, fmt: str = ".3f") -> str:
    return "n/a" if v is None else format(v, fmt)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _images(result: dict, rel: str) -> str:
    return "\n".join(f"![{p}]({rel}/{p})" for p in result.get("plots", []) if p)


def _provenance(results: dict[str, dict]) -> str:
    rows = []
    for name in CASES:
        r = results.get(name)
        if r is None:
            rows.append([f"`{name}`", "not run", "", "", "", "", ""])
            continue
        rows.append([f"`{name}`", f"**{r['mode']}**", r["backend"], r.get("device", ""),
                     r.get("commit", ""), r.get("date", ""), f"{r.get('wall_s', 0):.0f} s"])
    return _table(["case", "mode", "backend", "device", "commit", "date", "wall time"], rows)


def _stopped(r: dict) -> str:
    return f" (stopped early: {r['stopped']})" if r.get("stopped") else ""


# ----------------------------------------------------------------------------- sections


def _dam_break(r: dict, rel: str) -> str:
    gates = [x for x in r["runs"] if x["config"].startswith("gate")]
    runs = [x for x in r["runs"] if not x["config"].startswith("gate")]
    rows = [[f"{x['config']}", x["a_over_dp"], x["fluid"], _pct(x["max_abs_error"]),
             _pct(x["mean_abs_error"]), _pct(x["max_abs_error_window"]),
             _pct(x["mean_error_window"], sign=True), _pct(x["max_abs_error_T_ge_1"]),
             f"{x['wall_s']:.0f} s" + _stopped(x)] for x in runs]
    finest = {}
    for x in runs:
        if x["config"] not in finest or x["a_over_dp"] > finest[x["config"]]["a_over_dp"]:
            finest[x["config"]] = x
    ref_t, ref_z = r["reference"]["T"], r["reference"]["Z"]
    zrows = [[f"{t:.2f}", f"{z:.2f}"] + [
        f"{_num(f['Z_at_data'][k], '.2f')} ({_pct(f['rel_error'][k], 0, True)})"
        for f in finest.values()] for k, (t, z) in enumerate(zip(ref_t, ref_z))]
    core = finest.get("core")
    scene = finest.get("scene")
    lo, hi = r["test_window"]
    lines = [
        "## 1. Dam break (c = 0) against Martin & Moyce (1952)",
        "",
        f"A water column a = {r['a']} m wide and 2a high, spanning the tank's width "
        "(0.1 m, walls on both sides), is released in a 0.6 m tank "
        "(`scenes/dam_break.toml`); the surge front Z = front / a is compared with Martin & "
        "Moyce's data (SPEC §6) against T = t sqrt(2 g / a) up to T = 3.4.",
        "",
        "- **Front**: the largest x of a fluid particle that has at least 3 other fluid "
        "particles within 2h, plus dp/2 (a particle stands for the cube of side dp around it, "
        "so Z = 1 at t = 0). Requiring neighbours skips droplets thrown ahead of the surge; a "
        "percentile of x was not used because the share of particles in the front changes "
        "with resolution, which would bias the front by a resolution-dependent amount.",
        "- **Error**: (Z_sim - Z_MM) / Z_MM at the table's 15 T values, the simulated curve "
        "(sampled every dT = 0.05) interpolated linearly. Max and mean of |error| over all "
        f"points, over the test window T in [{lo}, {hi}] (after the acceleration phase "
        "T < 1, where the experiment's release dominates), and over T >= 1.",
        "- **Configurations**: " + "; ".join(f"`{k}`: {v}" for k, v in r["configs"].items()
                                             if not k.startswith("gate"))
        + ". `core` and `verlet` are the Newtonian WCSPH core as DualSPHysics runs this "
        "case, with its two stable integrations of water (`verlet` as "
        "`scenes/dam_break.toml` ships); `scene` shows what the seed paper's XSPH "
        "(eps = 0.5 applied to the velocity every step) does to a Newtonian fluid.",
        "",
        _table(["config", "a/dp", "fluid particles", "max abs err", "mean abs err",
                f"max abs err T in [{lo}, {hi}]", f"mean err T in [{lo}, {hi}]",
                "max abs err T >= 1", "wall"], rows),
        "",
        "Z at the data points for the finest run of each configuration (error in brackets):",
        "",
        _table(["T", "Z (Martin & Moyce)"] + [f"Z {k}, a/dp = {f['a_over_dp']}"
                                              for k, f in finest.items()], zrows),
        "",
        _images(r, rel),
        "",
    ]
    if core:
        met = core["max_abs_error_T_ge_1"] is not None and core["max_abs_error_T_ge_1"] <= 0.05
        series = sorted((x for x in runs if x["config"] == "core"), key=lambda x: x["a_over_dp"])
        trend = ", ".join(f"{_pct(x['max_abs_error_window'], 0)} at a/dp = {x['a_over_dp']}"
                          for x in series)
        ahead = core["mean_error_window"] > 0
        errs = [abs(e) if e is not None else -1.0 for e in core["rel_error"]]
        k_peak = max(range(len(errs)), key=errs.__getitem__)
        peak_t, peak_e = ref_t[k_peak], core["rel_error"][k_peak]
        lines += [
            f"**What it shows.** The `core` front at the finest resolution run here "
            f"(a/dp = {core['a_over_dp']}) is within {_pct(core['max_abs_error_T_ge_1'])} of "
            f"the data for T >= 1 (mean {_pct(core['mean_abs_error'])} over all points): the "
            f"5% target is **{'met' if met else 'not met'}** at this resolution. Largest error "
            f"in the test window by resolution: {trend}. The simulated front runs "
            f"{'*ahead* of' if ahead else 'behind'} the data in the test window. "
            + ("Numerical dam breaks commonly run ahead of these data; the usual "
               "explanations are the experiment's release and friction on its floor. "
               + ("The release is tested below (a rising gate) and does not explain the "
                  "early lead. " if gates else "") if ahead else "")
            + f"The error is largest at T = {peak_t:.2f} ({_pct(peak_e, 0, True)})"
            + (f" and {_pct(core['rel_error'][-1], 0, True)} at T = {ref_t[-1]:.2f}."
               if core["rel_error"][-1] is not None else "."),
        ]
        if core.get("stopped"):
            lines[-1] += (f" **That run did not finish:** {core['stopped']} (T = "
                          f"{max(t for t in core['T'] if t is not None):.2f}), so its errors "
                          f"cover only the data points before that; a time step that "
                          f"collapses is a local blow-up"
                          + ("." if "symplectic" in r.get("configs", {}).get("core", "") else
                             ": this run used the paper's density update (drho/dt from v, "
                             "explicit Euler for the acoustic coupling), which docs/PHYSICS.md "
                             "shows unstable for water without XSPH; scenes/dam_break.toml now "
                             "ships `simulation.density_update = \"symplectic\"`, which ran a "
                             "narrow tank (0.02 m) at the same a/dp on the CPU smoothly past "
                             "the t = 0.095 s where the paper's update blew up in it "
                             "(docs/validation/diag_dambreak_narrow80_cpu_*.txt); "
                             "this table awaits its GPU re-run."))
        dense = [x for x in series if "front_dense_max_shift" in x]
        if dense:
            thin = dense[-1]["front_dense_max_shift"] <= 0.02
            lines[-1] += (
                " Requiring 30 fluid neighbours within 2h instead of 3 moves the front by at "
                "most " + ", ".join(f"{x['front_dense_max_shift']:.3f} a (a/dp = "
                                    f"{x['a_over_dp']})" for x in dense) + " over the run"
                + (": the front is the liquid's, not a film of stray particles ahead of it."
                   if thin else ": at the finest resolution more than 0.02 a, so part of the "
                   "front is a thin sheet that 30 neighbours do not reach."))
        delayed = [x for x in series if "delay_T" in x]
        if delayed:
            drows = [[x["a_over_dp"], f"{x['delay_T']:.2f}",
                      f"{x['delay_T'] / math.sqrt(2 * common.G / r['a']) * 1e3:.0f} ms",
                      _pct(x["max_abs_error_delayed"]), f"{x['front_speed']:.2f}",
                      f"{x['front_speed_ref']:.2f}"] for x in delayed]
            lines += [
                "",
                "**Offset or speed?** A diagnostic beside the error, not a replacement for it: "
                "the constant delay dT that best aligns the simulated front with the data "
                "(Z_MM(T) against Z_sim(T - dT), least max |error| over T >= 1), and the front "
                "speed dZ/dT over T in [2, 3.4] (least squares) of the simulation and of the "
                "data:",
                "",
                _table(["a/dp", "best delay dT", "as time", "max abs err T >= 1, delayed",
                        "front speed dZ/dT", "Martin & Moyce dZ/dT"], drows),
                "",
                "When a delay of a few milliseconds aligns the curves to within a few percent, "
                "most of the difference is set up during the release (T < 1) and carried "
                "along; the difference of the late front speeds is the propagation part. "
                f"Here, at a/dp = {delayed[-1]['a_over_dp']}: a delay of "
                f"{delayed[-1]['delay_T']:.2f} leaves {_pct(delayed[-1]['max_abs_error_delayed'])}"
                f" max error, and the late front speed differs from the data's by "
                f"{_pct(delayed[-1]['front_speed'] / delayed[-1]['front_speed_ref'] - 1, 0, True)}"
                ".",
            ]
    if scene:
        lines += [
            "",
            f"The `scene` configuration (XSPH eps = 0.5) lags far behind the data "
            f"({_pct(scene['mean_error_window'], sign=True)} mean error in the test window at "
            f"a/dp = {scene['a_over_dp']}): XSPH applied to the velocity every step removes "
            "about eps of each particle's velocity difference to its neighbours per step, an "
            "effective kinematic viscosity of order eps h^2 / dt ~ eps h c0 / CFL, some 10^4 "
            "times water's at these resolutions (it shrinks only in proportion to h). That "
            "suits gels but makes a Newtonian dam break a very viscous fluid, which is why "
            "`dam_break.toml` ships the core's water (XSPH off).",
        ]
    pairs = _same_resolution(runs, "core", "verlet")
    if pairs:
        gaps = ", ".join(f"{_front_gap(c, v):.3f} a at a/dp = {c['a_over_dp']}"
                         for c, v in pairs)
        lines += [
            "",
            "The `verlet` configuration (the same water with `simulation.integrator = "
            "\"verlet\"`: DualSPHysics' Verlet scheme, one neighbour sweep per step instead "
            f"of the symplectic update's two) follows `core`'s front within {gaps} (largest "
            "|Z_verlet - Z_core| over the run); its errors against the data are in the tables "
            "above. `scenes/dam_break.toml` ships it (on the GPU the step is 1.6x faster: "
            "docs/PERFORMANCE.md).",
        ]
    if gates:
        lines += ["", *_dam_break_gates(r, runs, gates)]
    return "\n".join(lines)


def _dam_break_gates(r: dict, runs: list, gates: list) -> list[str]:
    """The release by a rising gate against the instant one (the `verlet` run at the same
    resolution: the gate scene's integrator)."""
    t = r["reference"]["T"]
    k_early = min(range(len(t)), key=lambda k: abs(t[k] - 1.19))
    instant = {x["a_over_dp"]: x for x in runs if x["config"] == "verlet"}
    table = []
    for x in sorted(gates, key=lambda g: (g["a_over_dp"], float(g["config"][4:]))):
        table.append([f"gate, {x['config'][4:]} m/s", x["a_over_dp"],
                      _pct(x["max_abs_error_T_ge_1"]), _pct(x["rel_error"][k_early], 0, True),
                      _pct(x["rel_error"][-1], 0, True), f"{x.get('delay_T', 0):.2f}",
                      f"{x.get('front_speed', float('nan')):.2f}"])
    for n in sorted({x["a_over_dp"] for x in gates}):
        if n in instant:
            x = instant[n]
            table.insert(0, ["instant (`verlet`)", n, _pct(x["max_abs_error_T_ge_1"]),
                             _pct(x["rel_error"][k_early], 0, True),
                             _pct(x["rel_error"][-1], 0, True), f"{x.get('delay_T', 0):.2f}",
                             f"{x.get('front_speed', float('nan')):.2f}"])
    best = min(gates, key=lambda g: g["max_abs_error_T_ge_1"])
    ref = instant.get(best["a_over_dp"])
    early = [x["rel_error"][k_early] for x in gates]
    late = [x["rel_error"][-1] for x in gates]
    text = [
        "**Released by a gate.** Is the front's lead the instant release at t = 0? The "
        "`verlet` column held by a gate (`scenes/dam_break_gate.toml`: a moving obstacle "
        "3 dp thick across the tank, lifted at a constant speed from t = 0, the time origin "
        "then being when the gate starts to move, as an experiment's clock starts at the "
        "release) gives:",
        "",
        _table(["release", "a/dp", "max abs err T >= 1", f"err at T = {t[k_early]:.2f}",
                f"err at T = {t[-1]:.2f}", "best delay dT", "front speed dZ/dT"], table),
        "",
        (f"At every lift speed the early front still leads the data "
         f"({_pct(min(early), 0, True)} to {_pct(max(early), 0, True)} at T = "
         f"{t[k_early]:.2f}"
         + (f"; {_pct(ref['rel_error'][k_early], 0, True)} with the instant release"
            if ref else "")
         + "): the water squeezed out under the rising gate forms the front at the floor as "
         "fast as the instant release does, so the release does not explain the early lead."
         if min(early) > 0.05 else
         f"The gate moves the early front to {_pct(min(early), 0, True)} to "
         f"{_pct(max(early), 0, True)} of the data at T = {t[k_early]:.2f}.")
        + f" The late front is {_pct(min(late), 0, True)} to {_pct(max(late), 0, True)} at "
        f"T = {t[-1]:.2f}"
        + (f", against {_pct(ref['rel_error'][-1], 0, True)} with the instant release"
           if ref else "")
        + ". The best of these "
        f"({best['config'][4:]} m/s) leaves {_pct(best['max_abs_error_T_ge_1'])} for "
        "T >= 1: the 5% target is "
        f"**{'met' if best['max_abs_error_T_ge_1'] <= 0.05 else 'not met'}** with a gate "
        "(Martin & Moyce's release mechanism and speed are not in the data, so no speed "
        "here is theirs).",
    ]
    return text


def _same_resolution(runs: list, a: str, b: str) -> list[tuple[dict, dict]]:
    """(run of config a, run of config b) at each resolution both ran, coarse first."""
    of_b = {x["a_over_dp"]: x for x in runs if x["config"] == b}
    return sorted(((x, of_b[x["a_over_dp"]]) for x in runs
                   if x["config"] == a and x["a_over_dp"] in of_b), key=lambda p: p[0]["a_over_dp"])


def _front_gap(a: dict, b: dict) -> float:
    """Largest |Z_a - Z_b| (in a) over the samples both runs reached."""
    za, zb = (np.array(x["Z"], dtype=float) for x in (a, b))
    n = min(len(za), len(zb))
    return float(np.nanmax(np.abs(za[:n] - zb[:n])))


def _still_water(r: dict, rel: str) -> str:
    rows = [[x["config"], f"{x['dp']:g}", x["fluid"], _pct(x["max_abs_error"], 2),
             _pct(x["rms_error"], 2), _pct(x["layer_max_abs_error"], 1),
             f"{x['speed_max']:.2e}", f"{x['speed_p95']:.2e}",
             f"{x['speed_max'] / x['v_free_fall']:.1e}", f"{x['wall_s']:.0f} s" + _stopped(x)]
            for x in r["runs"]]
    scene = [x for x in r["runs"] if x["config"] == "scene"]
    delta = [x for x in r["runs"] if x["config"] == "delta"]
    lines = [
        "## 2. Still water: hydrostatic pressure and residual speeds",
        "",
        "A 0.2 m column (`scenes/still_water.toml`, c = 0, hydrostatic initial density) in "
        "a 0.1 x 0.1 m box, run for 1 s; then the pressure against rho0 g (H - z), errors "
        "relative to the bottom pressure rho0 g H. **Probes**: the Shepard-interpolated "
        "pressure sum V_j P_j W / sum V_j W of the fluid at points on the column's vertical "
        "centre line every dp/2 from z = h to H - h (what an SPH pressure gauge reads). "
        "**Layers**: the mean pressure of each particle layer (thickness dp), which shows "
        "what the kernel averages over.",
        "",
        _table(["config", "dp", "fluid", "max abs err, probes", "rms err, probes",
                "max abs err, layer means", "max speed (m/s)", "95th pct speed (m/s)",
                "max speed / sqrt(2gH)", "wall"], rows),
        "",
        _images(r, rel),
        "",
    ]
    if scene and scene[-1]["layer_max_abs_error"] > 2 * scene[-1]["max_abs_error"]:
        f = scene[-1]
        lines += [
            f"**What it shows.** As shipped, the gauge profile is within "
            f"{_pct(f['max_abs_error'], 1)} of hydrostatic at dp = {f['dp']:g} and the "
            f"particles are at rest (max speed {f['speed_max']:.1e} m/s after 1 s). The "
            f"particles' own pressures are not: the layer means near the floor alternate "
            f"from layer to layer by up to {_pct(f['layer_max_abs_error'], 0)} of rho0 g H. "
            "The start-up transient (the wall particles start at rho0, i.e. zero pressure, "
            "under a fluid at hydrostatic pressure, so the bottom layers first sink into the "
            "floor and rebound) leaves a layered pressure pattern that exerts no net force on "
            "the lattice (an odd-even mode of the collocated scheme), so nothing damps it: "
            "XSPH smooths velocities, not densities. Starting the wall particles at the "
            "hydrostatic density of their depth would avoid the transient.",
        ]
    if delta:
        f = delta[-1]
        lines += [
            "",
            f"With delta-SPH (0.1) the layering is gone; the profile is within "
            f"{_pct(f['max_abs_error'], 1)} at dp = {f['dp']:g}. The diffusion is that of "
            "Fourtakas et al. (2019), which diffuses only the departure from the hydrostatic "
            "density difference (docs/PHYSICS.md). Without it (Molteni-Colagrossi alone, as before "
            "commit 098d383) the term diffused the hydrostatic gradient itself, one-sided at "
            "the floor: 5.5%, 4.0% and 2.6% at dp = 0.01, 0.005 and 0.0025, and the column "
            "sank into the floor within a few seconds (docs/PHYSICS.md).",
        ]
    seed = [x for x in r["runs"] if x["config"] == "water_seed"]
    symp = [x for x in r["runs"] if x["config"] == "water_symplectic"]
    if seed and symp:
        a, b = seed[-1], symp[-1]
        lines += [
            "",
            f"**Without XSPH** (the dam break's water: alpha 0.01, delta-SPH 0.1) the seed's "
            f"step does not keep the water still: max speed {a['speed_max']:.2g} m/s after "
            f"1 s at dp = {a['dp']:g} ({a['speed_max'] / a['v_free_fall']:.1e} of the "
            "free-fall speed). It integrates the pressure-density coupling with explicit "
            "Euler (drho/dt from v and the force from rho, both of the same step), under "
            "which an acoustic mode grows by about (c k dt)^2 / 2 per step; XSPH's smoothing "
            "of the velocity damps that in the gel scenes, delta-SPH alone barely. With "
            "`simulation.density_update = \"symplectic\"` (drho/dt from v* in the second "
            f"sweep) the same water stays at rest: max speed {b['speed_max']:.1e} m/s, gauge "
            f"profile within {_pct(b['max_abs_error'], 1)} of hydrostatic.",
        ]
    return "\n".join(lines)


def _drops(r: dict, rel: str) -> str:
    rows = [[x["label"], x["fluid"], f"{x['t_landing']:.2f}", f"{1000 * x['bounce']:.1f}",
             f"{x['lift_off_dp']:.2f}", f"{x['min_height'] / x['initial_height']:.2f}",
             f"{x['max_width'] / x['initial_width']:.2f}", f"{x['final_height']:.3f}",
             f"{x['final_width']:.3f}", f"{x['final_aspect']:.2f}",
             x["connections"].get("stuck_particles", 0), f"{x['wall_s']:.0f} s" + _stopped(x)]
            for x in r["runs"]]
    by = {x["label"]: x for x in r["runs"]}
    lines = [
        "## 3. The paper's drops: sphere (c = 0.01, 0.001, 0.0005, stick off and on), cube",
        "",
        f"The sphere r = 0.2 m falls 0.1 m onto the floor (`scenes/sphere*.toml`), the cube "
        f"of side 0.3 m falls 0.3 m (`scenes/cube.toml`); dp = {r['dp']:g}. Height = z "
        "extent + dp, width = x extent + dp. First landing: the first minimum of the centre "
        "of mass z_cm; bounce: how far z_cm rises after it; lift-off: how far the lowest "
        "particle rises after it (in dp: 0 when the blob stays on the floor); final: means "
        f"over the last {drops.FINAL_WINDOW} s.",
        "",
        _table(["run", "fluid", "first landing (s)", "bounce of z_cm (mm)", "lift-off (dp)",
                "min height / initial", "max width / initial", "final height (m)",
                "final width (m)", "final height/width", "stuck particles", "wall"], rows),
        "",
        _images(r, rel),
        "",
    ]
    need = ("sphere c=0.01", "sphere c=0.001", "sphere c=0.0005", "sphere c=0.01 stick")
    if all(k in by for k in need):
        a, b, c, s = (by[k] for k in need)
        flatter = a["final_aspect"] > b["final_aspect"] > c["final_aspect"]
        lines += [
            "**What it shows** (the paper's claims, SPEC §6):",
            f"- with stick off the c = 0.01 sphere bounces (z_cm rises "
            f"{1000 * a['bounce']:.0f} mm after the first landing, its lowest particle lifts "
            f"{a['lift_off_dp']:.1f} dp off the floor) and keeps its shape (final "
            f"height/width {a['final_aspect']:.2f});",
            f"- lower c spreads flatter: final height/width {a['final_aspect']:.2f} (c = "
            f"0.01), {b['final_aspect']:.2f} (0.001), {c['final_aspect']:.2f} (0.0005)"
            f" - {'monotonic in c, as in Fig. 8' if flatter else 'NOT monotonic in c'}; the "
            f"softer gels also bounce less ({1000 * b['bounce']:.0f} and "
            f"{1000 * c['bounce']:.0f} mm);",
            f"- with stick on the sphere does not rebound: its lowest particles stay on the "
            f"floor (lift-off {s['lift_off_dp']:.2f} dp against {a['lift_off_dp']:.2f} dp "
            f"without stick) while the body above still springs back (z_cm rises "
            f"{1000 * s['bounce']:.0f} mm, against {1000 * a['bounce']:.0f} mm); "
            f"{s['connections'].get('stuck_particles', 0)} particles hold boundary "
            "connections at the end.",
        ]
    if "cube c=0.01" in by:
        q = by["cube c=0.01"]
        lines += [f"- the cube bounces (z_cm rises {1000 * q['bounce']:.0f} mm, lift-off "
                  f"{q['lift_off_dp']:.1f} dp) and ends at height/width "
                  f"{q['final_aspect']:.2f}."]
    return "\n".join(lines)


def _pyramid(r: dict, rel: str) -> str:
    rows = [["on" if x["stick"] else "off", x["fluid"], f"{x['t_contact']:.2f}",
             f"{x['tip_z_start']:.3f}", f"{x['tip_z_contact']:.3f}", f"{x['tip_z_end']:.3f}",
             f"{x['tip_sag']:.3f}", f"{x['tip_bend']:.3f}", f"{x['z_cm_contact']:.3f}",
             f"{x['z_cm_end']:.3f}",
             f"{x['x_cm_end']:.3f}", x["stuck_end"], f"{x['wall_s']:.0f} s" + _stopped(x)]
            for x in r["runs"]]
    on = [x for x in r["runs"] if x["stick"]]
    off = [x for x in r["runs"] if not x["stick"]]
    lines = [
        "## 4. The pyramid thrown against the wall (stick on)",
        "",
        f"The tetrahedron of `scenes/pyramid.toml` (c = 0.01, v0 = 10 m/s along x, dp = "
        f"{r['dp']:g}) hits the wall at x = 5. Tip: the mean of the "
        f"{on[0]['tip_particles'] if on else '?'} "
        f"particles that start within {pyramid.TIP_DEPTH} m of the apex (2, 2, 4). Contact: "
        "the first stuck particle (stick on) or the front within 3 dp of the wall (stick off); "
        "sag: tip height at contact - tip height at the end; bend: the same for the tip's "
        "height above the centre of mass (the sag that is not the whole body hanging lower).",
        "",
        _table(["stick", "fluid", "contact (s)", "tip z at start", "tip z at contact",
                "tip z at end", "tip sag (m)", "tip bend (m)", "z_cm at contact", "z_cm at end",
                "x_cm at end",
                "stuck particles at end", "wall"], rows),
        "",
        _images(r, rel),
        "",
    ]
    if on and off and off[0]["z_cm_end"] < on[0]["z_cm_end"] - 0.5:
        a, b = on[0], off[0]
        lines += [
            f"**What it shows.** With stick on the body stays on the wall (centre of mass at "
            f"z = {a['z_cm_end']:.2f} m at the end, {a['stuck_end']} particles stuck) and its "
            f"tip sags {a['tip_sag']:.2f} m under gravity after the contact, as in the paper's "
            f"Fig. 10; with stick off it slides down the wall to the floor (centre of mass at "
            f"z = {b['z_cm_end']:.2f} m). "
            + (f"Most of the sag is the whole body hanging lower on its stretched wall and "
               f"internal connections (its centre of mass sinks "
               f"{a['z_cm_contact'] - a['z_cm_end']:.2f} m); relative to the body the tip "
               f"hardly bends ({abs(a['tip_bend']):.3f} m) at this resolution."
               if abs(a["tip_bend"]) < 0.5 * abs(a["tip_sag"]) else
               f"The tip bends down relative to the body by {a['tip_bend']:.2f} m.")
        ]
    return "\n".join(lines)


def _conservation(r: dict, rel: str) -> str:
    mrows = [[x["label"], x["fluid"], f"{x['max_dP']:.1e}", f"{x['max_dL']:.2f}",
              f"{x['L_z_end']:.3f}", x["steps"], f"{x['wall_s']:.0f} s" + _stopped(x)]
             for x in r["momentum"]]
    erows = [[x["label"], x["fluid"], f"{x['max_KE_PE_minus_E0']:+.1e}",
              f"{x['max_total_minus_E0']:+.3f}", f"{x['max_total_rise']:.3f}",
              f"{x['total_end']:.3f}", f"{x['dissipated_end']:.3f}",
              f"{x['wall_s']:.0f} s" + _stopped(x)] for x in r["energy"]]
    ms, es = r["momentum_setup"], r["energy_setup"]
    lines = [
        "## 5. Conservation: momentum, energy budget of a drop",
        "",
        f"**Momentum.** Two spheres (r = 0.05 m, dp = {ms['dp']:g}, 0.04 m apart: no "
        f"connection joins them) collide off-centre (offset 0.03 m) at 2 m/s relative speed, "
        f"run for {ms['t_end']} s, no walls, no gravity. Linear momentum "
        "error |P - P0| (largest component) relative to sum |m v0|, the float32 round-off "
        "scale; angular momentum L about the origin relative to sum |m (x - x_cm) x v0|.",
        "",
        _table(["variant", "fluid", "max abs dP (rel.)", "max abs dL (rel.)", "L_z end / L_z0",
                "steps", "wall"], mrows),
        "",
        f"**Energy budget.** The sphere drop (dp = {es['dp']:g}, {es['t_end']} s), E0 = the "
        "initial potential energy sum m g z. Tracked: kinetic, potential (from the floor), "
        "compression energy of the Tait fluid sum m e(rho) with e = (B/rho0)((x^6 - 1)/6 + "
        "1/x - 1), x = rho/rho0, and the energy held by stretched connections sum k s^2/2 "
        "with k = c m / (2 dt^2) (the correction removes the fraction c of a stretch s per "
        "step: a spring of that stiffness on each particle of an equal-mass pair). "
        "Dissipated = E0 - the sum. All in units of E0; 'max rise' is the largest increase "
        "of the total between two samples (0.005 s apart).",
        "",
        _table(["variant", "fluid", "max (KE+PE)/E0 - 1, t > 0", "max total/E0 - 1",
                "max rise of total", "total at end", "dissipated at end", "wall"], erows),
        "",
        _images(r, rel),
        "",
    ]
    mom = {x["label"]: x for x in r["momentum"]}
    en = {x["label"]: x for x in r["energy"]}
    paper = en.get("c=0.01, eps=0.5 (paper)")
    low = en.get("c=0.01, eps=0.1")
    symp = en.get("c=0.01, eps=0.1, symplectic")
    quarter = en.get("c=0.01, eps=0.25")
    newton = en.get("c=0, eps=0.5 (Newtonian)")
    if mom and paper:
        base = mom.get("c=0.01, eps=0.5")
        noxsph = mom.get("c=0.01, eps=0, dt=0.02 h/c0")
        lines += [
            "**What it shows.**",
            f"- Linear momentum is conserved to round-off (max "
            f"{max(x['max_dP'] for x in r['momentum']):.0e}"
            " of sum |m v|) in every variant: pressure, XSPH and connection terms are "
            "antisymmetric pair terms. (XSPH's m_j/rho_j weight is antisymmetric only for "
            "rho_i = rho_j; the error is second order and below round-off here.)",
        ]
        liquid = mom.get("c=0, eps=0.5")
        if base and noxsph and liquid:
            lines += [
                f"- Angular momentum is not conserved with XSPH on: after the off-centre hit "
                f"{base['L_z_end']:.0%} of L_z is left for the gels (c = 0.01, they bounce "
                f"apart) and {liquid['L_z_end']:.0%} for the liquid blobs (c = 0, they merge "
                f"into one blob that should keep spinning), against {noxsph['L_z_end']:.1%} "
                "with XSPH off (central pressure and connection forces only). XSPH pulls each "
                "velocity toward its neighbours' kernel average, which is not a central "
                "force and damps rigid rotation at free surfaces. Like c, its strength is "
                "per step: at half the time step it acts twice as often. XSPH off, the gels' "
                f"bounce is nearly elastic (kinetic energy after the hit "
                f"{noxsph['series']['KE'][-1] / noxsph['series']['KE'][0]:.0%} of before, "
                f"{base['series']['KE'][-1] / base['series']['KE'][0]:.0%} with eps = 0.5).",
            ]
        lines += [
            f"- The paper's drop never gains energy: kinetic + potential stays below E0 after "
            f"t = 0 (max {paper['max_KE_PE_minus_E0']:+.1e} E0), and the total including compression "
            f"and connection energy only falls (largest rise between samples "
            f"{paper['max_total_rise']:.3f} E0, within the approximation of the connection "
            "energy). The plot shows where the energy goes: at each impact kinetic energy is "
            "stored as connection stretch and compression, most of it comes back in the "
            "bounce, and a step is dissipated (XSPH smoothing the velocity differences and "
            "the inelastic position-based corrections). "
            + (f"With eps = 0.25 less is dissipated ({quarter['dissipated_end']:.0%} of E0 "
               f"against {paper['dissipated_end']:.0%}), but its total rises by up to "
               f"{quarter['max_total_rise']:.3f} E0 between samples: it is near the stability "
               "limit (below). " if quarter else "")
            + (f"The Newtonian drop (c = 0) keeps no elastic store and dissipates "
               f"{newton['dissipated_end']:.0%} of E0." if newton else ""),
        ]
        if low:
            lines += [
                f"- **The scheme is stable only with strong XSPH.** With eps = 0.1 the drop "
                f"*gains* energy (total up to {1 + low['max_total_minus_E0']:.1f} E0"
                f"{'; ' + low['stopped'] if low['stopped'] else ''}), and so does eps = 0 "
                "at the default CFL (not run here: it blows up). This is consistent with the "
                "update of SPEC §1/§2: drho/dt is taken from the old velocity and a from the "
                "old density and both are applied at once, a forward-Euler step for the "
                "acoustic (density-velocity) oscillation, which amplifies it by "
                "sqrt(1 + (omega dt)^2) per step at any time step unless something damps it "
                "(XSPH at eps ~ 0.5, or a much smaller step: the eps = 0 momentum run above "
                "at CFL 0.02 is stable). Updating rho with the new velocity v* (symplectic "
                "Euler, in the second sweep: `simulation.density_update = \"symplectic\"`) "
                + (f"removes the growth: the same eps = 0.1 drop never gains energy (max "
                   f"total/E0 - 1 = {symp['max_total_minus_E0']:+.1e}) and ends at "
                   f"{symp['total_end']:.2f} E0." if symp else "removes the growth at the quick "
                   "resolution (`tests/test_validation.py::test_weakly_damped_drop_with_"
                   "symplectic_density_never_gains_energy`; this run is from before the "
                   "update existed and has no such variant)."),
            ]
    return "\n".join(line for line in lines if line is not None)


def _viscous_shear(r: dict, rel: str) -> str:
    runs = r["runs"]
    lattice = [viscous_shear.lattice_operator_ratio(x["h"] / x["dp"], x["particles_across"])
               for x in runs]
    rows = [[f"{x['dp']:g}", str(x["particles_across"]), f"{x['fluid']:,}", str(x["steps"]),
             f"{x['rate']:.3f}", f"{x['rate_expected']:.3f}", f"**{x['rate_ratio']:.3f}**",
             f"{op:.3f}", f"{x['wall_s']:.0f} s" + _stopped(x)] for x, op in zip(runs, lattice)]
    last = runs[-1]
    hf = last["h"] / last["dp"]
    wide = {f: viscous_shear.lattice_operator_ratio(f, last["particles_across"])
            for f in (2.0, 3.0)}
    ratios = ", ".join(f"{x['rate_ratio']:.3f}" for x in runs)
    across = ", ".join(str(x["particles_across"]) for x in runs)
    return "\n".join([
        "## 6. Viscous shear layer: the physical viscosity against Stokes' decay",
        "",
        "Beyond the paper: `fluid.viscosity` (a kinematic nu, Monaghan's 2005 form, "
        "docs/PHYSICS.md). `scenes/viscous_shear.toml`: a channel of height L = 0.1 m "
        "between no-slip walls (0.4 x 0.2 m, walls on all six faces, no gravity), the lower "
        f"half of the water at +{last['U']:g} m/s along x, the upper half at "
        f"-{last['U']:g} m/s, nu = {last['nu']:g} m^2/s, c = 0, no XSPH, no artificial "
        "viscosity. The profile's sin(2 pi z / L) mode decays as exp(-nu k^2 t), "
        "k = 2 pi / L, whatever the square wave's faster modes do; its amplitude is "
        "projected from v_x in the channel's middle (away from its ends and side walls) and "
        f"its rate fitted over t in [{r['fit_from']:g}, 0.05] s. The last column is what "
        "the discrete term itself gives in the interior: its SPH sum on an unbounded cubic "
        "lattice in this flow, divided by nu laplacian(v) (no walls, no disorder; "
        "`viscous_shear.lattice_operator_ratio`).",
        "",
        _table(["dp (m)", "particles across L", "fluid", "steps", "rate (1/s)",
                "nu k^2 (1/s)", "rate / nu k^2", "lattice operator / nu laplacian", "wall"],
               rows),
        "",
        _images(r, rel),
        "",
        f"**What it shows.** The measured decay rate rises toward Stokes' with resolution "
        f"({ratios} of nu k^2 at {across} particles "
        f"across), but this is not a convergence to the exact rate: at a fixed h = "
        f"{hf:g} dp the SPH sum of the viscous term carries an error of its own that does "
        f"not vanish with dp (the lattice column levels off at {lattice[-1]:.3f}), and "
        "shrinks only as h / dp grows (at "
        f"{last['particles_across']} across: {wide[2.0]:.3f} at h = 2 dp, {wide[3.0]:.3f} at "
        "3 dp; the term's factor 2 (d + 2) = 10 is right in the continuum limit). The "
        "coarse runs fall short of the lattice value by the walls' share (the no-slip "
        "condition comes from the wall particles' zero velocity in the same pair term, whose "
        "kernel sum the wall cuts); the finest run decays faster than the lattice operator "
        "alone would, for a reason not isolated here (its particles leave the lattice as "
        "the layers shear past each other, and the lattice number is for particles on it). "
        "Read the table as: with h = 1.5 dp the viscosity acts as about 0.86-0.96 of nu.",
    ])


def _viscous_spread(r: dict, rel: str) -> str:
    runs = r["runs"]
    marks = [t for t in (0.5, 1.0, 2.0, 5.0) if any(abs(t - u) < 1e-3 for u in
                                                     runs[0]["series"]["t"])]

    def at(x: dict, t: float) -> str:
        ts = x["series"]["t"]
        k = min(range(len(ts)), key=lambda i: abs(ts[i] - t))
        q = x["front_ratio"][k]
        return f"{q:.3f}" if abs(ts[k] - t) < 1e-3 and q is not None else ""

    def load(x: dict) -> str:
        q = x.get("wall_load_ratio_end")
        return f"{q:.2f}" if q is not None else ""

    rows = [[f"`{x.get('config', 'dynamic')}`", f"{x['dp']:g}", f"{x['fluid']:,}",
             str(x["steps"]), *[at(x, t) for t in marks],
             _pct(x["max_abs_error_late"]) if x["max_abs_error_late"] is not None else "",
             f"{x['exponent']:.3f}" if x["exponent"] is not None else "",
             f"{x['thickness_end_dp']:.1f}", f"{x['reynolds_end']:.2g}", load(x),
             f"{x['wall_s']:.0f} s" + _stopped(x)] for x in runs]
    last = runs[-1]
    configs = "; ".join(f"`{k}`: {v}" for k, v in r.get("config_text", {}).items())
    return "\n".join([
        "## 7. Viscous spreading: a viscous gravity current against Huppert (1982)",
        "",
        "Beyond the paper: `fluid.viscosity` with a free surface and a no-slip floor. "
        f"`scenes/viscous_spread.toml`: a ball of liquid (radius 0.1 m, nu = {last['nu']:g} "
        "m^2/s, c = 0, no XSPH) resting on the floor slumps and spreads; once the current is "
        "thin and slow (lubrication) its front follows Huppert's similarity solution for a "
        f"constant volume, r_N = {r['eta_n']:.3f} (g V^3 t / (3 nu))^(1/8), V = N dp^3. The "
        "front: the largest distance from the ball's axis of a particle with 3 or more "
        "neighbours within 2h. Columns: front / r_N at the times given, the largest "
        f"|front / r_N - 1| for t >= {r['fit_from']:g} s, the exponent of r ~ t^a fitted there "
        "(Huppert: 1/8 = 0.125), at the end the current's mean thickness V / (pi r^2) in "
        "particle spacings and its Reynolds number (front speed x thickness / nu), and "
        "'floor / weight': the mean pressure of the floor's top layer of wall particles "
        "under the inner three quarters of the current over the weight of the liquid above "
        "it (rho0 g (volume per area + dp/2); 1 for a floor that holds the liquid "
        "hydrostatically)." + (f" **Configurations**: {configs}." if configs else ""),
        "",
        _table(["config", "dp (m)", "fluid", "steps", *[f"t = {t:g} s" for t in marks],
                f"max err t >= {r['fit_from']:g}", "exponent", "thickness (dp)", "Re",
                "floor / weight", "wall"], rows),
        "",
        _images(r, rel),
        "",
        _spread_findings(r),
    ])


def _span(values: list[float], fmt: str) -> str:
    """'a-b' of the values' range, or 'a' when they are one value."""
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo}-{hi}"


def _spread_findings(r: dict) -> str:
    runs = r["runs"]
    by = {}
    for x in runs:
        by.setdefault(x.get("config", "dynamic"), []).append(x)
    adami, dynamic = by.get("adami", []), by.get("dynamic", [])
    out = []

    def end(x):  # (time, front / r_N) at the run's last time with a front
        return max((u, q) for u, q in zip(x["series"]["t"], x["front_ratio"]) if q is not None)

    if adami:
        errs = ", ".join(f"{_pct(x['max_abs_error_late'])} at dp = {x['dp']:g}" for x in adami)
        exps = [x["exponent"] for x in adami if x["exponent"] is not None]
        ends = " / ".join(f"{q:.3f} at {u:.3g} s" for u, q in map(end, adami))
        loads = ", ".join(f"{x['wall_load_ratio_end']:.2f} (the current {x['thickness_end_dp']:.1f}"
                          " particle spacings thick)" for x in adami
                          if x.get("wall_load_ratio_end"))
        worst = max(x["max_abs_error_late"] for x in adami)
        out.append(
            f"**What it shows.** With Adami's walls (`adami`, the scene as shipped) the front "
            f"follows Huppert's solution: largest |front / r_N - 1| for t >= {r['fit_from']:g} s "
            f"{errs}; front / r_N {ends} (the last time measured); exponent "
            + (_span(exps, "{:.3f}") if exps else "-")
            + " against 1/8 over the same times (the current has not fully reached the "
            "similarity regime: the exponent fitted from 1 s includes the end of the "
            "slump)." + (f" The floor under it holds {loads} of the liquid's weight at "
                         "the end." if loads else "")
            + (f" Within {_pct(worst)} of Huppert's front at every resolution run."
               if worst < 0.1 else ""))
    if dynamic:
        x = dynamic[0]
        u, q = end(x)
        load = x.get("wall_load_ratio_end")
        out.append(
            f"On the seed's dynamic walls (`dynamic`, no delta-SPH) the same liquid runs ahead: "
            f"front / r_N {q:.3f} at {u:.3g} s (dp = {x['dp']:g}), exponent "
            + (f"{x['exponent']:.3f}" if x["exponent"] is not None else "-")
            + (f"; its floor presses up with {load:.1f} times the weight of the liquid on it"
               if load else "")
            + ". A dynamic wall particle's density comes from continuity (clamped to rho >= "
            "rho0), so it keeps the compression it had under the ball (and gains more from "
            "the noise of the fluid moving over it) instead of relaxing as the ball thins: "
            "the thin current then rides on that pressure 1.5-2.5 dp above the wall "
            "particles, where the kernel hardly reaches them, and slides over the floor as a "
            "plug (at t = 2 s, dp = 0.01, CPU: the same radial speed in its bottom and top "
            "layers) instead of shearing across its depth as a no-slip floor makes it; that "
            "is why it spread as t^0.23-t^0.25 at every resolution (0.005, 0.0035, 0.0025 "
            "in earlier runs: NVIDIA H200, 238248c). Adami's walls take their pressure "
            "from the fluid around them each step (plus the hydrostatic difference to them) "
            "and give the viscous term "
            "the fluid's velocity mirrored through the wall's; delta-SPH keeps the thin "
            "current's pressure smooth (without it, 1.07 of r_N at 2 s at dp = 0.01 with "
            "Adami's walls; 1.02 with it; 1.19 with neither; CPU runs).")
    return " ".join(out)


def _viscous_film(r: dict, rel: str) -> str:
    runs = r["runs"]

    def f3(v) -> str:
        return f"{v:.3f}" if v is not None else ""

    rows = [[f"`{x['config']}`", f"{x['dp']:g}", str(x["layers"]), f"{x['fluid']:,}",
             str(x["steps"]), f3(x["mean_ratio"]), f3(x["bottom_ratio"]),
             _pct(x["max_profile_error"]) if x["max_profile_error"] is not None else "",
             f"{x['wall_s']:.0f} s" + _stopped(x)] for x in runs]
    x0 = runs[0]
    configs = "; ".join(f"`{k}`: {v}" for k, v in r.get("config_text", {}).items())
    adami = [x for x in runs if x["config"] == "adami"]
    dynamic = [x for x in runs if x["config"] == "dynamic"]
    findings = []
    if adami:
        findings.append(
            "**What it shows.** On Adami's walls the film flows at "
            + ", ".join(f"{x['mean_ratio']:.3f}" for x in adami)
            + " of Nusselt's mean speed at dp = " + ", ".join(f"{x['dp']:g}" for x in adami)
            + " (" + ", ".join(str(x["layers"]) for x in adami) + " particle layers deep), "
            "its bottom layer at " + ", ".join(f"{x['bottom_ratio']:.3f}" for x in adami)
            + " of u(z) there: no-slip at the floor's surface. What is left over is mostly "
            "the viscous term's own error at h = 1.5 dp (it acts as about 0.92-0.96 of nu, "
            "section 6; a film at a given slope flows as 1 / nu).")
    if dynamic:
        findings.append(
            "On the seed's dynamic walls the same film slips: "
            + ", ".join(f"{x['mean_ratio']:.3f}" for x in dynamic)
            + " of Nusselt's mean speed, its bottom layer at "
            + ", ".join(f"{x['bottom_ratio']:.2f}" for x in dynamic)
            + " of u(z) (dp = " + ", ".join(f"{x['dp']:g}" for x in dynamic) + "): the "
            "viscous term sees the wall particles at rest instead of the fluid's velocity "
            "mirrored through the wall, a weaker drag (no-slip at most at the wall "
            "particles' layer, dp/2 below the floor's surface), and the wall's pressure by "
            "continuity holds the fluid off them; the lowest layer slides.")
    return "\n".join([
        f"## 8. {TITLE_FILM}",
        "",
        "Beyond the paper: `fluid.viscosity` with a no-slip floor and a free surface, the "
        "flow Huppert's current (section 7) is made of. `scenes/viscous_film.toml`: a slab "
        f"{x0['depth']:g} m deep of nu = {x0['nu']:g} m^2/s liquid on a floor, gravity "
        f"tilted by {x0['slope_deg']:.0f} degrees, no side walls; at t = {r['t_end']:g} s "
        "(over ten viscous times 4 H^2 / (pi^2 nu)) its middle should flow as Nusselt's "
        "film, u(z) = (g sin th / nu) (H z - z^2 / 2), z from the floor's surface, mean "
        "g sin th H^2 / (3 nu). Columns: the mean downslope speed of the slab's middle over "
        "Nusselt's mean, the lowest particle layer's speed over u(z) at its mean height, "
        "and the largest difference of a layer's mean speed from u(z), over Nusselt's "
        "surface speed." + (f" **Configurations**: {configs}." if configs else ""),
        "",
        _table(["config", "dp (m)", "layers", "fluid", "steps", "mean / Nusselt",
                "bottom layer / u(z)", "max layer error", "wall"], rows),
        "",
        _images(r, rel),
        "",
        " ".join(findings),
    ])


TITLE_FILM = viscous_film.TITLE + " (no-slip floor, free surface)"


SECTIONS = {
    dam_break.NAME: _dam_break,
    still_water.NAME: _still_water,
    drops.NAME: _drops,
    pyramid.NAME: _pyramid,
    conservation.NAME: _conservation,
    viscous_shear.NAME: _viscous_shear,
    viscous_spread.NAME: _viscous_spread,
    viscous_film.NAME: _viscous_film,
}


def _tests_section() -> str:
    return "\n".join([
        "## Tests",
        "",
        "`tests/test_validation.py` runs the quick versions of the checks above in `make "
        "test` (CPU, 2 threads, under 25 s each) with tolerances set from the measured "
        "numbers: the dam-break front at a/dp = 10 (`core`) within 20% of Martin & Moyce for "
        "T in [1, 2.5] (measured about 16%: a coarse front runs ahead of the data, and the "
        "XSPH-on `scene` configuration, 35% behind, fails it); the still-water gauge "
        "profile within 4% of hydrostatic at dp = 0.01 (measured about 2%); kinetic + "
        "potential energy of the paper's drop never above E0 by more than float32 "
        "round-off; linear momentum of the free collision conserved to 1e-6 of sum |m v| "
        "(measured 2.5e-7); the viscous shear layer's decay rate within 20% of Stokes' at "
        "20 particles across the channel (measured 0.86 nu k^2) and its error shrinking "
        "from 10 to 20 (to 0.56 of it); the viscous gravity current's front within 5% of "
        "Huppert's within 3% at t = 1 s and 7% at 0.5 s on Adami's walls (dp = 0.01; "
        "measured 0.994 and 0.949), the floor under it holding the liquid's weight within "
        "15% (0.96), and on dynamic walls more than 3 times that weight (9.4) and ahead "
        "(1.075 at 1 s); in `tests/test_walls.py`, Nusselt's film at dp = 0.005 within 8% "
        "of his mean speed on Adami's walls (1.05) and over 1.2 on dynamic walls (1.31), "
        "and still water's wall pressure on Adami's walls within 0.5% of hydrostatic. "
        "The paper's drop behaviours (bounce, stick, "
        "spreading with c) are asserted in `tests/test_physics.py` and not repeated.",
    ])


def write(out: Path, doc: Path) -> None:
    """Regenerate `doc` from the `<case>.json` files in `out` (cases not run: marked so)."""
    results = {name: r for name in CASES
               if (r := common.read_json(out / f"{name}.json")) is not None}
    rel = os.path.relpath(out, doc.parent)
    parts = [
        "# Validation",
        "",
        "The physics measured against reference data (issue 5): the dam break against "
        "Martin & Moyce, still water against hydrostatics, the paper's behaviours as "
        "numbers, conservation and the energy budget, and the physical viscosity against "
        "Stokes' decay of a shear layer, Huppert's viscous gravity current and Nusselt's "
        "film. "
        "**Generated** by `make validate` "
        "(`python -m vesph.validate`) from the JSON results in "
        f"[`{rel}/`]({rel}/) (one file per case, every measured series included); do not "
        "edit by hand.",
        "",
        "```sh",
        "make validate                                    # full on a CUDA GPU, quick on CPU",
        "python -m vesph.validate --full --backend cuda   # the paper's resolutions (GPU)",
        "python -m vesph.validate --quick --backend cpu   # coarse, minutes on 2 cores",
        "python -m vesph.validate --cases dam_break       # one case; the report keeps the others",
        "python -m vesph.validate --report-only           # rebuild this file from the JSON",
        "```",
        "",
        "Which results came from where (**quick** = coarse resolutions, **full** = the "
        "paper's; each section names its resolution):",
        "",
        _provenance(results),
        "",
    ]
    if any(r["mode"] == "quick" for r in results.values()):
        parts += ["Cases marked **quick** hold the coarse CPU versions; "
                  "`python -m vesph.validate --full --backend cuda` on a GPU machine replaces "
                  "them with the paper's resolutions (a few minutes on an H100).", ""]
    for name, section in SECTIONS.items():
        if name in results:
            parts += [section(results[name], rel), ""]
        else:
            parts += [f"## {CASES[name].TITLE}", "", "Not run yet.", ""]
    parts.append(_tests_section())
    doc.parent.mkdir(parents=True, exist_ok=True)
    tmp = doc.with_name(doc.name + ".tmp")
    tmp.write_text("\n".join(parts) + "\n")
    os.replace(tmp, doc)


