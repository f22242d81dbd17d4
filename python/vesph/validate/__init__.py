"""Validation of vesph against reference data, with plots (`python -m vesph.validate`).

Cases, one module each, each writing ``<case>.json`` (and PNG plots) into the results
folder; ``docs/VALIDATION.md`` is generated from those files (:mod:`.report`):

- ``dam_break``: surge front against Martin & Moyce (1952) at several resolutions;
- ``still_water``: hydrostatic pressure profile and residual speeds after settling;
- ``drops``: the paper's sphere (c = 0.01, 0.001, 0.0005, stick on/off) and cube;
- ``pyramid``: the tip of the pyramid thrown against a wall with stick on;
- ``conservation``: momentum in a free collision, the energy budget of a drop;
- ``viscous_shear``: the physical viscosity's decay of a shear layer against Stokes;
- ``viscous_spread``: a viscous gravity current's front against Huppert (1982);
- ``viscous_film``: a viscous film on an incline against Nusselt's profile.

``--quick`` runs coarse resolutions in minutes on two CPU cores (these also back the tests
in ``tests/test_validation.py``); ``--full`` runs the paper's resolutions, meant for the CUDA
backend. matplotlib (the ``plot`` extra) is needed for the plots only.
"""

from __future__ import annotations

from . import (common, conservation, dam_break, drops, pyramid, still_water, viscous_film,
               viscous_shear, viscous_spread)

CASES = {m.NAME: m for m in (dam_break, still_water, drops, pyramid, conservation,
                             viscous_shear, viscous_spread, viscous_film)}

__all__ = ["CASES", "common", "run_case"]


def run_case(name: str, settings: common.Settings) -> dict:
    """Run one case, write ``<out>/<name>.json`` when settings.out is set; return the result."""
    result = CASES[name].run(settings)
    if settings.out is not None:
        common.write_json(settings.out / f"{name}.json", result)
    return result
