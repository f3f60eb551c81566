"""The house's import rules (docs/architecture.md, design.md), read from the sources.

- `tvflow.core` (the shared vocabulary) imports nothing of tvflow but itself, and at run
  time nothing but the standard library and numpy;
- the engine and the hardware both import core and never each other;
- the engine imports no rerun, and never the studies (sweeps, tuning) built on it;
- no import circle among the library's modules, counting module-level AND function-level
  (lazy) imports: every ``import``/``from ... import`` statement anywhere in a file.

The import graph is built with `ast`: an edge from each module to every tvflow module it
names (``from pkg import name`` names ``pkg.name`` where that is a module, else ``pkg``).
"""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import tvflow.hardware

ROOT = Path(__file__).resolve().parents[1]
HARDWARE = Path(tvflow.hardware.__file__).parent

PACKAGES = {
    "tvflow": "cli",
    "tvflow.core": "core",
    "tvflow.kernels": "kernels",
    "tvflow.engine": "engine",
    "tvflow.hardware": "hardware",
    "tvflow.viz": "viz",
    "tvflow.studies": "studies",
}
"""The library's packages and their root folders (pyproject's `package-dir`)."""


def _modules() -> dict[str, Path]:
    """Every library module by its dotted name (packages by their __init__)."""
    out: dict[str, Path] = {}
    for pkg, folder in PACKAGES.items():
        base = ROOT / folder
        if not base.is_dir():
            continue
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if pkg == "tvflow" and parts and parts[0] in {"__main__"}:
                continue
            out[".".join([pkg, *parts])] = path
    return out


MODULES = _modules()


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rsplit(".", 1)[0]


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    """(imported tvflow module, line) for every import statement in the file."""
    out = []
    pkg = _package_of(name, path)
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.append((sub if sub in MODULES else mod, node.lineno))
    return [(m, line) for m, line in out if m in MODULES or m.startswith("tvflow.")]


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _offenders(source: str, *forbidden: str) -> list[str]:
    return [
        f"{MODULES[name].relative_to(ROOT)}:{line}: imports {target}"
        for name, edges in GRAPH.items()
        if _in(name, source)
        for target, line in edges
        if any(_in(target, f) for f in forbidden)
    ]


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys; print('\\n'.join(sorted(sys.modules)))"],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    return set(out.split())


def test_the_graph_sees_the_library():
    assert {"tvflow.core", "tvflow.engine._loop", "tvflow.hardware._rig"} <= set(MODULES)
    assert any(_in(t, "tvflow.core") for t, _ in GRAPH["tvflow.engine._loop"])
    assert any(t == "tvflow.engine._results" for t, _ in GRAPH["tvflow.engine._loop"])
    assert "tvflow.engine.calibration._online" in MODULES  # subpackages too


def test_core_imports_nothing_of_tvflow_but_itself():
    bad = [
        f"{name}: imports {t}"
        for name, edges in GRAPH.items()
        if _in(name, "tvflow.core")
        for t, _ in edges
        if not _in(t, "tvflow.core")
    ]
    assert bad == []


def test_core_needs_only_numpy_at_run_time():
    mods = _modules_after("import tvflow.core")
    extra = mods - _modules_after("import numpy")
    third_party = {m.split(".")[0] for m in extra} - set(sys.stdlib_module_names)
    assert third_party <= {"tvflow"}, sorted(third_party)
    assert {m for m in mods if m.startswith("tvflow.")} <= {
        m for m in mods if _in(m, "tvflow.core")
    }


def test_engine_and_hardware_import_core_and_never_each_other():
    for package in ("tvflow.engine", "tvflow.hardware"):
        assert any(_in(t, "tvflow.core") for n, e in GRAPH.items() if _in(n, package) for t, _ in e)
    assert _offenders("tvflow.engine", "tvflow.hardware") == []
    assert _offenders("tvflow.hardware", "tvflow.engine") == []


def test_the_engine_never_imports_studies():
    """Studies (sweeps, tuning) import the engine; the engine, lazily included, never them."""
    assert _offenders("tvflow.engine", "tvflow.studies") == []
    assert not {m for m in _modules_after("import tvflow.engine") if m.startswith("tvflow.studies")}


def test_core_and_kernels_know_no_engine_hardware_or_viz():
    assert _offenders("tvflow.kernels", "tvflow.engine", "tvflow.hardware", "tvflow.viz") == []


def test_engine_imports_neither_rerun_nor_hardware():
    mods = _modules_after("import tvflow.engine")
    assert "rerun" not in mods
    assert not {m for m in mods if m.startswith("tvflow.hardware")}


def test_hardware_and_all_its_modules_import_nothing_from_the_engine():
    names = [f"tvflow.hardware.{m.name}" for m in pkgutil.iter_modules([str(HARDWARE)])]
    mods = _modules_after("\n".join(f"import {n}" for n in ["tvflow.hardware", *names]))
    assert set(names) <= mods  # every module was really imported
    assert not {m for m in mods if m.startswith("tvflow.engine")}


def _cycles() -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, _ in GRAPH.get(v, ()):
            if w not in MODULES:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or any(t == v for t, _ in GRAPH.get(v, ())):
                found.append(sorted(comp))

    for v in sorted(MODULES):
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_among_library_modules():
    """Module-level and function-level imports alike: a lazy import that closes a circle
    still ties the two modules together. (The controller registry names the built-ins as
    "module:Class" strings, imported on lookup like a plug-in, so it imports none of them.)"""
    assert _cycles() == []


def test_the_circle_finder_finds_a_circle(monkeypatch):
    monkeypatch.setitem(GRAPH, "tvflow.core._errors", [("tvflow.core._plant", 1)])
    monkeypatch.setitem(GRAPH, "tvflow.core._plant", [("tvflow.core._errors", 1)])
    assert ["tvflow.core._errors", "tvflow.core._plant"] in _cycles()


def test_cli_benchmarks_and_demos_import_public_names_only():
    """No `from tvflow.<package>._module import ...` in cli/, benchmarks/ or demos/: they
    use each package's `__all__` (a name has one public import path). The package root's
    own modules (`tvflow._cmd_run`: cli/) and relative imports within a folder are theirs."""
    paths = [p for folder in ("cli", "benchmarks", "demos") for p in (ROOT / folder).glob("*.py")]
    assert len(paths) > 20
    offenders = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            else:
                continue
            offenders += [
                f"{path.relative_to(ROOT)}:{node.lineno}: {n}"
                for n in names
                if n.startswith("tvflow.") and any(p.startswith("_") for p in n.split(".")[2:])
            ]
    assert offenders == []
