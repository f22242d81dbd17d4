"""Checkpoints: a run's full mutable state in one .npz, written atomically.

A checkpoint holds the backend's state arrays in its own order (so a resumed CPU run is
bitwise identical to one never stopped), the step clock, and the scene as JSON. zip's
per-member CRC catches a damaged file; any problem names the file. A decomposed run
(vesph.distributed) writes the global state by particle id instead (`BY_ID_FORMAT`), which
any number of ranks resumes.
"""

from __future__ import annotations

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
# Present only where the integrator keeps it: the Verlet scheme's previous-step v, rho
# (a decomposed run's by id: fluid `prev`, walls' `boundary_prev_rho`).
_OPTIONAL_ARRAYS = ("prev", "boundary_prev_rho", "floating")
# A decomposed run's checkpoint (vesph.distributed): the global state by particle id, which
# any number of ranks resumes. Its own tag, so a reader never mistakes one for the other.
BY_ID_FORMAT = "by-id/1"
_BY_ID_SCALARS = ("time", "dt", "step", "n_fluid", "stride", "stick")
_BY_ID_ARRAYS = ("gid", "pos", "velrho", "conn_partner", "conn_rest", "conn_count", "bpartner",
                 "brest", "bcount", "bbest", "boundary_rho", "removed")


class CheckpointError(VesphError):
    """A checkpoint that is missing, damaged or does not fit the scene."""


def write_checkpoint(path: str | Path, state: dict, header: dict, by_id: bool = False) -> None:
    """Writes `state` (Simulation.save_state(), or with `by_id` a decomposed run's global
    state, DistributedSimulation.save_state()) and a JSON header atomically to `path`."""
    names, scalar_names = (_BY_ID_ARRAYS, _BY_ID_SCALARS) if by_id else (_ARRAYS, _SCALARS)
    arrays = {k: np.asarray(state[k]) for k in names}
    arrays.update({k: np.asarray(state[k]) for k in _OPTIONAL_ARRAYS if k in state})
    scalars = {k: np.asarray(state[k]) for k in scalar_names}
    head = {**header, "checkpoint_format": BY_ID_FORMAT if by_id else FORMAT}
    # Straight into the file: a copy of the whole checkpoint in memory (the state's size
    # again, tens of GB at 10^8 particles) could run a run that fits out of RAM.
    with atomic_open(Path(path)) as f:
        np.savez(f, header=np.frombuffer(json.dumps(head).encode(), dtype=np.uint8),
                 **arrays, **scalars)


def read_checkpoint(path: str | Path) -> tuple[dict, dict]:
    """(state, header) from a checkpoint file; CheckpointError naming it if anything is off.
    `header["checkpoint_format"]` tells a single-rank state (FORMAT) from a global state by
    id (BY_ID_FORMAT)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint found")
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(bytes(z["header"]).decode())
            if not isinstance(header, dict):
                raise ValueError(f"its header is {type(header).__name__}, not an object")
            version = header.get("checkpoint_format")
            if version not in (FORMAT, BY_ID_FORMAT):
                raise CheckpointError(f"{path}: unknown checkpoint format {version!r}")
            if not isinstance(header.get("scene"), dict):  # (a resume's KeyError traceback)
                raise CheckpointError(f"{path}: damaged checkpoint (its header holds no scene)")
            names, scalar_names = ((_BY_ID_ARRAYS, _BY_ID_SCALARS) if version == BY_ID_FORMAT
                                   else (_ARRAYS, _SCALARS))
            state = {k: z[k] for k in names}
            state.update({k: z[k] for k in _OPTIONAL_ARRAYS if k in z.files})
            state.update({k: z[k].item() for k in scalar_names})
    # (An empty file raised numpy's EOFError, a damaged zip directory zipfile's
    # NotImplementedError: tracebacks.)
    except (OSError, ValueError, KeyError, EOFError, NotImplementedError, zipfile.BadZipFile,
            json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: damaged checkpoint ({str(exc) or type(exc).__name__})"
                              ) from exc
    return state, header
