"""Renderer benchmark: seconds per frame for the paper's benchmark sphere.

    python -m vesph.render.bench --particles 100000 1000000 --sizes 1280x720 1920x1080

The sphere (radius 0.2 m, centre (0.3, 0.3, 0.3), in the 0.6 m box with floor and walls)
holds N particles at dp = 0.2 (4 pi / (3 N))^(1/3), jittered by 0.1 dp so no ray runs
down a lattice gap. A frame is every pass plus the read-back of the image (no PNG).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import statistics
import sys
import time

import numpy as np

from vesph.render.renderer import Renderer
from vesph.render.run import make_camera
from vesph.render.settings import RenderSettings


def benchmark_sphere(n: int, seed: int = 0) -> tuple[np.ndarray, float]:
    """(positions, dp) of the benchmark sphere with about n particles."""
    dp = 0.2 * (4.0 * math.pi / (3.0 * n)) ** (1.0 / 3.0)
    g = np.arange(0.1 + dp / 2, 0.5, dp)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    p = p[np.linalg.norm(p - 0.3, axis=1) < 0.2]
    p += np.random.default_rng(seed).normal(0.0, 0.1 * dp, p.shape)
    return p.astype(np.float32), dp


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run(particles, sizes, frames: int = 5) -> list[dict]:
    rows = []
    for n in particles:
        pos, dp = benchmark_sphere(n)
        for width, height in sizes:
            s = RenderSettings(width=width, height=height)
            with Renderer(s) as r:
                r.set_box((0, 0, 0), (0.6, 0.6, 0.6), ["z-", "x-", "x+", "y-", "y+"])
                cam = make_camera(s, (0, 0, 0), (0.6, 0.6, 0.6))
                radius = s.radius_factor * dp
                start = time.perf_counter()
                r.render(pos, cam, radius, dp)  # first frame: shader compilation, allocation
                first = time.perf_counter() - start
                times, passes = [], []
                for _ in range(frames):
                    start = time.perf_counter()
                    r.render(pos, cam, radius, dp)
                    times.append(time.perf_counter() - start)
                    passes.append(r.render(pos, cam, radius, dp, profile=True).timings)
                rows.append(
                    {
                        "particles": len(pos),
                        "width": width,
                        "height": height,
                        "seconds_per_frame": statistics.median(times),
                        "first_frame_s": first,
                        "passes_s": {k: statistics.median(p[k] for p in passes) for k in passes[0]},
                        "renderer": r.ctx.info.get("GL_RENDERER", "?"),
                    }
                )
            print(
                f"{rows[-1]['particles']:>9} particles {width}x{height}: "
                f"{rows[-1]['seconds_per_frame'] * 1e3:8.1f} ms/frame  "
                + " ".join(f"{k} {v * 1e3:.1f}" for k, v in rows[-1]["passes_s"].items()),
                flush=True,
            )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m vesph.render.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--particles", type=int, nargs="+", default=[100_000])
    ap.add_argument("--sizes", nargs="+", default=["1280x720", "1920x1080"])
    ap.add_argument("--frames", type=int, default=5, help="timed frames per case (median)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes]
    rows = run(args.particles, sizes, args.frames)
    meta = {
        "date": datetime.date.today().isoformat(),
        "cpu": cpu_name(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
    }
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": meta, "results": rows}, f, indent=2)
    print(json.dumps(meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
