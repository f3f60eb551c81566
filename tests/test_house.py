"""House rules read from the sources (docs/architecture.md): command-line concerns
(argparse, print) live in cli/, demos/ and benchmarks/ only."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("core", "kernels", "engine", "hardware", "studies", "viz")
"""The library folders below the command line (those that exist)."""


def _library_files() -> list[Path]:
    return sorted(p for d in LIBRARY if (ROOT / d).is_dir() for p in (ROOT / d).rglob("*.py"))


def _where(path: Path, node: ast.AST) -> str:
    return f"{path.relative_to(ROOT).as_posix()}:{getattr(node, 'lineno', 0)}"


def test_the_library_folders_exist():
    files = _library_files()
    assert {p.relative_to(ROOT).parts[0] for p in files} >= {"kernels", "engine", "viz"}


def test_no_argparse_and_no_print_outside_the_command_line():
    offenders = []
    for path in _library_files():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import) and any(
                a.name.split(".")[0] == "argparse" for a in node.names
            ):
                offenders.append(f"{_where(path, node)}: import argparse")
            elif isinstance(node, ast.ImportFrom) and (node.module or "") == "argparse":
                offenders.append(f"{_where(path, node)}: from argparse import")
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id == "print"
            ):
                offenders.append(f"{_where(path, node)}: print(")
    assert offenders == []
