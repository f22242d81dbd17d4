"""``vesph render RUN_DIR``: argparse wiring for the renderer."""

from __future__ import annotations

import argparse
import re

from vesph.render.settings import SMOOTHING_METHODS, RenderSettings, format_triple


def _triple(text: str) -> tuple[float, float, float]:
    """'X,Y,Z' -> (X, Y, Z)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers X,Y,Z, got {text!r}")
    return values  # type: ignore[return-value]


def add_render_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add RUN_DIR and the render options to ``parser`` (the ``vesph render`` sub-command)."""
    d = RenderSettings()
    # "-1,0.5,2" is a value, not an option (argparse takes only "-1" and "-0.5" for numbers),
    # so --camera-pos -1,-2,1 works as --frame -1 does.
    parser._negative_number_matcher = re.compile(r"^-\.?\d[\d.eE+-]*(,[-+]?[\d.eE+-]+)*$")
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run directory written by vesph run")
    parser.add_argument("--out", metavar="DIR", help="output folder (default RUN_DIR/render)")
    parser.add_argument(
        "--frame",
        type=int,
        metavar="N",
        help="render only frame N as a still (negative: from the end)",
    )
    parser.add_argument("--width", type=int, default=d.width, help=f"pixels (default {d.width})")
    parser.add_argument("--height", type=int, default=d.height, help=f"pixels (default {d.height})")
    parser.add_argument(
        "--camera-pos", type=_triple, metavar="X,Y,Z", help="camera position (default: auto-framed)"
    )
    parser.add_argument(
        "--camera-target",
        type=_triple,
        metavar="X,Y,Z",
        help="point the camera looks at (default: the scene's centre)",
    )
    parser.add_argument(
        "--fov",
        type=float,
        default=d.fov,
        help=f"vertical field of view, degrees (default {d.fov:g})",
    )
    parser.add_argument(
        "--fluid-color",
        type=_triple,
        metavar="R,G,B",
        help=f"colour of thick fluid, 0..1 (default {format_triple(d.fluid_color)})",
    )
    parser.add_argument(
        "--absorption",
        type=_triple,
        metavar="R,G,B",
        help=f"Beer-Lambert absorption per metre (default {format_triple(d.absorption)})",
    )
    parser.add_argument(
        "--obstacle-color",
        type=_triple,
        metavar="R,G,B",
        help=f"colour of obstacles, 0..1 (default {format_triple(d.obstacle_color)})",
    )
    parser.add_argument(
        "--radius",
        type=float,
        metavar="R",
        help=f"particle sphere radius (default {d.radius_factor:g} dp)",
    )
    parser.add_argument(
        "--smoothing",
        choices=SMOOTHING_METHODS,
        default=d.smoothing,
        help=f"depth smoothing (default {d.smoothing})",
    )
    parser.add_argument(
        "--supersample",
        type=int,
        default=d.supersample,
        metavar="K",
        help=f"render K times larger and filter down, for antialiasing (default {d.supersample})",
    )
    parser.add_argument("--no-video", action="store_true", help="PNG frames only, no MP4")
    parser.add_argument("--fps", type=float, help="video frame rate (default: real time)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def run_render_cli(args: argparse.Namespace) -> int:
    """Run ``vesph render`` from parsed arguments; returns 0.

    Bad input (a missing or corrupt frame, no OpenGL) raises VesphError, which the
    ``vesph`` main turns into one line and a non-zero exit.
    """
    from vesph.render.run import render_run

    settings = RenderSettings(smoothing=args.smoothing, supersample=args.supersample)
    written = render_run(
        args.run_dir,
        out_dir=args.out,
        frame=args.frame,
        width=args.width,
        height=args.height,
        camera_pos=args.camera_pos,
        camera_target=args.camera_target,
        fov=args.fov,
        fluid_color=args.fluid_color,
        absorption=args.absorption,
        particle_radius=args.radius,
        obstacle_color=args.obstacle_color,
        video=not args.no_video,
        fps=args.fps,
        progress=not args.no_progress,
        settings=settings,
    )
    pngs = [p for p in written if p.suffix == ".png"]
    videos = [p for p in written if p.suffix == ".mp4"]
    line = f"wrote {len(pngs)} frame{'s' if len(pngs) != 1 else ''} to {pngs[0].parent}"
    if videos:
        line += f" and {videos[0]}"
    print(line)
    return 0
