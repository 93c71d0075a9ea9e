"""``capillary movie``: a deployment's robots and RBCs moving over the flow-speed map."""

from __future__ import annotations

import argparse
from pathlib import Path

from taichi_capillary.commands._common import formatter


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "movie", help="a movie of a deployment: robots and RBCs over the flow-speed map",
        description=(
            "Reads DIR/deploy.h5 of 'capillary deploy' and writes a movie of one stored "
            "environment: robots (sky blue, a tick along their orientation) and RBCs "
            "(vermilion) at their true sizes over the flow-speed map, the sources with their "
            "20 µm circle, a clock, and beside it each robot's distance to the source. RBCs "
            "appear only when the deployment recorded them (capillary deploy "
            "--record-particles-every-s 1). The deployment's frames are sampled evenly to fill "
            "--seconds at --fps. .gif is written with Pillow; .mp4 needs imageio-ffmpeg "
            "(pip install -e '.[movie]')."),
        formatter_class=formatter())
    parser.add_argument("folder", type=Path, metavar="DIR", help="output of 'capillary deploy'")
    parser.add_argument("--out", type=Path, required=True, help="movie.mp4 or movie.gif")
    parser.add_argument("--fps", type=int, default=15, help="frames per second")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of the movie")
    parser.add_argument("--group", default=None,
                        help="policy group of deploy.h5 (default: the first)")
    parser.add_argument("--environment", type=int, default=0,
                        help="which stored environment is shown")
    parser.add_argument("--width-in", type=float, default=8.0, help="frame width in inches")
    parser.add_argument("--dpi", type=int, default=80, help="pixels per inch")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from taichi_capillary.movie import MovieConfig, make_movie

    config = MovieConfig(fps=args.fps, seconds=args.seconds, group=args.group,
                         environment=args.environment, width_in=args.width_in, dpi=args.dpi)
    shown = make_movie(args.folder, args.out, config, progress=not args.no_progress)
    rbcs = "with RBCs" if shown["rbcs_recorded"] else "robots only (RBCs not recorded)"
    print(f"wrote {args.out}: {shown['frames']} frames at {shown['fps']} fps, "
          f"t = {shown['first_time_s']:g} to {shown['last_time_s']:g} s, {rbcs}")
    return 0
