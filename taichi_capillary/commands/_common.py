"""Argument helpers shared by the command modules."""

from __future__ import annotations

import argparse


def add_arch_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--arch", choices=["auto", "cpu", "cuda"], default="auto",
        help="Taichi backend; auto picks cuda when a GPU is present",
    )


def add_group(subparsers, name: str, help_text: str) -> tuple[argparse.ArgumentParser, object]:
    """A command group (e.g. ``capillary lbm``) whose bare invocation prints its help."""
    parser = subparsers.add_parser(name, help=help_text, description=help_text)
    parser.set_defaults(group_parser=parser, func=None)
    return parser, parser.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")


def formatter() -> type[argparse.HelpFormatter]:
    return argparse.ArgumentDefaultsHelpFormatter


def source_position_um(text: str) -> tuple[float, float]:
    """``--source X,Y``: a pair of finite numbers in µm (origin bottom-left, y up)."""
    import math

    from taichi_capillary.geometry import DEFAULT_SOURCE_UM

    example = ",".join(f"{v:g}" for v in DEFAULT_SOURCE_UM)
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x_um, y_um = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a source position: give X,Y in µm, e.g. --source {example}"
        ) from None
    if not (math.isfinite(x_um) and math.isfinite(y_um)):
        raise argparse.ArgumentTypeError(f"{text!r}: X,Y must be finite numbers in µm")
    return (x_um, y_um)
