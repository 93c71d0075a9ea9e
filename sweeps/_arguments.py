"""Command-line options shared by the sweep scripts (grid, preset, config file)."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path
from typing import Any


def float_list(text: str) -> tuple[float, ...]:
    """'0.5,1.4,3' -> (0.5, 1.4, 3.0), with a message that says what is wrong."""
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers such as 0.5,1.4,3.0, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def add_grid_arguments(parser: argparse.ArgumentParser) -> None:
    from taichi_capillary.sweeps import PRESETS

    parser.add_argument("--preset", choices=PRESETS, default="quick",
                        help="grid, members and lengths to start from (flags and --config "
                             "override it)")
    parser.add_argument("--config", type=Path,
                        help="TOML file with SweepConfig keys (radii_um, speeds_bl_per_s, "
                             "members_per_point, episodes, deploy_duration_s, [task], [scene], "
                             "[train], ...)")
    parser.add_argument("--radii", type=float_list, help="robot radii in µm, e.g. 0.5,1.4,3.0")
    parser.add_argument("--speeds", type=float_list,
                        help="swim speeds in body lengths/s, e.g. 0.5,2.5,5")
    parser.add_argument("--members", type=int, help="trainings (or deployments) per point")
    parser.add_argument("--episodes", type=int, help="training episodes per member")
    parser.add_argument("--deploy-duration-s", type=float,
                        help="simulated seconds of each deployment (paper: 7200)")
    parser.add_argument("--seed", type=int, help="root seed")
    parser.add_argument("--geometry", help="'default' or a binarised image")
    parser.add_argument("--out", type=Path, required=True, help="output folder DIR")


def sweep_from_arguments(args: argparse.Namespace, **extra: Any):
    from taichi_capillary.sweeps import sweep_config

    values: dict[str, Any] = {}
    if args.config is not None:
        if not args.config.exists():
            raise SystemExit(f"config file {args.config} does not exist")
        with args.config.open("rb") as handle:
            values = tomllib.load(handle)
    if args.geometry is not None:
        values["scene"] = {**values.get("scene", {}), "geometry": args.geometry}
    return sweep_config(args.preset, values, radii_um=args.radii, speeds_bl_per_s=args.speeds,
                        members_per_point=args.members, episodes=args.episodes,
                        deploy_duration_s=args.deploy_duration_s, seed=args.seed, **extra)
