"""``capillary reproduce``: the paper's stages at one scale, every figure, and a report."""

from __future__ import annotations

import argparse
from pathlib import Path

from taichi_capillary.commands._common import formatter


def register(subparsers) -> None:
    from taichi_capillary.reproduce.stages import PRESETS, STAGES

    parser = subparsers.add_parser(
        "reproduce", help="run every stage at one scale, draw every figure, write a report",
        description=(
            "Runs the phase-diagram sweep, the model transfer, the strategy analysis, a "
            "deployment with recorded RBCs, and the blocking and unblocking applications at the "
            "chosen preset (tiny: minutes, for tests; quick: about 1.5 h on 2 cores; paper: "
            "the paper's grid, docs/model.md#sweeps), draws every figure (figures/*.py of "
            "this checkout) and the movie, "
            "and writes DIR/report.md and DIR/report.html: each figure beside the paper's claim "
            "and the number measured here, with the commands, times and code version. Complete "
            "stages are not run again (start the same command to continue); a failing stage is "
            "reported and the others still run. --reuse STAGE=FOLDER uses an existing complete "
            f"folder in place (stages: {', '.join(STAGES)}), e.g. --reuse "
            "phase_diagram=runs/quick --reuse transfer=runs/quick-transfer --reuse "
            "strategies=runs/quick/strategies."),
        formatter_class=formatter())
    parser.add_argument("--preset", choices=PRESETS, default="quick", help="scale")
    parser.add_argument("--out", type=Path, required=True, help="output folder DIR")
    parser.add_argument("--executor", choices=["local", "ray", "slurm"], default="local",
                        help="executor of the phase-diagram sweep")
    parser.add_argument("--workers", type=int,
                        help="sweep shards at once (local executor; default: one per core, "
                             "one thread each)")
    parser.add_argument("--threads", type=int, help="CPU threads per process")
    parser.add_argument("--reuse", action="append", default=[], metavar="STAGE=FOLDER",
                        type=stage_folder, help="use an existing complete folder for a stage")
    parser.add_argument("--skip", action="append", default=[], choices=STAGES,
                        help="a stage not to run (repeatable)")
    parser.add_argument("--deploy-duration-s", type=float,
                        help="deployment behind Figure 1 and the movie (default: 4 s tiny, "
                             "600 s quick, 1800 s paper)")
    parser.add_argument("--movie-seconds", type=float, default=8.0, help="length of the movie")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(func=run)


def stage_folder(text: str) -> tuple[str, str]:
    stage, separator, folder = text.partition("=")
    if not separator or not stage or not folder:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give STAGE=FOLDER, e.g. --reuse phase_diagram=runs/quick")
    return stage, folder


def run(args: argparse.Namespace) -> int:
    from taichi_capillary.reproduce import ReproduceConfig, reproduce

    config = ReproduceConfig(preset=args.preset, executor=args.executor, workers=args.workers,
                             threads=args.threads, reuse=dict(args.reuse),
                             skip=tuple(args.skip), deploy_duration_s=args.deploy_duration_s,
                             movie_seconds=args.movie_seconds)
    record = reproduce(config, args.out, progress=not args.no_progress)
    failed = 0
    for name, step in record["steps"].items():
        seconds = "" if step["seconds"] is None else f" ({step['seconds']:.0f} s)"
        print(f"{name:<24}{step['status']}{seconds}"
              + (f": {step['message']}" if step["message"] else ""))
        failed += step["status"] in ("failed", "missing inputs")
    print(f"wrote {args.out / 'report.md'} and {args.out / 'report.html'}"
          + (f"; {failed} step(s) failed or lacked inputs" if failed else ""))
    return 0
