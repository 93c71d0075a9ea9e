"""``capillary --help`` is fast and reads well: no Taichi or torch behind it, each option's
default printed once, µm throughout, and working examples for every command."""

from __future__ import annotations

import argparse
import re
import resource
import shlex
import subprocess
import sys

import pytest

from taichi_capillary.cli import build_parser
from taichi_capillary.commands._common import EXAMPLES

HEAVY = ("taichi", "torch", "numpy", "scipy", "h5py", "matplotlib")


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(path, parser) of every command and command group under ``parser``."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*path, name))


def _leaves() -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    return [(path, parser) for path, parser in _commands(build_parser())
            if path and not any(isinstance(a, argparse._SubParsersAction)
                                for a in parser._actions)]


def test_help_of_every_command_imports_no_simulation_stack() -> None:
    paths = [list(path) for path, _ in _commands(build_parser())]
    code = ("import contextlib, io, sys\n"
            "from taichi_capillary.cli import main\n"
            f"for path in {paths!r}:\n"
            "    with contextlib.redirect_stdout(io.StringIO()):\n"
            "        try:\n"
            "            main([*path, '--help'])\n"
            "        except SystemExit as exit:\n"
            "            assert exit.code == 0, (path, exit.code)\n"
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]", f"--help imported {result.stdout.strip()}"
    assert "[Taichi]" not in result.stdout + result.stderr


def test_capillary_help_takes_well_under_a_second_of_cpu() -> None:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = subprocess.run([sys.executable, "-m", "taichi_capillary.cli", "--help"],
                            capture_output=True, text=True, timeout=60, check=False)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert result.returncode == 0 and result.stdout.startswith("usage: capillary")
    assert "[Taichi]" not in result.stdout + result.stderr
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    assert cpu_s < 1.0, f"capillary --help took {cpu_s:.2f} s of CPU"


@pytest.mark.parametrize("path", [" ".join(p) for p, _ in _leaves()])
def test_each_default_is_printed_once_and_lengths_are_in_um(path: str) -> None:
    parser = dict((" ".join(p), q) for p, q in _leaves())[path]
    formatter = parser._get_formatter()
    for action in parser._actions:
        text = (formatter._get_help_string(action) or "").replace(
            "%(default)s", str(action.default)).replace("%%", "%")
        assert text.lower().count("(default") <= 1, (action.option_strings, text)
        assert "(default: None)" not in text and "(default: False)" not in text, text
    help_text = parser.format_help()
    words = re.sub(r"--[\w-]+|[A-Z_]+_UM\b", " ", help_text)  # flag and metavar names
    assert not re.search(r"\bum\b", words), f"'um' instead of 'µm' in {path} --help"


def test_every_command_has_examples_that_parse() -> None:
    leaves = {" ".join(path) for path, _ in _leaves()}
    assert leaves == set(EXAMPLES), (leaves ^ set(EXAMPLES))
    for path, parser in _leaves():
        assert parser.format_help().rstrip().splitlines()[-1].startswith("  capillary "), path
        for line in EXAMPLES[" ".join(path)]:
            words = shlex.split(line)
            assert words[:len(path) + 1] == ["capillary", *path], line
            args = build_parser().parse_args(words[1:])
            assert callable(args.func), line


def test_hand_written_defaults_of_train_and_analyze_are_the_configs() -> None:
    from taichi_capillary.analysis import StrategyConfig
    from taichi_capillary.training import TrainConfig

    parsers = dict((" ".join(p), q) for p, q in _leaves())
    train, strategy = TrainConfig(), StrategyConfig()
    expected = {
        "train": {"--radius-um": train.task.radius_um, "--speed-bl": train.task.speed_bl_per_s,
                  "--population": train.population, "--episodes": train.episodes,
                  "--seed": train.seed, "--initialisation": train.initialisation},
        "analyze strategies": {"--seed": strategy.seed, "--k-min": strategy.k_min,
                               "--k-max": strategy.k_max, "--perplexity": strategy.perplexity,
                               "--bootstraps": strategy.bootstraps,
                               "--permutations": strategy.permutations,
                               "--features": strategy.features},
    }
    for path, options in expected.items():
        actions = {a.option_strings[0]: a for a in parsers[path]._actions if a.option_strings}
        for option, value in options.items():
            stated = re.search(r"\(default: ([^,;)]+)", actions[option].help).group(1)
            assert stated == f"{value:g}" if isinstance(value, float) else str(value), (
                path, option, stated, value)
