"""User-facing error types of vesph.

Every error that bad input can cause (a scene file, a ``--set`` override, a frame
file, a missing backend) is a :class:`VesphError`. Its ``str()`` is exactly one
line, so the command line prints it as the reason for a non-zero exit and the
Python API shows it without a traceback from the library's internals.
"""

import json
from collections.abc import Callable, Collection
from typing import Any


class VesphError(Exception):
    """Base class of every user-facing vesph error; ``str()`` is one line."""

    def __str__(self) -> str:
        text = super().__str__()
        return " ".join(part.strip() for part in text.splitlines() if part.strip())


class SceneError(VesphError):
    """A scene file or override is invalid (names the file, the key and the value)."""

    all_ranks = True  # bad input: every rank of a decomposed run finds it alike


class FrameError(VesphError):
    """A frame file cannot be written or read."""


class BackendError(VesphError):
    """The requested compute backend (cpu, cuda) is unavailable or failed."""


class VesphWarning(UserWarning):
    """Input that runs but is likely wrong (a fixed time step over the acoustic limit);
    the command line prints it as one ``vesph: warning:`` line."""


# ----------------------------------------------------------------------------- messages


def show_value(value: Any) -> str:
    """A value as the user wrote it (TOML-like: true, "text", [1, 0, 0]), on one short line."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value)
    elif isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(show_value(v) for v in value) + "]"
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{k} = {show_value(v)}" for k, v in value.items()) + "}"
    else:
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


_EXPECTED = {
    "string_type": "expected a string",
    "bool_type": "expected true or false",
    "model_type": "expected a table",
    "model_attributes_type": "expected a table",
    "dict_type": "expected a table",
    "list_type": "expected a list",
    "tuple_type": "expected a list",
}


def _dotted(loc: tuple, tags: Collection[str]) -> str:
    # A discriminated union puts the member's tag (e.g. "sphere") after the list index.
    return ".".join(
        str(p) for i, p in enumerate(loc) if not (p in tags and i and isinstance(loc[i - 1], int))
    )


def _one_error(err: dict, tags: Collection[str], hint: Callable[[str], str] | None) -> str:
    kind, ctx, key = err["type"], err.get("ctx") or {}, _dotted(err["loc"], tags)
    if kind == "extra_forbidden":
        return f"unknown key '{key}'" + (hint(key) if hint else "")
    if kind == "missing":
        return f"{key}: missing required key"
    if kind == "vesph_at":  # a cross-field check that names its own key
        return f"{ctx['key']}: {err['msg']}"
    if kind == "union_tag_not_found":
        return f"{key}: missing key 'type' (expected one of {', '.join(map(repr, tags))})"
    if kind == "union_tag_invalid":
        tags_text = ctx.get("expected_tags", "")
        return f"{key}.type: expected one of {tags_text}, got {show_value(ctx.get('tag'))}"
    if kind == "too_short":
        expected = f"expected at least {ctx.get('min_length', 1)} item(s)"
    elif kind == "literal_error":
        expected = f"expected one of {ctx.get('expected')}"
    elif kind.startswith("vesph_"):
        expected = err["msg"]
    else:
        expected = _EXPECTED.get(kind, err["msg"])
    return f"{key or '<top level>'}: {expected}, got {show_value(err.get('input'))}"


def validation_message(source: str, errors: list[dict], tags: Collection[str] = (),
                       hint: Callable[[str], str] | None = None) -> str:
    """One line from pydantic's ``ValidationError.errors()``: the first error, and a count.

    ``tags`` are the discriminator values of tagged unions, left out of the dotted key.
    An unknown key comes first: a misspelt key (``centre``) is also a missing one (``center``),
    and the unknown one is what the user has to fix; ``hint(key)`` adds to it (a "did you
    mean").
    """
    errors = sorted(errors, key=lambda err: err["type"] != "extra_forbidden")
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{source}: {_one_error(errors[0], tags, hint)}{more}"


__all__ = [
    "BackendError",
    "FrameError",
    "SceneError",
    "VesphError",
    "show_value",
    "validation_message",
]
