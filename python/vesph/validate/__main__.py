"""`python -m vesph.validate [--quick|--full] [--backend ..] [--out docs/validation]`:
run the validation cases, write their JSON and PNG files and regenerate VALIDATION.md."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from vesph.errors import VesphError
from vesph.io import probe_output_dir
from vesph.simulation import available_backends, resolve_backend

from . import CASES, common, report, run_case


def build_parser(prog: str = "python -m vesph.validate") -> argparse.ArgumentParser:
    from vesph.cli import _Parser  # errors in one line, as vesph's other commands

    p = _Parser(prog=prog, description=__doc__)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", dest="mode", action="store_const", const="quick",
                      help="coarse resolutions, minutes on two CPU cores (the default on "
                           "the CPU backend)")
    mode.add_argument("--full", dest="mode", action="store_const", const="full",
                      help="the paper's resolutions (meant for the CUDA backend, and its "
                           "default)")
    p.add_argument("--backend", default="auto", choices=["auto", "cpu", "cuda"],
                   help="auto: CUDA when a GPU is found (default)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads (default: all)")
    p.add_argument("--out", type=Path, default=Path("docs/validation"),
                   help="folder for the JSON results and PNG plots (default docs/validation)")
    p.add_argument("--doc", type=Path, default=None,
                   help="the generated report (default: OUT/../VALIDATION.md)")
    p.add_argument("--cases", default=",".join(CASES),
                   help=f"comma-separated subset of {','.join(CASES)} (default: all)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--replot", action="store_true",
                   help="redraw the PNG plots from the JSON files in OUT (results made where "
                        "matplotlib is missing, e.g. with --no-plots on a GPU machine), then "
                        "regenerate the report")
    p.add_argument("--report-only", action="store_true",
                   help="only regenerate the report from the JSON files in OUT")
    return p


def main(argv: list[str] | None = None, prog: str = "python -m vesph.validate") -> int:
    args = build_parser(prog).parse_args(argv)
    names = [n.strip() for n in args.cases.split(",") if n.strip()]
    unknown = [n for n in names if n not in CASES]
    if unknown or not names:
        what = f"unknown case(s) {', '.join(unknown)}" if unknown else "no case given"
        print(f"vesph validate: {what} (expected some of {', '.join(CASES)})",
              file=sys.stderr)
        return 2
    doc = args.doc or args.out.parent / "VALIDATION.md"
    try:  # before minutes of cases, not after them
        if not args.report_only:  # the report alone only reads OUT
            probe_output_dir(args.out)
        probe_output_dir(doc.parent)
    except VesphError as exc:
        print(f"vesph validate: {exc}", file=sys.stderr)
        return 2
    if args.replot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("vesph validate: --replot needs matplotlib (pip install 'vesph[plot]')",
                  file=sys.stderr)
            return 2
        for name in names:
            result = common.read_json(args.out / f"{name}.json")
            if result is not None:
                settings = common.Settings(mode=result.get("mode", "quick"), out=args.out)
                result["plots"] = CASES[name].plot(result, settings)
                common.write_json(args.out / f"{name}.json", result)
                print(f"{name}: redrew {', '.join(result['plots'])}")
    elif not args.report_only:
        try:
            backend = resolve_backend(args.backend)
        except VesphError as exc:
            print(f"vesph validate: {exc}", file=sys.stderr)
            return 2
        # Default: the full resolutions where a GPU runs them, the quick ones otherwise.
        mode = args.mode or ("full" if backend == "cuda" else "quick")
        if mode == "full" and backend == "cpu":
            print("vesph validate: --full on the CPU backend takes hours; --quick runs in "
                  "minutes", file=sys.stderr)
        settings = common.Settings(mode=mode, backend=backend, threads=args.threads,
                                   out=args.out, plots=not args.no_plots,
                                   log=lambda msg: print(msg, flush=True))
        print(f"vesph validate: {mode} on {backend} ({', '.join(available_backends())} "
              f"available), results in {args.out}", flush=True)
        t0 = time.perf_counter()
        for name in names:
            print(f"{name}:", flush=True)
            t1 = time.perf_counter()
            run_case(name, settings)
            print(f"{name}: done in {time.perf_counter() - t1:.1f} s", flush=True)
        print(f"vesph validate: all cases in {time.perf_counter() - t0:.1f} s")
    report.write(args.out, doc)
    print(f"vesph validate: wrote {doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
