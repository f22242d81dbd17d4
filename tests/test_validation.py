"""Quick versions of the validation cases (vesph.validate --quick, docs/VALIDATION.md):
measured against reference data with tolerances set from what the quick runs measure, each
able to fail. The paper's drop behaviours (bounce, stick, spreading with c) and the
momentum of translating and colliding boxes are in test_physics.py and not repeated."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vesph
from vesph.validate import (common, conservation, dam_break, still_water, viscous_shear,
                            viscous_spread)

QUICK = common.Settings(mode="quick", backend="cpu", threads=2, out=None, plots=False)


# ----------------------------------------------------------------------------- helpers


def test_connected_front_ignores_detached_droplets():
    # A block of particles on a lattice plus one droplet ahead: the front is the block's.
    dp, h = 0.01, 0.015
    g = np.arange(10) * dp
    block = np.stack(np.meshgrid(g, g[:4], g[:4], indexing="ij"), -1).reshape(-1, 3)
    drop = np.array([[0.2, 0.0, 0.0], [0.205, 0.0, 0.0]])  # two particles: < 3 neighbours
    x = np.vstack([block, drop])
    assert common.connected_front(x, 2 * h) == pytest.approx(0.09)
    assert common.connected_front(x, 2 * h, min_neighbours=1) == pytest.approx(0.205)


def test_neighbour_counts_match_brute_force():
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 0.1, size=(400, 3))
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    expected = (d < 0.02).sum(axis=1) - 1
    np.testing.assert_array_equal(common.neighbour_counts(x, 0.02), expected)


def test_lattice_pairs_are_the_solver_connections():
    # The energy budget recomputes the connections from the initial lattice (SPEC §1);
    # they must be exactly the solver's fluid-fluid connections (counted both ways).
    sim = vesph.Simulation(common.scene("sphere", {"simulation.dp": 0.04}), backend="cpu",
                           threads=1)
    init = sim.initial
    i, j = common.lattice_pairs(init.fluid_positions.astype(np.float64), init.dp,
                                init.connection_radius)
    assert 2 * len(i) == sim.connection_stats()["fluid_connections"]
    r = np.linalg.norm(init.fluid_positions[i] - init.fluid_positions[j], axis=1)
    assert r.max() < init.connection_radius and np.all(i != j)
    # A radius on a lattice shell (h = 2 dp): the shell is connected whole, by both.
    sim = vesph.Simulation(common.scene("sphere", {"simulation.dp": 0.04,
                                                   "simulation.h_factor": 2.0}),
                           backend="cpu", threads=1)
    init = sim.initial
    i, j = common.lattice_pairs(init.fluid_positions.astype(np.float64), init.dp,
                                init.connection_radius)
    assert 2 * len(i) == sim.connection_stats()["fluid_connections"]
    r = np.linalg.norm(init.fluid_positions[i] - init.fluid_positions[j], axis=1)
    assert np.isclose(r.max(), 2 * init.dp, rtol=1e-5)


def test_compression_energy_is_the_work_of_the_tait_pressure():
    # e(rho) = int P / rho^2 drho: its derivative must be P(rho) / rho^2.
    rho0, B, rho = 1000.0, 2.8e5, np.array([980.0, 1000.0, 1020.0])
    e = [common.compression_energy(np.array([r]), rho0, B, 1.0) for r in rho]
    p = B * ((rho / rho0) ** 7 - 1)
    assert e[1] == 0.0 and min(e) >= 0.0
    for r, p_r in zip(rho, p):
        de = (common.compression_energy(np.array([r + 0.01]), rho0, B, 1.0)
              - common.compression_energy(np.array([r - 0.01]), rho0, B, 1.0)) / 0.02
        assert de == pytest.approx(p_r / r**2, rel=1e-4, abs=1e-9)


# ----------------------------------------------------------------------------- validation


def test_dam_break_front_follows_martin_moyce():
    # a/dp = 10 (2000 particles), the WCSPH core (XSPH off, alpha 0.01, delta-SPH 0.1).
    # Measured: max |error| 15% for T in [1, 2.5], the simulated front ahead of the data
    # (the experiment's gate slows its early phase); 20% leaves room for round-off-level
    # changes but fails a front 35% behind, which the seed's XSPH eps = 0.5 gives.
    r = dam_break.run_one("core", 10, QUICK)
    assert r["stopped"] is None and r["removed"] == 0
    assert r["max_abs_error_window"] < 0.20, r["rel_error"]
    # The front moves: Z = 1 at rest, about 3 by T = 2.5.
    z = np.array(r["Z"])
    assert z[0] == pytest.approx(1.0, abs=1e-3) and z[-1] > 3.5


def test_a_rising_gate_holds_the_column_back_at_first():
    # The dam break released by a gate (a moving obstacle) rising at 2 m/s: the front
    # starts behind the instant release's (measured at a/dp = 10: -4% and +6% of the data at
    # T = 0.41 and 0.84, against +1% and +13%), and the water still escapes under it.
    gate = dam_break.run_one("gate2", 10, QUICK)
    instant = dam_break.run_one("verlet", 10, QUICK)
    assert gate["stopped"] is None and gate["removed"] == 0
    early = slice(0, 2)  # T = 0.41, 0.84
    assert (np.array(gate["rel_error"][early]) < np.array(instant["rel_error"][early])
            - 0.03).all(), (gate["rel_error"], instant["rel_error"])
    assert gate["Z"][-1] > 3.0  # released: the front crossed most of the tank


def test_still_water_pressure_is_hydrostatic_after_settling():
    # dp = 0.01, 1 s: gauge pressures on the centre line within 4% of rho0 g H of
    # rho0 g (H - z) (measured 2.2%), at rest (measured max speed 5e-4 sqrt(2 g H)).
    r = still_water.run_one("scene", 0.01, QUICK)
    assert r["stopped"] is None and r["removed"] == 0
    assert r["max_abs_error"] < 0.04, r["probe_rel_error"]
    assert r["rms_error"] < 0.02
    assert r["speed_max"] < 3e-3 * r["v_free_fall"]
    # It settled: the residual speed fell by more than 10x from the start-up transient.
    v_max = np.array(r["series"]["v_max"])
    assert v_max[-5:].max() < 0.1 * v_max.max()


def test_drop_never_gains_energy():
    # The paper's drop (c = 0.01, eps = 0.5), dp = 0.03, 1 s. Kinetic + potential never
    # exceeds E0 beyond float32 round-off (the scheme only dissipates; semi-implicit Euler
    # even loses g^2 dt^2 / 2 per step in free fall). The total including compression and
    # connection energy only falls, up to the approximation of the connection energy
    # (measured largest rise 0.0015 E0 between samples); about a third is dissipated.
    r = conservation.energy_run("c=0.01, eps=0.5 (paper)", QUICK)
    assert r["stopped"] is None and r["removed"] == 0
    assert r["max_KE_PE_minus_E0"] <= 1e-6
    assert r["max_total_rise"] < 0.01
    assert 0.5 < r["total_end"] < 0.9


@pytest.mark.xfail(strict=True, reason="the seed's step: forward-Euler acoustic coupling "
                   "(drho/dt from the old velocity) grows without strong XSPH damping; "
                   "density_update = 'symplectic' fixes it (next test), docs/PHYSICS.md")
def test_weakly_damped_drop_never_gains_energy():
    r = conservation.energy_run("c=0.01, eps=0.1", QUICK, t_end=0.6)
    assert r["max_total_minus_E0"] <= 1e-3


def test_weakly_damped_drop_with_symplectic_density_never_gains_energy():
    # The same drop with drho/dt from v* (simulation.density_update = "symplectic"): the
    # acoustic coupling is symplectic Euler, and the energy only falls (measured: at most
    # -3e-5 of E0 above its start, against +2.1 E0 with the seed's step).
    r = conservation.energy_run("c=0.01, eps=0.1, symplectic", QUICK, t_end=0.6)
    assert r["stopped"] is None
    assert r["max_total_minus_E0"] <= 1e-3
    assert r["total_end"] < 0.9  # the landing did dissipate


def test_momentum_conserved_in_free_collision():
    # Two gel spheres hit off-centre, no walls, no gravity (c = 0.01, eps = 0.5): linear
    # momentum stays at its initial value to float32 round-off (measured 2.5e-7 of
    # sum |m v| over 1000 steps; the tolerance is 4x that round-off).
    r = conservation.momentum_run("c=0.01, eps=0.5", QUICK)
    assert r["stopped"] is None and r["removed"] == 0
    assert r["max_dP"] < 1e-6
    ke = r["series"]["KE"]
    assert ke[-1] < 0.5 * ke[0]  # they really collided (XSPH damps the bounce)


def test_viscous_shear_decays_at_stokes_rate_and_converges():
    """The viscous shear layer (fluid.viscosity): its sin(2 pi z / L) mode starts at the
    square wave's 4 U / pi and decays at 0.86 nu k^2 with 20 particles across the channel
    (within 20% here), 0.75 nu k^2 with 10: the error shrinks with dp (to 0.56 of it)."""
    coarse = viscous_shear.run_one(0.01, QUICK)
    fine = viscous_shear.run_one(0.005, QUICK)
    assert fine["series"]["amplitude"][0] == pytest.approx(fine["amplitude_0_expected"],
                                                           rel=0.02)
    assert fine["rate_ratio"] == pytest.approx(1.0, abs=0.20)
    assert abs(fine["rate_ratio"] - 1.0) < 0.7 * abs(coarse["rate_ratio"] - 1.0)
    assert fine["stopped"] is None and fine["removed"] == 0


def test_viscous_term_tends_to_nu_laplacian_as_h_over_dp_grows():
    """The viscous term's SPH sum on a lattice in a shear flow (validate.viscous_shear):
    0.92 of nu laplacian(v) at h = 1.5 dp, whatever dp (80 and 40 per wavelength agree to
    0.3%), 0.97 at 2 dp, 0.98 at 3 dp: the factor 2 (d + 2) = 10 is the continuum's (8, the
    2D factor, would give 0.79 at 3 dp)."""
    ratio = viscous_shear.lattice_operator_ratio
    assert ratio(1.5, 80) == pytest.approx(0.924, abs=0.003)
    assert ratio(1.5, 40) == pytest.approx(ratio(1.5, 80), abs=0.003)
    assert ratio(1.5, 80) < ratio(2.0, 80) < ratio(3.0, 80) < 1.0
    assert ratio(3.0, 80) > 0.98


@pytest.mark.slow
def test_viscous_spread_front_near_huppert_at_first():
    """The viscous gravity current at dp = 0.01 (4,224 particles) to t = 1 s, as shipped
    (Adami's walls, delta-SPH): its front is within 3% of Huppert's r_N at 1 s (measured
    0.994) and 7% at 0.5 s (0.949), it keeps spreading, and the floor under it holds the
    liquid's weight (measured 0.96 of it). On the seed's dynamic walls the floor pushes up
    with several times that weight (measured 9.4: the walls keep the ball's compression)
    and the current runs ahead (1.075 at 1 s; 1.33 at 5 s in the full runs)."""
    to_1s = (0.25, 0.5, 0.75, 1.0)
    r = viscous_spread.run_one(0.01, QUICK, times=to_1s)
    ratio = dict(zip(np.round(r["series"]["t"], 2), r["front_ratio"]))
    assert ratio[1.0] == pytest.approx(1.0, abs=0.03)
    assert ratio[0.5] == pytest.approx(1.0, abs=0.07)
    assert np.all(np.diff(r["series"]["front"]) > 0)
    assert r["stopped"] is None and r["reynolds_end"] < 0.1
    assert r["wall_load_ratio_end"] == pytest.approx(1.0, abs=0.15)
    d = viscous_spread.run_one(0.01, QUICK, "dynamic", times=to_1s)
    assert d["wall_load_ratio_end"] > 3.0
    assert d["front_ratio"][-1] > ratio[1.0] + 0.04


def test_results_file_and_report(tmp_path):
    # The JSON of a case is valid and the report names the mode and backend it came from.
    from vesph.validate import CASES, report

    assert set(CASES) == {"dam_break", "still_water", "drops", "pyramid", "conservation",
                          "viscous_shear", "viscous_spread", "viscous_film"}
    settings = common.Settings(mode="quick", backend="cpu", threads=1, out=tmp_path / "v",
                               plots=False)
    result = conservation.momentum_run("c=0, eps=0.5", settings, t_end=0.02)
    common.write_json(tmp_path / "v" / "conservation.json", {
        **common.result_header("conservation", settings, 0.0, result["device"]),
        "momentum": [result], "energy": [], "momentum_setup": conservation.MOMENTUM["quick"],
        "energy_setup": conservation.ENERGY["quick"]})
    data = json.loads((tmp_path / "v" / "conservation.json").read_text())
    assert data["mode"] == "quick" and data["momentum"][0]["max_dP"] < 1e-6
    report.write(tmp_path / "v", tmp_path / "VALIDATION.md")
    text = (tmp_path / "VALIDATION.md").read_text()
    assert "| `conservation` | **quick** | cpu |" in text
    assert "Not run yet." in text  # the other cases


@pytest.mark.parametrize("argv, words", [
    (["--out", "{file}"], "output directory is not writable"),
    (["--doc", "{file}/V.md"], "output directory is not writable"),
    (["--cases", ","], "no case given"),
])
def test_bad_output_or_no_cases_are_refused_before_running(tmp_path, monkeypatch, capsys,
                                                            argv, words):
    # An --out that is a file failed only after the cases had run (minutes); an empty
    # --cases ran nothing and rewrote the report as if it had.
    from vesph.validate import __main__ as validate_main

    def never(*args):
        raise AssertionError("a case ran")

    monkeypatch.setattr(validate_main, "run_case", never)
    (tmp_path / "afile").write_text("")
    argv = [a.format(file=tmp_path / "afile") for a in argv]
    extra = [] if "--out" in argv else ["--out", str(tmp_path / "v")]
    assert validate_main.main(["--cases", "conservation", *extra, *argv]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1, err
    assert not (tmp_path / "VALIDATION.md").exists()


def test_replot_redraws_from_the_json(tmp_path):
    # Results made with --no-plots (a GPU machine without matplotlib) get their plots and
    # the report here, from the JSON alone.
    pytest.importorskip("matplotlib")
    from pathlib import Path

    from vesph.validate.__main__ import main

    src = Path(__file__).resolve().parents[1] / "docs" / "validation" / "dam_break.json"
    data = json.loads(src.read_text())
    data.pop("plots", None)
    out = tmp_path / "v"
    common.write_json(out / "dam_break.json", data)
    assert main(["--replot", "--out", str(out), "--cases", "dam_break",
                 "--doc", str(tmp_path / "V.md")]) == 0
    redrawn = json.loads((out / "dam_break.json").read_text())["plots"]
    assert redrawn == ["dam_break_front.png", "dam_break_error.png"]
    assert all((out / name).stat().st_size > 10_000 for name in redrawn)
    assert "dam_break_front.png" in (tmp_path / "V.md").read_text()


def test_report_compares_verlet_with_core_at_each_resolution():
    # The paragraph's numbers are the largest front gap of the pairs run at the same a/dp.
    from vesph.validate import report

    runs = [{"config": "core", "a_over_dp": 10, "Z": [1.0, 1.2, 1.5]},
            {"config": "verlet", "a_over_dp": 10, "Z": [1.0, 1.25, 1.49]},
            {"config": "core", "a_over_dp": 20, "Z": [1.0, 1.3, None]},
            {"config": "verlet", "a_over_dp": 20, "Z": [1.0, 1.28]},
            {"config": "scene", "a_over_dp": 10, "Z": [1.0, 2.0, 3.0]}]
    pairs = report._same_resolution(runs, "core", "verlet")
    assert [c["a_over_dp"] for c, _ in pairs] == [10, 20]
    assert report._front_gap(*pairs[0]) == pytest.approx(0.05)
    assert report._front_gap(*pairs[1]) == pytest.approx(0.02)  # the samples both reached
