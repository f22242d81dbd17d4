"""Summarise a `scripts/device_all.sh` results folder: one line per benchmark row of every
bench_*.json (case, size, backend, device, ms/step median and p10-p90, bytes/particle),
then the parity, MPI and validation files found. Usage:
    python scripts/device_summary.py RESULTS_DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(folder: str) -> int:
    root = Path(folder)
    for name in ("commit.txt", "gpu.txt"):
        if (root / name).exists():
            print(f"{name}: {(root / name).read_text().strip()}")
    for path in sorted(root.glob("bench_*.json")):
        data = json.loads(path.read_text())
        for r in data.get("results", []):
            print(f"{path.stem:28s} {r.get('case', ''):9s} {r.get('size', ''):6s} "
                  f"{r['backend']:4s} {r['device'][:24]:24s} {r['ms_median']:9.3f} ms "
                  f"({r['ms_p10']:.3f}-{r['ms_p90']:.3f}) {r['bytes_per_particle']:6.0f} B/p "
                  f"N={r['fluid'] + r['boundary']}")
    parity = root / "parity.json"
    if parity.exists():
        data = json.loads(parity.read_text())
        for scene, recs in (data.items() if isinstance(data, dict) else []):
            last = recs[-1] if isinstance(recs, list) and recs else {}
            worst = max((r.get("max_dx_over_dp", 0.0) for r in recs), default=0.0) \
                if isinstance(recs, list) else None
            print(f"parity {scene:16s} steps {last.get('step')}: max |dx|/dp {worst}, "
                  f"fluid {last.get('fluid_cpu')}/{last.get('fluid_gpu')}")
    for name in ("mpi_gpu_check.txt", "tests.log"):
        if (root / name).exists():
            print(f"--- {name}")
            print("\n".join((root / name).read_text().strip().splitlines()[-5:]))
    val = root / "validation"
    if val.is_dir():
        for path in sorted(val.glob("*.json")):
            data = json.loads(path.read_text())
            print(f"validation {path.stem}: mode {data.get('mode')} {data.get('device')} "
                  f"{data.get('wall_s')} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "."))
