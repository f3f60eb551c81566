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


MODULE_MAX_LINES = 500
FUNCTION_MAX_LINES = 80

# Every entry of issue 17 (item 6) is split. Nothing may join this set.
OVER_THE_LIMITS: set[str] = set()
"""Modules ("folder/file.py") and functions ("folder/file.py:name") known to be too long."""


def _sizes() -> dict[str, int]:
    """Lines of every library module, and of every function in it ("path:name")."""
    sizes = {}
    for path in sorted(p for d in (*LIBRARY, "cli") for p in (ROOT / d).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        text = path.read_text(encoding="utf-8")
        sizes[rel] = len(text.splitlines())
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                key = f"{rel}:{node.name}"
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                sizes[key] = max(sizes.get(key, 0), length)
    return sizes


def _over(sizes: dict[str, int]) -> set[str]:
    return {
        key
        for key, n in sizes.items()
        if n > (FUNCTION_MAX_LINES if ":" in key else MODULE_MAX_LINES)
    }


def test_no_new_module_over_500_lines_and_no_new_function_over_80():
    over = _over(_sizes())
    assert over - OVER_THE_LIMITS == set(), "split these (docs/architecture.md, house rules)"


def test_the_size_check_counts_what_it_should():
    over = _over({"a/b.py": 501, "a/b.py:f": 81, "a/c.py": 500, "a/c.py:g": 80})
    assert over == {"a/b.py", "a/b.py:f"}


def _is_enum(node: ast.ClassDef) -> bool:
    names = {b.attr if isinstance(b, ast.Attribute) else getattr(b, "id", "") for b in node.bases}
    return bool(names & {"Enum", "IntEnum", "StrEnum", "Flag", "IntFlag"})


def _is_docstring(node: ast.AST) -> bool:
    return (
        isinstance(node, ast.Expr)
        and isinstance(node.value, ast.Constant)
        and isinstance(node.value.value, str)
    )


def test_every_library_enum_and_member_says_what_it_means():
    """A closed set is an enum, and each member has a one-line docstring (docs/api)."""
    undocumented = []
    for path in sorted(p for d in (*LIBRARY, "cli") for p in (ROOT / d).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.ClassDef) and _is_enum(node)):
                continue
            if not _is_docstring(node.body[0]):
                undocumented.append(f"{_where(path, node)} {node.name}")
            for i, stmt in enumerate(node.body):
                member = (
                    isinstance(stmt, ast.Assign)
                    and isinstance(stmt.targets[0], ast.Name)
                    and stmt.targets[0].id.isupper()
                )
                if member and not (i + 1 < len(node.body) and _is_docstring(node.body[i + 1])):
                    undocumented.append(f"{_where(path, stmt)} {node.name}.{stmt.targets[0].id}")
    assert undocumented == []


def test_engine_and_hardware_export_at_most_50_names():
    """Issue 17: each package's `__all__` holds what users need, 50 names at most."""
    import tvflow.engine
    import tvflow.hardware

    sizes = {m.__name__: len(m.__all__) for m in (tvflow.engine, tvflow.hardware)}
    assert max(sizes.values()) <= 50, sizes
