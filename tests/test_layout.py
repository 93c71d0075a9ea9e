"""Architecture rules: the libraries never import the composing package or each other."""

from __future__ import annotations

import ast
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


def test_cli_help_lists_commands() -> None:
    from taichi_capillary.cli import build_parser

    text = build_parser().format_help()
    assert "COMMAND" in text
