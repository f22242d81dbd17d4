"""Checkpoints: a run's full mutable state in one .npz, written atomically.

A checkpoint holds the backend's state arrays in its own order (so a resumed CPU run is
bitwise identical to one never stopped), the step clock, and the scene as JSON. zip's
per-member CRC catches a damaged file; any problem names the file.
"""

from __future__ import annotations

import io as _io
import json
import zipfile
from pathlib import Path

import numpy as np

from vesph.errors import VesphError
from vesph.io import atomic_open

FORMAT = 1
_SCALARS = ("time", "dt", "step", "n_active")
_ARRAYS = ("ids", "pos", "velrho", "conn_partner", "conn_rest", "conn_count", "bpartner",
           "brest", "bcount", "bbest")


class CheckpointError(VesphError):
    """A checkpoint that is missing, damaged or does not fit the scene."""


def write_checkpoint(path: str | Path, state: dict, header: dict) -> None:
    """Writes `state` (Simulation.save_state()) and a JSON header atomically to `path`."""
    buf = _io.BytesIO()
    arrays = {k: np.asarray(state[k]) for k in _ARRAYS}
    scalars = {k: np.asarray(state[k]) for k in _SCALARS}
    head = {**header, "checkpoint_format": FORMAT}
    np.savez(buf, header=np.frombuffer(json.dumps(head).encode(), dtype=np.uint8),
             **arrays, **scalars)
    with atomic_open(Path(path)) as f:
        f.write(buf.getvalue())


def read_checkpoint(path: str | Path) -> tuple[dict, dict]:
    """(state, header) from a checkpoint file; CheckpointError naming it if anything is off."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint found")
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(bytes(z["header"]).decode())
            state = {k: z[k] for k in _ARRAYS}
            state.update({k: z[k].item() for k in _SCALARS})
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: damaged checkpoint ({exc})") from exc
    if header.get("checkpoint_format") != FORMAT:
        version = header.get("checkpoint_format")
        raise CheckpointError(f"{path}: unknown checkpoint format {version!r}")
    return state, header
