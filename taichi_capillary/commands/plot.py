"""``capillary plot``: figures from result folders."""

from __future__ import annotations

import argparse
from pathlib import Path

from taichi_capillary.commands._common import add_group, formatter


def register(subparsers) -> None:
    _, group = add_group(subparsers, "plot", "draw figures from result folders")
    deploy = group.add_parser(
        "deploy", help="trajectories over the flow-speed map and distance to the source",
        description="Reads DIR/deploy.h5 and writes DIR/trajectories.png and DIR/distance.png.",
        formatter_class=formatter())
    deploy.add_argument("folder", type=Path, metavar="DIR", help="output of 'capillary deploy'")
    deploy.set_defaults(func=run_deploy)


def run_deploy(args: argparse.Namespace) -> int:
    from taichi_capillary.plotting import plot_deployment

    for path in plot_deployment(args.folder):
        print(f"wrote {path}")
    return 0
