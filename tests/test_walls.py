"""Adami's walls (simulation.boundary = "adami", stages.h: update_wall) against analytic
values: a wall's pressure under still water is the hydrostatic one, and a viscous film on
an incline has Nusselt's velocity profile, which the seed's dynamic walls (their pressure
by continuity, the viscosity seeing them at rest) let slip."""

from __future__ import annotations

import numpy as np
import pytest

import vesph
from vesph.validate import common, viscous_film

QUICK = common.Settings(mode="quick", backend="cpu", threads=2, out=None, plots=False)


def _floor_pressure(sim: vesph.Simulation, lo: float, hi: float) -> np.ndarray:
    """Pressures of the floor's top layer of wall particles with x and y in [lo, hi]."""
    xb = sim.boundary_positions()
    pressure = sim.boundary_pressures().astype(np.float64)
    dp = sim.initial.dp
    top = np.isclose(xb[:, 2], -dp / 2, atol=1e-5)
    inner = ((xb[:, 0] >= lo) & (xb[:, 0] <= hi) & (xb[:, 1] >= lo) & (xb[:, 1] <= hi))
    return pressure[top & inner]


def test_adami_walls_hold_still_water_hydrostatically():
    """Still water (0.2 m, dp = 0.01, started hydrostatic) on Adami's walls: after one step
    the floor's wall particles under the middle of the column hold rho0 g (H + dp/2) (their
    depth below the surface) within 0.5%, extrapolated from the fluid's pressure (a sign
    slip in the hydrostatic term would be 18% off); after 0.5 s they follow the fluid's
    pressure (which the column's acoustic settling leaves ~2% above hydrostatic here, on
    dynamic walls too) to within 1%, and the column stays at rest."""
    sc = common.scene("still_water", {"simulation.boundary": "adami"})
    sim = vesph.Simulation(sc, backend="cpu", threads=2)
    dp = sim.initial.dp
    rho_g = sc.fluid.rho0 * common.G
    sim.step(1)
    p = _floor_pressure(sim, 0.025, 0.075)
    assert len(p) == 36
    assert np.all(np.abs(p / (rho_g * (0.2 + dp / 2)) - 1.0) < 0.005)
    sim.advance_to(0.5)
    x, pf = sim.positions(), sim.pressures()
    bottom = ((np.abs(x[:, 0] - 0.05) < 0.025) & (np.abs(x[:, 1] - 0.05) < 0.025)
              & (x[:, 2] < dp))
    fluid_at_wall = pf[bottom].mean() + rho_g * (x[bottom, 2].mean() + dp / 2)
    p = _floor_pressure(sim, 0.025, 0.075)
    assert p.mean() == pytest.approx(fluid_at_wall, rel=0.01)
    assert p.mean() == pytest.approx(rho_g * (0.2 + dp / 2), rel=0.05)
    assert float(np.abs(sim.velocities()).max()) < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("boundary", ["adami", "dynamic"])
def test_viscous_film_on_an_incline_against_nusselt(boundary):
    """scenes/viscous_film.toml at dp = 0.005 (0.03 m deep: 6 particles) of nu = 0.05
    m^2/s on a 30 degree incline: after 0.1 s (over ten times its viscous time
    4 H^2 / (pi^2 nu)) the middle flows at Nusselt's u(z) = (g sin th / nu) (H z - z^2 / 2),
    mean g sin th H^2 / (3 nu). On Adami's walls the mean is within 8% of it (measured 1.05:
    the viscous term acts as ~0.95 nu, VALIDATION.md section 6) and the bottom layer within
    15% (measured 1.10), no-slip at the floor; on the dynamic walls the film slips
    (measured: mean 1.31, bottom layer 2.3 times Nusselt's)."""
    r = viscous_film.run_one(0.005, QUICK, boundary)
    assert r["stopped"] is None and r["layers"] == 6
    if boundary == "adami":
        assert r["mean_ratio"] == pytest.approx(1.0, abs=0.08)
        assert r["bottom_ratio"] == pytest.approx(1.0, abs=0.15)
    else:
        assert r["mean_ratio"] > 1.2
        assert r["bottom_ratio"] > 1.8


def test_an_obstacle_thinner_than_2h_warns_on_adami_walls():
    """The wave tank's paddle (0.04 m) is 4 dp thick at dp = 0.01, over 2h = 0.03 m: no
    warning; at dp = 0.02 it is 2 dp, under 2h = 0.06 m, which Adami's walls let water
    through (it leaked behind the paddle at 1.3 m/s in 0.3 s, CPU): a warning naming the
    obstacle, and none on the dynamic walls."""
    from vesph.errors import VesphWarning
    from vesph.simulation import thin_obstacle_warning

    def scene(dp, boundary):
        return common.scene("wave_tank", {"simulation.dp": dp, "simulation.boundary": boundary})

    assert thin_obstacle_warning(scene(0.01, "adami")) is None
    msg = thin_obstacle_warning(scene(0.02, "adami"))
    assert msg is not None and "domain.obstacles.0 is 0.04 m thick" in msg
    assert thin_obstacle_warning(scene(0.02, "dynamic")) is None
    with pytest.warns(VesphWarning, match="pass through"):
        vesph.Simulation(scene(0.02, "adami"), backend="cpu", threads=1)
