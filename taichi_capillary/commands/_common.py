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


EXAMPLES: dict[str, tuple[str, ...]] = {
    "analyze strategies": ("capillary analyze strategies runs/quick --out runs/quick/strategies",),
    "demo": ("capillary demo --out runs/demo",
             "capillary demo --population 2 --episodes 20 --deploy-duration-s 60 --out runs/smoke"),
    "deploy": ("capillary deploy --run runs/demo/train --duration-s 600 --out runs/deployed",
               "capillary deploy --policy run-and-rotate --radius-um 1.8 --out runs/rr",
               "capillary deploy --checkpoint runs/demo/train/checkpoints/member_000.pt "
               "--geometry bed.png --source 40,60 --transfer --out runs/elsewhere"),
    "field": ("capillary field --source 119,175 --out field.h5 --plot field.png",
              "capillary field --flow flow.h5 --source 15.5,45 --source 40,20 --out field.h5"),
    "geometry clean": ("capillary geometry clean vessels.png --um-per-px 0.25 --invert "
                       "--out bed.png",),
    "geometry default": ("capillary geometry default --out bed.png",),
    "geometry info": ("capillary geometry info default",
                      "capillary geometry info vessels.png --um-per-px 0.25 --invert --y-um 25"),
    "lbm solve": ("capillary lbm solve --out flow.h5 --plot speed.png",
                  "capillary lbm solve --geometry bed.png --width-um 60 --out flow.h5",
                  "capillary lbm solve --tol 0 --max-steps 6960 --out paper-flow.h5"),
    "leak": ("capillary leak --flow flow.h5 --deploy runs/deployed --out leak.json",),
    "movie": ("capillary movie runs/deployed --out movie.gif --fps 10 --seconds 8",),
    "peclet": ("capillary peclet --radius-um 0.5,1.4,3 --speed-bl 1,2.5,5",
               "capillary peclet --radius-um 1.4 --speed-bl 2.5 --flow flow.h5"),
    "plot deploy": ("capillary plot deploy runs/deployed",),
    "reproduce": ("capillary reproduce --preset tiny --out runs/reproduce-tiny",
                  "capillary reproduce --preset quick --reuse phase_diagram=runs/quick "
                  "--out runs/reproduce-quick"),
    "simulate": ("capillary simulate --policy random --duration-s 10 --out traj.h5",
                 "capillary simulate --geometry open:200x184.13 --flow none --robots 100 "
                 "--out free.h5"),
    "train": ("capillary train --population 8 --episodes 1500 --out runs/first",
              "capillary train --radius-um 1.8 --speed-bl 2.5 --config own.toml --out runs/own"),
    "validate lbm": ("capillary validate lbm --quick",),
}
"""Example command lines of each command, printed after its options (``capillary X --help``)."""


def add_examples(parser: argparse.ArgumentParser, path: str = "") -> None:
    """Give every command under ``parser`` the epilog of its ``EXAMPLES`` entry."""
    if path in EXAMPLES:
        parser.epilog = "Examples:\n" + "\n".join(f"  {line}" for line in EXAMPLES[path])
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                add_examples(sub, f"{path} {name}".strip())


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Prints an option's default once, as "(default: X)": not where the help text already
    states it, and not for required options or defaults that say nothing (None, False, []).
    Keeps the lines of an "Examples:" epilog as they are."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith("Examples:"):
            return "\n".join(indent + line for line in text.splitlines())
        return super()._fill_text(text, width, indent)

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        lowered = text.lower()
        if "(default" in lowered or "default:" in lowered or "%(default)" in text:
            return text
        if action.required or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def formatter() -> type[argparse.HelpFormatter]:
    return HelpFormatter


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
