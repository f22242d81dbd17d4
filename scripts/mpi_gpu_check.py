"""Compares the last frames of two runs of the same scene particle by particle (by id):
a 2-rank MPI run on the GPU against a single-rank one (scripts/device_all.sh, stage
mpi-gpu). Prints one line; exit 1 when they disagree beyond round-off.

    python scripts/mpi_gpu_check.py RUN_A RUN_B
"""

from __future__ import annotations

import sys

import numpy as np

from vesph.io import read_frame, read_run


def last_frame(run: str) -> tuple[np.ndarray, np.ndarray, float | None]:
    info = read_run(run)
    entry = info.frames[-1]
    f = read_frame(entry.file)
    ids = np.asarray(f.point_data["id"]).astype(np.int64).ravel()
    order = np.argsort(ids)
    return ids[order], f.positions[order], entry.time


def main(a: str, b: str) -> int:
    ia, xa, ta = last_frame(a)
    ib, xb, tb = last_frame(b)
    if not np.array_equal(ia, ib):
        print(f"mpi-gpu: particle ids differ ({ia.size} vs {ib.size})")
        return 1
    diff = float(np.abs(xa - xb).max())
    print(f"mpi-gpu: {ia.size} particles at t = {ta} / {tb}: max |dx| = {diff:.3g} m")
    return 0 if diff < 1e-4 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
