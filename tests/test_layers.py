"""Import directions (docs/architecture.md, the house): the engine imports neither rerun nor
the hardware, and the hardware imports nothing from the engine (it satisfies the `Plant`
protocol by shape)."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import tvflow.engine
import tvflow.hardware

HARDWARE = Path(tvflow.hardware.__file__).parent


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys; print('\\n'.join(sorted(sys.modules)))"],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    return set(out.split())


def imported_names(paths) -> list[tuple[str, str]]:
    """("file:line", module) of every import statement in `paths`, lazy ones included;
    a relative module keeps its dots ("..engine"), `import a, b` gives "a,b"."""
    out = []
    for path in paths:
        for node in ast.walk(ast.parse(Path(path).read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                name = ("." * node.level) + (node.module or "")
            elif isinstance(node, ast.Import):
                name = ",".join(a.name for a in node.names)
            else:
                continue
            out.append((f"{Path(path).name}:{node.lineno}", name))
    return out


def test_engine_imports_neither_rerun_nor_hardware():
    mods = _modules_after("import tvflow.engine")
    assert "rerun" not in mods
    assert not {m for m in mods if m.startswith("tvflow.hardware")}


def test_hardware_and_all_its_modules_import_nothing_from_the_engine():
    names = [f"tvflow.hardware.{m.name}" for m in pkgutil.iter_modules([str(HARDWARE)])]
    mods = _modules_after("\n".join(f"import {n}" for n in ["tvflow.hardware", *names]))
    assert set(names) <= mods  # every module was really imported
    assert not {m for m in mods if m.startswith("tvflow.engine")}


def test_no_hardware_source_names_the_engine():
    """Also the lazy imports inside functions, which an import test cannot see."""
    offenders = [
        f"{where}: {name}"
        for where, name in imported_names(sorted(HARDWARE.glob("*.py")))
        if "tvflow.engine" in name or name.startswith("..engine")
    ]
    assert offenders == []


def test_the_engine_never_imports_studies():
    """Studies (sweeps, tuning) import the engine; the engine, lazily included, never them."""
    engine = Path(tvflow.engine.__file__).parent
    offenders = [f"{w}: {n}" for w, n in imported_names(engine.rglob("*.py")) if "studies" in n]
    assert offenders == []
    assert not {m for m in _modules_after("import tvflow.engine") if m.startswith("tvflow.studies")}
