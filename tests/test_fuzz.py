"""Property-based fuzzing of scene input: whatever the dictionary or the TOML text, loading
a scene either works or raises SceneError with one line; the CLI never prints a traceback."""

from __future__ import annotations

import subprocess
import sys

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vesph.errors import SceneError
from vesph.scene import load_scene, scene_from_dict

KEYS = {
    "simulation": ["dp", "h_factor", "end_time", "output_interval", "dt", "cfl", "gravity",
                   "bogus"],
    "fluid": ["rho0", "c0", "coef_sound", "xsph_eps", "correction", "connection_radius",
              "artificial_viscosity", "hydrostatic_init", "shapes", "nonsense"],
    "domain": ["min", "max", "walls", "stick"],
    "output": ["format", "boundary", "checkpoint_every"],
}

values = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 10) | st.floats(allow_nan=True)
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=3),
    max_leaves=8)

shape = st.fixed_dictionaries({"type": st.sampled_from(["sphere", "box", "tetrahedron", "x"])},
                              optional={"center": values, "radius": values, "min": values,
                                        "max": values, "vertices": values,
                                        "velocity": values})

scene_dicts = st.fixed_dictionaries(
    {},
    optional={
        section: st.dictionaries(st.sampled_from(keys), values | st.lists(shape, max_size=2),
                                 max_size=4)
        for section, keys in KEYS.items()
    } | {"name": values, "extra": values})


def _one_line(exc: SceneError) -> None:
    text = str(exc)
    assert text and "\n" not in text


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene_dicts)
def test_any_scene_dict_loads_or_fails_in_one_line(data):
    try:
        scene_from_dict(data, source="fuzz.toml")
    except SceneError as exc:
        _one_line(exc)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_any_toml_text_loads_or_fails_in_one_line(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "scene.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_scene(path)
    except SceneError as exc:
        _one_line(exc)


@settings(max_examples=15, deadline=None)
@given(st.binary(max_size=120))
def test_cli_never_prints_a_traceback(tmp_path_factory, blob):
    path = tmp_path_factory.mktemp("fuzzcli") / "scene.toml"
    path.write_bytes(blob)
    r = subprocess.run([sys.executable, "-m", "vesph.cli", "run", str(path), "--quiet",
                        "--end-time", "0.001", "--out", str(path.parent / "o")],
                       capture_output=True, text=True, timeout=300)
    assert "Traceback" not in r.stderr
    if r.returncode != 0:
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
