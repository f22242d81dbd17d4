"""Scene files: loading, defaults, overrides, and one-line errors for every kind of bad input."""

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest

from vesph.errors import SceneError, VesphError
from vesph.scene import (
    BoxShape,
    Scene,
    SphereShape,
    TetrahedronShape,
    builtin_scene_path,
    list_builtin_scenes,
    load_scene,
    parse_override,
    parse_override_value,
    scene_from_dict,
)

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SCENE_FILES = sorted(SCENES.glob("*.toml"))
EXPECTED_SCENES = {
    "sphere",
    "sphere_c0.001",
    "sphere_c0.0005",
    "sphere_stick",
    "cube",
    "pyramid",
    "dam_break",
    "still_water",
}

MINIMAL = """
[[fluid.shapes]]
type = "sphere"
center = [0.3, 0.3, 0.3]
radius = 0.2
"""


def write(tmp_path: Path, text: str, name: str = "x.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def scene_error(fn, *args, **kwargs) -> str:
    """Run fn, expect a SceneError, check it is one line, return the message."""
    with pytest.raises(SceneError) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message and message.strip() == message
    assert "Traceback" not in message and "pydantic" not in message
    return message


def test_shipped_scenes_present():
    assert {p.stem for p in SCENE_FILES} >= EXPECTED_SCENES


@pytest.mark.parametrize("path", SCENE_FILES, ids=lambda p: p.stem)
def test_every_scene_loads(path):
    scene = load_scene(path)
    assert isinstance(scene, Scene)
    assert scene.source == str(path)
    assert scene.name == path.stem
    assert path.read_text().startswith("#"), "each scene opens with a comment header"
    json.dumps(scene.to_dict())  # JSON-able


def test_paper_parameters():
    sphere = load_scene(SCENES / "sphere.toml")
    assert sphere.fluid.shapes[0] == SphereShape(center=(0.3, 0.3, 0.3), radius=0.2)
    assert (sphere.simulation.dp, sphere.fluid.correction, sphere.domain.stick) == (
        0.01,
        0.01,
        False,
    )
    assert load_scene(SCENES / "sphere_c0.001.toml").fluid.correction == 0.001
    assert load_scene(SCENES / "sphere_c0.0005.toml").fluid.correction == 0.0005
    assert load_scene(SCENES / "sphere_stick.toml").domain.stick is True
    cube = load_scene(SCENES / "cube.toml")
    assert cube.fluid.shapes[0] == BoxShape(min=(0.3, 0.3, 0.3), max=(0.6, 0.6, 0.6))
    pyramid = load_scene(SCENES / "pyramid.toml")
    shape = pyramid.fluid.shapes[0]
    assert isinstance(shape, TetrahedronShape)
    assert shape.vertices == ((1, 1, 2), (4, 1, 2), (1, 5, 2), (2, 2, 4))
    assert shape.velocity == (10.0, 0.0, 0.0) and pyramid.domain.stick
    assert pyramid.simulation.dp == 0.05 and pyramid.domain.max == (5, 6, 5)
    for name in ("dam_break", "still_water"):
        assert load_scene(SCENES / f"{name}.toml").fluid.correction == 0.0
    assert load_scene(SCENES / "still_water.toml").fluid.hydrostatic_init is True


def test_defaults(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL, "mini.toml"))
    assert scene.name == "mini"
    sim, fluid, dom, out = scene.simulation, scene.fluid, scene.domain, scene.output
    assert (sim.dp, sim.h_factor, sim.end_time, sim.output_interval) == (0.01, 1.5, 2.0, 0.02)
    assert (sim.dt, sim.cfl, sim.gravity) == (0.0, 0.2, (0.0, 0.0, -9.81))
    assert (fluid.rho0, fluid.c0, fluid.coef_sound, fluid.xsph_eps) == (1000.0, 0.0, 10.0, 0.5)
    assert (fluid.correction, fluid.connection_radius, fluid.artificial_viscosity) == (0.01, 0, 0)
    assert (fluid.correction_dt_ref, fluid.density_diffusion, fluid.hydrostatic_init) == (
        0,
        0,
        False,
    )
    shape = fluid.shapes[0]
    assert shape.velocity == (0.0, 0.0, 0.0) and shape.correction is None and shape.xsph_eps is None
    assert dom.min == (0, 0, 0) and dom.max == (0.6, 0.6, 0.6) and dom.stick is False
    assert dom.walls == ["z-", "x-", "x+", "y-", "y+"]
    assert (out.format, out.boundary) == ("vtp", True)


def test_to_dict_round_trip():
    scene = load_scene(SCENES / "pyramid.toml")
    again = scene_from_dict(json.loads(json.dumps(scene.to_dict())), source=scene.source)
    assert again == scene


def test_description_of_every_key():
    schema = json.dumps(Scene.model_json_schema())
    for key in ("correction_dt_ref", "density_diffusion", "xsph_eps", "boundary"):
        assert key in schema
    for model in (
        Scene.model_fields["fluid"].annotation,
        Scene.model_fields["simulation"].annotation,
    ):
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name} has no description"


# ----------------------------------------------------------------------------- bad input

BAD_FILES = [
    ("typo = 1\n" + MINIMAL, "unknown key 'typo'"),
    ("[simulation]\ndpp = 0.01\n" + MINIMAL, "unknown key 'simulation.dpp'"),
    (MINIMAL + "colour = 'red'\n", "unknown key 'fluid.shapes.0.colour'"),
    (MINIMAL + "min = [0, 0, 0]\n", "unknown key 'fluid.shapes.0.min'"),
    # A misspelt key is named first, not the key it misses ("center: missing required key").
    (MINIMAL.replace("center", "centre"), "unknown key 'fluid.shapes.0.centre'"),
    (MINIMAL.replace("[[fluid.shapes]]", "[[shapes]]"), "unknown key 'shapes'"),
    ("[simulation]\ndp = 'fine'\n" + MINIMAL, "simulation.dp: expected a number"),
    ("[simulation]\ndp = 0.0\n" + MINIMAL, "simulation.dp: expected a number > 0, got 0"),
    ("[simulation]\ndp = -1\n" + MINIMAL, "simulation.dp: expected a number > 0, got -1"),
    ("[simulation]\nh_factor = 5\n" + MINIMAL, "simulation.h_factor: expected a number in (0.5, 4]"),
    ("[simulation]\ncfl = 0\n" + MINIMAL, "simulation.cfl"),
    ("[simulation]\ngravity = [0, -9.81]\n" + MINIMAL, "simulation.gravity: expected a list of 3"),
    ("[fluid]\ncorrection = -0.5\n" + MINIMAL, "fluid.correction: expected a number in [0, 1]"),
    ("[fluid]\nxsph_eps = 2\n" + MINIMAL, "fluid.xsph_eps: expected a number in [0, 1], got 2"),
    ("[fluid]\nhydrostatic_init = 1\n" + MINIMAL, "fluid.hydrostatic_init: expected true or false"),
    ("[fluid]\nrho0 = 0\n" + MINIMAL, "fluid.rho0"),
    (MINIMAL.replace("0.2", "0.4"), "fluid.shapes.0: expected the sphere inside the domain"),
    (MINIMAL.replace("0.2", "-1"), "fluid.shapes.0.radius: expected a number > 0"),
    (MINIMAL.replace('"sphere"', '"cone"'), "fluid.shapes.0.type: expected one of"),
    (MINIMAL.replace('type = "sphere"', ""), "fluid.shapes.0: missing key 'type'"),
    (MINIMAL.replace("radius = 0.2", ""), "fluid.shapes.0.radius: missing required key"),
    ("[domain]\nwalls = ['floor']\n" + MINIMAL, "domain.walls.0: expected one of"),
    ("[domain]\nwalls = ['z-', 'z-']\n" + MINIMAL, "domain.walls: expected each face at most once"),
    ("[domain]\nmax = [0.6, 0, 0.6]\n" + MINIMAL, "domain.max: expected max > min"),
    ("[output]\nformat = 'obj'\n" + MINIMAL, "output.format: expected one of 'vtp' or 'ply'"),
    ("name = 'x'\n", "fluid.shapes: missing required key"),
    ("[fluid]\nshapes = []\n", "fluid.shapes: expected at least 1"),
    (
        "[[fluid.shapes]]\ntype = 'box'\nmin = [0.1, 0.1, 0.1]\nmax = [0.2, 0.1, 0.2]\n",
        "fluid.shapes.0.max: expected max > min",
    ),
    (
        "[[fluid.shapes]]\ntype = 'tetrahedron'\nvertices = [[0,0,0], [1,0,0], [0,1,0]]\n",
        "fluid.shapes.0.vertices: expected a list of 4 points",
    ),
    (
        (
            "[[fluid.shapes]]\ntype = 'tetrahedron'\n"
            "vertices = [[0.1,0.1,0.1], [0.5,0.1,0.1], [0.1,0.5,0.1], [0.5,0.5,0.1]]\n"
        ),
        "fluid.shapes.0.vertices: expected 4 points spanning a volume",
    ),
]


@pytest.mark.parametrize("text, fragment", BAD_FILES, ids=[f[1][:40] for f in BAD_FILES])
def test_bad_file(tmp_path, text, fragment):
    path = write(tmp_path, text)
    message = scene_error(load_scene, path)
    assert message.startswith(f"{path}: ")
    assert fragment in message


def test_several_errors_are_counted(tmp_path):
    path = write(tmp_path, "[simulation]\ndp = -1\ncfl = 7\n" + MINIMAL)
    assert "(and 1 more)" in scene_error(load_scene, path)


def test_missing_file():
    assert scene_error(load_scene, "missing.toml") == "missing.toml: file not found"


def test_invalid_toml(tmp_path):
    path = write(tmp_path, "[simulation\ndp = 0.01\n")
    message = scene_error(load_scene, path)
    assert message.startswith(f"{path}: invalid TOML: ") and "line 1" in message


def test_errors_are_vesph_errors():
    assert issubclass(SceneError, VesphError)
    assert str(SceneError("a\nb")) == "a b"


# ----------------------------------------------------------------------------- overrides


def test_overrides_python_values():
    scene = load_scene(
        SCENES / "sphere.toml",
        overrides={
            "fluid.correction": 0.001,
            "simulation.dp": 0.02,
            "domain.stick": True,
            "fluid.shapes.0.velocity": [1, 0, 0],
            "fluid.shapes.0.correction": 0.5,
        },
    )
    assert scene.fluid.correction == 0.001 and scene.simulation.dp == 0.02
    assert scene.domain.stick is True
    assert scene.fluid.shapes[0].velocity == (1.0, 0.0, 0.0)
    assert scene.fluid.shapes[0].correction == 0.5


def test_overrides_strings_and_absent_tables(tmp_path):
    path = write(tmp_path, MINIMAL)  # no [simulation], [domain] or [output] table
    sets = ["fluid.correction=0.001", "domain.stick=true", "fluid.shapes.0.velocity=[1,0,0]"]
    sets += ["output.format=ply", "simulation.end_time = 0.5", "name=drop"]
    overrides = dict(parse_override(text) for text in sets)
    scene = load_scene(path, overrides=overrides)
    assert scene.fluid.correction == 0.001 and scene.domain.stick is True
    assert scene.fluid.shapes[0].velocity == (1.0, 0.0, 0.0)
    assert scene.output.format == "ply" and scene.simulation.end_time == 0.5
    assert scene.name == "drop"
    # A dict of strings goes through parse_override_value too.
    assert load_scene(path, {"simulation.dp": "0.02"}).simulation.dp == 0.02


def test_a_table_override_sets_its_keys_and_keeps_the_others():
    base = load_scene(SCENES / "cube.toml")
    scene = load_scene(SCENES / "cube.toml", overrides=dict([
        parse_override("domain={stick=true}"),
        parse_override("simulation={dp=0.02}")]))
    assert scene.domain.stick is True and scene.simulation.dp == 0.02
    # The other keys stay the scene's (a replaced table took the defaults: max 0.6).
    assert scene.domain.max == base.domain.max == (0.9, 0.9, 0.9)
    # Keys inside the table are checked like dotted ones.
    message = scene_error(load_scene, SCENES / "sphere.toml",
                          overrides={"domain": {"stik": True}})
    assert "unknown key 'domain.stik'" in message
    # A shape given as a table replaces the shape (its type may change).
    box = {"type": "box", "min": [0.4, 0.4, 0.1], "max": [0.6, 0.6, 0.3]}
    scene = load_scene(SCENES / "sphere.toml", overrides={"fluid.shapes.0": box})
    assert scene.fluid.shapes[0].type == "box" and not hasattr(scene.fluid.shapes[0], "radius")


@pytest.mark.parametrize("key, value", [("fluid.c0", 1e300), ("simulation.dp", 1e39),
                                        ("simulation.gravity", [0.0, 0.0, -1e300])])
def test_numbers_beyond_float32_are_refused_at_their_key(key, value):
    # float32(1e300) is inf: c0 = 1e300 gave dt = 0 and a run that never advanced.
    message = scene_error(load_scene, SCENES / "sphere.toml", overrides={key: value})
    assert f"{key}: expected " in message and "3.4e38" in message


def test_parse_override():
    assert parse_override("fluid.correction=0.001") == ("fluid.correction", 0.001)
    assert parse_override("domain.stick=true") == ("domain.stick", True)
    assert parse_override("fluid.shapes.0.velocity=[1,0,0]") == (
        "fluid.shapes.0.velocity",
        [1, 0, 0],
    )
    assert parse_override("output.format=ply") == ("output.format", "ply")
    assert parse_override("name=a=b") == ("name", "a=b")
    assert parse_override_value('"123"') == "123"
    assert parse_override_value("1\nw = 2") == "1\nw = 2"
    assert "expected KEY=VALUE" in scene_error(parse_override, "fluid.correction")


@pytest.mark.parametrize(
    "key, fragment",
    [
        ("fluid.corection", "unknown key 'fluid.corection'"),
        ("simulation.dp.x", "unknown key 'simulation.dp.x'"),
        ("fluid.shapes.0.min", "unknown key 'fluid.shapes.0.min'"),
        ("fluid.shapes.1.radius", "no shape 1 in fluid.shapes (the scene has 1)"),
        ("fluid.shapes.first", "expected a shape index"),
        ("colour", "unknown key 'colour'"),
    ],
)
def test_bad_override_key(key, fragment):
    path = SCENES / "sphere.toml"
    message = scene_error(load_scene, path, overrides={key: 1.0})
    assert message.startswith(f"{path}: ") and fragment in message


def test_bad_override_value_names_key():
    path = SCENES / "sphere.toml"
    message = scene_error(load_scene, path, overrides={"fluid.correction": -0.5})
    assert message == f"{path}: fluid.correction: expected a number in [0, 1], got -0.5"


def test_overrides_do_not_touch_input():
    data = load_scene(SCENES / "sphere.toml").to_dict()
    before = copy.deepcopy(data)
    scene_from_dict(data, overrides={"simulation.dp": 0.02, "output.format": "ply"})
    assert data == before


def test_with_overrides():
    scene = load_scene(SCENES / "cube.toml")
    finer = scene.with_overrides({"simulation.dp": 0.005})
    assert finer.simulation.dp == 0.005 and scene.simulation.dp == 0.01
    assert finer.source == scene.source


# ----------------------------------------------------------------------------- built-ins


def test_builtin_scenes():
    names = list_builtin_scenes()
    assert set(names) >= EXPECTED_SCENES
    path = builtin_scene_path()
    assert path.name == "sphere.toml" and path.is_file()
    assert builtin_scene_path("cube.toml").name == "cube.toml"
    assert "unknown built-in scene 'nope'" in scene_error(builtin_scene_path, "nope")


def test_scene_keys_doc_is_the_schema():
    """docs/SCENE_KEYS.md is generated from the validator (scripts/scene_keys.py): a key,
    default, range or text changed in scene.py without regenerating it fails here."""
    import importlib.util

    root = SCENES.parent
    spec = importlib.util.spec_from_file_location("scene_keys", root / "scripts" / "scene_keys.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (root / "docs" / "SCENE_KEYS.md").read_text() == module.render(), (
        "docs/SCENE_KEYS.md is stale: run python scripts/scene_keys.py")


@pytest.mark.parametrize("key, value, words", [
    ("simulation.h_factor", 0.5, "in (0.5, 4]"),
    ("simulation.verlet_steps", 0, "integer in [1, 2147483647]"),
    ("simulation.verlet_steps", 2**31, "integer in [1, 2147483647]"),  # the core's int: a
    # TypeError traceback from the Solver
    ("simulation.verlet_steps", 2.0, "an integer"),
    ("output.checkpoint_every", -1, "integer >= 0"),
    # Below 1 every connection broke in the first step, silently: a Newtonian fluid.
    ("fluid.break_stretch", 0.5, "expected 0 (never) or a number >= 1"),
    ("fluid.shapes.0.break_stretch", 0.99, "expected 0 (never) or a number >= 1"),
    ("output.checkpoint_every", True, "an integer"),
])
def test_bad_numbers_are_refused_naming_the_range(key, value, words):
    with pytest.raises(SceneError, match=re.escape(words)) as exc:
        load_scene(SCENES / "sphere.toml", overrides={key: value})
    assert key in str(exc.value) and "\n" not in str(exc.value)


def test_shape_at_the_speed_of_sound_is_refused():
    # It passed, and the run stopped at t = 0 as a "numerical blow-up" (try a smaller cfl).
    message = scene_error(load_scene, SCENES / "sphere.toml", overrides={
        "fluid.c0": 1.0, "fluid.shapes.0.velocity": [3, 4, 0]})
    assert "fluid.shapes.0.velocity: expected a speed below fluid.c0 = 1 m/s" in message
    assert "got [3, 4, 0]: 5 m/s" in message
    load_scene(SCENES / "sphere.toml", overrides={"fluid.c0": 6.0,
                                                  "fluid.shapes.0.velocity": [3, 4, 0]})
    load_scene(SCENES / "sphere.toml", overrides={"fluid.shapes.0.velocity": [30, 40, 0]})


@pytest.mark.parametrize("gravity", [[9.81, 0, 0], [0, 0, 9.81], [0.5, 0, -9.81]])
def test_hydrostatic_init_needs_gravity_down_z(gravity):
    # The profile is along z with |g|: gravity along x or up z got it silently wrong.
    message = scene_error(load_scene, SCENES / "still_water.toml",
                          overrides={"simulation.gravity": gravity})
    assert "fluid.hydrostatic_init: expected simulation.gravity along -z" in message, message
    for fine in ([0, 0, -9.81], [0, 0, 0], [0, 0, -1]):
        load_scene(SCENES / "still_water.toml", overrides={"simulation.gravity": fine,
                                                           "fluid.c0": 10.0})
    load_scene(SCENES / "sphere.toml", overrides={"simulation.gravity": [9.81, 0, 0]})


def test_connection_radius_beyond_the_kernel_support_is_refused_on_loading():
    # sphere.toml: dp = 0.01, h_factor = 1.5: 2h = 0.03 m
    message = scene_error(load_scene, SCENES / "sphere.toml",
                          overrides={"fluid.connection_radius": 0.05})
    assert message.endswith("sphere.toml: fluid.connection_radius: expected a number <= 2h = "
                            "0.03 m (the kernel support, h = simulation.h_factor * "
                            "simulation.dp), got 0.05"), message
    for radius in (0.03, 0.02, 0.01, 0.0):
        load_scene(SCENES / "sphere.toml", overrides={"fluid.connection_radius": radius})
    # Below dp no particle is connected: the gel was silently Newtonian (and at 1e-9 m the
    # solver refused a grid of 5e26 cells, naming domain.min, domain.max, simulation.dp).
    for radius in (0.009, 1e-9):
        message = scene_error(load_scene, SCENES / "sphere.toml",
                              overrides={"fluid.connection_radius": radius})
        assert "fluid.connection_radius: expected 0 (= h) or a number >= simulation.dp = " \
            "0.01 m" in message, message
    load_scene(SCENES / "sphere.toml", overrides={"fluid.connection_radius": 0.05,
                                                  "simulation.dp": 0.02})
    # The loader and the solver agree at the limit (the solver compares float32 values).
    from vesph.simulation import Simulation

    support = 2 * 1.5 * 0.04
    for radius in (support, support * (1 + 1e-9), support * (1 + 3e-7), support * (1 + 9e-7)):
        overrides = {"simulation.dp": 0.04, "fluid.connection_radius": radius}
        if np.float32(radius) > np.float32(support):
            scene_error(load_scene, SCENES / "sphere.toml", overrides=overrides)
        else:
            Simulation(load_scene(SCENES / "sphere.toml", overrides=overrides), backend="cpu")


@pytest.mark.parametrize("key, value, hint", [
    ("fluid.shapes.0.centre", [0.3, 0.3, 0.3], "(did you mean fluid.shapes.0.center?)"),
    ("fluid.corection", 0.01, "(did you mean fluid.correction?)"),
    ("fluid.walls", [], "(did you mean domain.walls?)"),
    ("simulation.stick", True, "(did you mean domain.stick?)"),
    ("fluid.shapes.0.zzz", 1, None),  # nothing close: no hint
])
@pytest.mark.parametrize("through", ["table", "override"])
def test_unknown_key_suggests_the_key_meant(key, value, hint, through):
    """In a scene's tables and in an override (vesph run --set): --set had no hint."""
    from vesph.scene import scene_from_dict

    data = {"fluid": {"shapes": [{"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.1}]}}
    if through == "override":
        overrides = {key: value}
    else:
        overrides = None
        *path, name = key.split(".")
        node = data
        for part in path:
            node = node[int(part)] if part.isdigit() else node.setdefault(part, {})
        node[name] = value
    with pytest.raises(SceneError) as info:
        scene_from_dict(data, overrides=overrides)
    message = str(info.value)
    shown = f"'{key}'" + (" (override)" if through == "override" else "")
    assert f"unknown key {shown}" in message
    if hint is None:
        assert "did you mean" not in message, message
    else:
        assert message.endswith(f"{shown} {hint}"), message


def test_override_of_a_misspelt_table_suggests_the_key_meant():
    from vesph.scene import scene_from_dict

    data = {"fluid": {"shapes": [{"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.1}]}}
    message = scene_error(scene_from_dict, data, overrides={"simulaton.dp": 0.01})
    assert message.endswith("unknown key 'simulaton.dp' (override) (did you mean simulation.dp?)")
