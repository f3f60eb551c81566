"""Import directions (design.md): the engine imports neither rerun nor the hardware, and the
hardware imports nothing from the engine (it satisfies the `Plant` protocol by shape)."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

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
    offenders = []
    for path in sorted(HARDWARE.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                name = ("." * node.level) + (node.module or "")
            elif isinstance(node, ast.Import):
                name = ",".join(a.name for a in node.names)
            else:
                continue
            if "tvflow.engine" in name or name.startswith("..engine"):
                offenders.append(f"{path.name}:{node.lineno}: {name}")
    assert offenders == []
