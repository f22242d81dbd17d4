"""The docs' examples work as written: every `vesph` command line in a code block of
README.md and docs/*.md parses, names a scene that exists and only scene keys that exist;
the Python examples run."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def code_blocks(path: Path, languages: tuple[str, ...]) -> list[tuple[int, str]]:
    """(first line number, text) of each fenced block in one of `languages` ("" = none)."""
    blocks, lang, start, lines = [], None, 0, []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        fence = re.match(r"^```(\w*)\s*$", line)
        if fence and lang is None:
            lang, start, lines = fence.group(1), number + 1, []
        elif fence:
            if lang in languages:
                blocks.append((start, "\n".join(lines)))
            lang = None
        elif lang is not None:
            lines.append(line)
    return blocks


def command_lines() -> list[tuple[str, list[str]]]:
    """Each `vesph ...` command of the docs' shell blocks (continuation lines joined; a
    leading .venv/bin/ or `mpirun -n K` taken off), with where it stands."""
    out = []
    for path in DOCS:
        for start, text in code_blocks(path, ("", "bash", "sh", "console", "shell")):
            for offset, line in enumerate(text.replace("\\\n", " ").splitlines()):
                if not re.match(r"\s*(\.venv/bin/vesph|vesph|mpirun|mpiexec)\s", line):
                    continue  # the blocks also hold trees, formulas, other commands
                words = shlex.split(line, comments=True)
                if words[:1] in (["mpirun"], ["mpiexec"]) and words[1:2] == ["-n"]:
                    words = words[3:]
                if words and words[0] in ("vesph", ".venv/bin/vesph"):
                    out.append((f"{path.name}:{start + offset}", words[1:]))
    return out


COMMANDS = command_lines()


def test_the_docs_have_commands():
    assert len(COMMANDS) >= 12  # README's, RENDERING's, DISTRIBUTED's (a broken parser finds none)


@pytest.mark.parametrize("where,args", COMMANDS, ids=[w for w, _ in COMMANDS])
def test_documented_command_parses(where, args):
    from vesph.cli import build_parser, scene_argument
    from vesph.scene import load_scene, split_override

    try:
        ns = build_parser().parse_args(args)
    except SystemExit as exc:  # the CLI's parser exits 2 with its one line
        pytest.fail(f"{where}: `vesph {shlex.join(args)}` does not parse ({exc})")
    if ns.command == "run" and not ns.resume:
        scene = ns.scene
        if scene and not Path(scene).is_absolute() and (ROOT / scene).exists():
            scene = str(ROOT / scene)  # the docs' commands run in the repository
        overrides = dict(split_override(kv) for kv in ns.set)  # as vesph run reads them
        load_scene(scene_argument(scene), overrides=overrides)  # keys and values exist


def _python_block(path: Path, index: int) -> str:
    return code_blocks(path, ("python",))[index][1]


def _replace(code: str, old: str, new: str) -> str:
    assert old in code, f"the example changed: {old!r} is gone (update this test)"
    return code.replace(old, new)


def test_readme_python_example_runs(monkeypatch, capsys):
    code = _python_block(ROOT / "README.md", 0)
    # As written, but a few steps of the sphere drop instead of 0.5 s (minutes on 2 cores).
    code = _replace(code, "sim.advance_to(0.5)", "sim.advance_to(0.002)")
    monkeypatch.chdir(ROOT)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    sim = scope["sim"]
    assert 0.002 <= sim.time < 0.01 and scope["x"].shape == (sim.fluid_count, 3)
    assert scope["x"].dtype == np.float32 and capsys.readouterr().out.startswith(f"{sim.time}")


def test_rendering_python_example_runs(tmp_path, monkeypatch):
    pytest.importorskip("moderngl", reason="moderngl not installed (pip install vesph[render])")
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg not installed (video output)")
    from vesph.errors import VesphError
    from vesph.render.context import create_context
    from vesph.run import run_scene
    from vesph.scene import builtin_scene_path, load_scene

    scene = load_scene(builtin_scene_path("sphere"), overrides={
        "simulation.dp": 0.05, "simulation.end_time": 0.02, "simulation.output_interval": 0.01})
    try:
        create_context().release()
    except VesphError as e:
        pytest.skip(f"no headless OpenGL context: {e}")
    run_scene(scene, tmp_path / "runs/sphere", backend="cpu", progress=False, threads=1)
    code = _python_block(ROOT / "docs/RENDERING.md", 0)
    code = _replace(code, "width=1920, height=1080", "width=64, height=48")  # llvmpipe's time
    monkeypatch.chdir(tmp_path)
    rng = np.random.default_rng(0)
    scope = {"positions": (rng.random((300, 3)) * 0.1).astype(np.float32)}
    exec(compile(code, "RENDERING.md", "exec"), scope)
    assert scope["image"].dtype == np.uint8 and scope["image"].ndim == 3
    assert len(list((tmp_path / "runs/sphere/render").glob("frame_*.png"))) == 3


def test_every_environment_variable_read_is_documented():
    """A VESPH_* variable the C++ or Python code reads (getenv, env_switch_on,
    neighbor_list_cap_setting, os.environ) is named in README.md or docs/*.md."""
    read = set()
    sources = [*(ROOT / "cpp").rglob("*.[ch]*"), *(ROOT / "python").rglob("*.py")]
    pattern = re.compile(r"(?:getenv|env_switch_on|neighbor_list_cap_setting\([^\"]*|"
                         r"environ(?:\.get)?\(?\[?)\s*\(?\s*\"(VESPH_[A-Z0-9_]+)\"")
    for path in sources:
        read.update(pattern.findall(path.read_text(errors="replace")))
    assert {"VESPH_CPU_LANES", "VESPH_GRID_REACH", "VESPH_MPI"} <= read, read  # it finds them
    docs = "\n".join(p.read_text() for p in DOCS)
    assert not {v for v in read if v not in docs}, "undocumented: add them to ARCHITECTURE.md"


def _documented_keys() -> dict[str, dict[str, str]]:
    """docs/SCENE_KEYS.md's tables: {section heading: {key: its default column}}."""
    tables: dict[str, dict[str, str]] = {}
    section = None
    for line in (ROOT / "docs/SCENE_KEYS.md").read_text().splitlines():
        if line.startswith("## "):
            section = tables.setdefault(line[3:].strip(), {})
        elif (row := re.match(r"\| `(\w+)` \| ([^|]*) \|", line)) and section is not None:
            section[row.group(1)] = row.group(2).strip()
    return tables


def test_scene_keys_doc_has_every_key_with_its_default():
    """Every key of the scene model is in docs/SCENE_KEYS.md with the model's default, and
    the page names no other. Read from the models' fields, not from the JSON schema that
    scripts/scene_keys.py renders: a table or key the script leaves out fails here."""
    tomllib = pytest.importorskip("tomllib")
    from pydantic import BaseModel

    from vesph.scene import _OBSTACLE_MODELS, _SHAPE_MODELS, Floating, Keyframe, Motion, Scene

    def submodel(field) -> bool:  # a table (also an optional one: Motion | None)
        import typing

        return any(isinstance(a, type) and issubclass(a, BaseModel)
                   for a in (field.annotation, *typing.get_args(field.annotation)))

    # The heading of every table a scene can hold, in the page's order, and its model.
    sections = {"Top level": Scene}
    for name, field in Scene.model_fields.items():
        if submodel(field):
            sections[f"`[{name}]`"] = field.annotation
        for listed, models in (("fluid.shapes", _SHAPE_MODELS),
                               ("domain.obstacles", _OBSTACLE_MODELS)):
            if listed.startswith(f"{name}."):
                for shape, model in models.items():
                    sections[f"`[{listed}[] ({shape})]`"] = model
                if listed == "domain.obstacles":  # a table of every obstacle's
                    sections["`[domain.obstacles[].motion]`"] = Motion
                    sections["`[domain.obstacles[].motion.keyframes[]]`"] = Keyframe
                    sections["`[domain.obstacles[].floating]`"] = Floating
    documented = _documented_keys()
    assert list(documented) == list(sections)

    for heading, model in sections.items():
        fields = {k: f for k, f in model.model_fields.items()
                  if k != "shapes" and not submodel(f)}  # the tables have their own headings
        assert documented[heading].keys() == fields.keys(), heading
        for key, field in fields.items():
            text = documented[heading][key]
            # A shape's type is its tag: the union needs it whatever the model's default.
            tagged = [*_SHAPE_MODELS.values(), *_OBSTACLE_MODELS.values()]
            if field.is_required() or (model in tagged and key == "type"):
                assert text == "required", f"{heading} {key}: {text}, expected required"
                continue
            want = field.default
            want = list(want) if isinstance(want, tuple) else want
            got = None if text == "unset" else tomllib.loads(f"v = {text.strip('`')}")["v"]
            assert got == want, f"{heading} {key}: documented {text}, the model has {want!r}"


# Options whose help is another audit's to mend (python/vesph/mesh.py): take each out of
# here as it says its default.
_HELP_WITHOUT_DEFAULT = {("mesh", "--format")}


def _option_parsers():
    """(command, parser) of `vesph` and each sub-command, `vesph validate`'s own included."""
    from vesph.cli import build_parser
    from vesph.validate.__main__ import build_parser as validate_parser

    top = build_parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    return [("vesph", top), *((name, p) for name, p in sub.choices.items() if name != "validate"),
            ("validate", validate_parser())]


def test_every_option_with_a_default_names_it_in_its_help():
    """`vesph CMD --help` says what an option left out does: a help text naming its default
    (`--steps` of vesph bench, 100, had 'timed steps per size'; `--warmup` no help at all)."""
    missing = []
    for command, parser in _option_parsers():
        for action in parser._actions:
            if not action.option_strings or action.nargs == 0:  # positionals, flags, --help
                continue
            if action.default in (None, []):  # not given: off, or the help says what then
                continue
            name = action.option_strings[-1]
            if ("default" not in (action.help or "")
                    and (command, name) not in _HELP_WITHOUT_DEFAULT):
                missing.append(f"vesph {command} {name} (default {action.default!r})")
    assert not missing, f"help without the default: {missing}"


def test_rendering_lists_every_render_option():
    """docs/RENDERING.md's "Options:" paragraph names each option of `vesph render` and no
    other."""
    parser = dict(_option_parsers())["render"]
    options = {o for a in parser._actions for o in a.option_strings if o.startswith("--")}
    options -= {"--help"}
    text = (ROOT / "docs/RENDERING.md").read_text()
    paragraph = text[text.index("Options: "):].split("\n\n")[0]
    listed = set(re.findall(r"`(--[a-z][a-z-]*)", paragraph))
    assert listed == options, (f"not in RENDERING.md: {sorted(options - listed)}; not an "
                               f"option: {sorted(listed - options)}")


TOML_BLOCKS = [(f"{path.name}:{start}", text) for path in DOCS
               for start, text in code_blocks(path, ("toml",))]


@pytest.mark.parametrize("where,text", TOML_BLOCKS, ids=[w for w, _ in TOML_BLOCKS])
def test_documented_toml_is_a_scene_or_part_of_one(where, text):
    """Each TOML block of the docs is valid TOML, and what it shows validates as a scene: a
    whole scene as it is, a lone [[fluid.shapes]] or [[domain.obstacles]] table, or [fluid]
    keys without shapes, inside the shipped sphere scene (a mesh's file taken from scenes/, where the docs' example is)."""
    tomllib = pytest.importorskip("tomllib")
    from vesph.scene import builtin_scene_path, load_scene, scene_from_dict

    data = tomllib.loads(text)
    for shape in [*data.get("fluid", {}).get("shapes", []),
                  *data.get("domain", {}).get("obstacles", [])]:
        if shape.get("type") == "mesh" and not Path(shape["path"]).is_absolute():
            pytest.importorskip("trimesh")
            shape["path"] = str(ROOT / "scenes" / shape["path"])
    fluid = data.get("fluid", {})
    if "shapes" in fluid and set(fluid) != {"shapes"}:
        scene_from_dict(data)  # a whole scene
        return
    base = load_scene(builtin_scene_path("sphere")).to_dict()
    base["fluid"].update(fluid)  # its shapes, or [fluid] keys without shapes
    base["domain"].update(data.get("domain", {}))
    scene_from_dict(base)
