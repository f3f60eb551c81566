"""MkDocs hook: lay out the sources as the installed package, for the API reference.

pyproject.toml installs the root folders as one package through setuptools' `package-dir`
(`cli/` is `tvflow`, `engine/` is `tvflow.engine`, ...), so no folder on disk is named
`tvflow` and mkdocstrings' static loader (griffe) cannot find `tvflow.engine`. This hook
builds `build/api-src/tvflow/` from symbolic links, one per file of the package root and
one per subpackage, read from `package-dir` itself (a new root folder needs no change
here), and mkdocs.yml points the python handler's `paths` at `build/api-src`. The
docstrings are read from the sources, statically: nothing is imported.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
TREE = ROOT / "build" / "api-src"


def _link(target: Path, link: Path) -> None:
    try:
        link.symlink_to(target, target_is_directory=target.is_dir())
    except OSError:  # no symlinks (Windows without the privilege): copy
        if target.is_dir():
            shutil.copytree(target, link)
        else:
            shutil.copy2(target, link)


def build_tree(root: Path = ROOT, tree: Path = TREE) -> Path:
    """(Re)build `tree`/<package> from pyproject's package-dir; returns `tree`."""
    config = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    package_dir: dict[str, str] = config["tool"]["setuptools"]["package-dir"]
    (top,) = (name for name in package_dir if "." not in name)
    if tree.exists():
        shutil.rmtree(tree)
    base = tree / top
    base.mkdir(parents=True)
    for path in sorted((root / package_dir[top]).iterdir()):
        if path.suffix == ".py":
            _link(path, base / path.name)
    # Outer packages first; a nested one (tvflow.engine.calibration) usually lies inside
    # its parent's folder and is then already there.
    for name, folder in sorted(package_dir.items(), key=lambda item: item[0].count(".")):
        if name.startswith(top + "."):
            link = base.joinpath(*name.split(".")[1:])
            if not link.exists():
                _link(root / folder, link)
    return tree


def on_startup(**_kwargs) -> None:
    """MkDocs' first event, before the plugins' `on_config` (where mkdocstrings' python
    handler drops search paths that do not exist)."""
    build_tree()
