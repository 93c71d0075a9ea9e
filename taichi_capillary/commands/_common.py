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
