"""Architecture rules: the libraries never import the composing package or each other."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {"lbm": {"taichi_capillary", "rl"}, "rl": {"taichi_capillary", "lbm"}}


def _imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("library", sorted(FORBIDDEN))
def test_library_does_not_import_composer(library: str) -> None:
    offenders = {}
    for path in (ROOT / library).rglob("*.py"):
        bad = _imported_top_levels(path) & FORBIDDEN[library]
        if bad:
            offenders[str(path.relative_to(ROOT))] = sorted(bad)
    assert not offenders, f"{library} must not import {FORBIDDEN[library]}: {offenders}"


def test_no_taichi_init_at_import() -> None:
    for package in ("taichi_capillary", "lbm", "rl"):
        for path in (ROOT / package).rglob("*.py"):
            tree = ast.parse(path.read_text())
            for node in tree.body:  # module level statements only
                if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
                    func = node.value.func
                    if isinstance(func, ast.Attribute) and func.attr == "init":
                        raise AssertionError(f"module-level ti.init in {path}")


def _readme_commands() -> list[list[str]]:
    """The command paths of the README's command table (``capillary geometry info ...`` ->
    ["geometry", "info"])."""
    commands = []
    for line in (ROOT / "README.md").read_text().splitlines():
        if line.startswith("| `capillary "):
            words = line.split("`")[1].split()[1:]
            path = []
            for word in words:
                if not word.isidentifier() or word.isupper():
                    break
                path.append(word)
            if path not in commands:
                commands.append(path)
    return commands


def test_cli_help_lists_every_readme_command_and_each_explains_itself(capsys) -> None:
    from taichi_capillary.cli import build_parser

    commands = _readme_commands()
    assert len(commands) >= 11 and ["geometry", "info"] in commands and ["deploy"] in commands
    parser = build_parser()
    listed = parser.format_help()
    for path in commands:
        # 'capillary --help' lists the command with a description ...
        assert re.search(rf"^\s+{path[0]}\s+\S", listed, re.MULTILINE), path[0]
        # ... and 'capillary COMMAND [SUB] --help' prints its own usage and exits cleanly
        with pytest.raises(SystemExit) as exit_info:
            build_parser().parse_args([*path, "--help"])
        assert exit_info.value.code == 0, path
        text = capsys.readouterr().out
        assert text.startswith(f"usage: capillary {' '.join(path)}"), (path, text[:200])
        assert len(text.splitlines()) > 3, path
