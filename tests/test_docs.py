"""The README stays a short front page, and every documentation page is on the site.

The site itself is built by CI (`python -m mkdocs build --strict`, .ci/run), which fails on
any broken link or anchor; these checks are the cheap part of that contract."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _nav_files(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    if isinstance(node, list):
        return [f for item in node for f in _nav_files(item)]
    if isinstance(node, dict):
        return [f for value in node.values() for f in _nav_files(value)]
    return []


def _config() -> dict:
    # mkdocs.yml may hold `!!python/name:` tags; the plain loader is enough for `nav`.
    class Loader(yaml.SafeLoader):
        pass

    Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda *_: None)
    return yaml.load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"), Loader=Loader)


def test_readme_is_short_and_starts_with_the_two_set_up_commands():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 300
    assert lines[0] == "# tvflow"
    fence = lines.index("```bash")
    end = lines.index("```", fence + 1)
    commands = lines[fence + 1 : end]
    assert fence <= 3 and len(commands) == 2
    assert commands[0].startswith("python -m venv .venv") and "tvflow demo" in commands[0]
    assert commands[1].startswith('pip install -e ".[test]"') and "pytest" in commands[1]


def test_every_page_is_in_the_nav_and_every_nav_entry_exists():
    config = _config()
    assert config["theme"]["name"] == "material"
    nav = set(_nav_files(config["nav"]))
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert pages - nav == set(), "pages missing from mkdocs.yml's nav"
    assert nav - pages == set(), "nav entries without a page"


def test_readme_links_point_at_pages_that_exist():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\((docs/[^)#\s]+)", text)
    assert targets, "the README links into the docs"
    missing = [t for t in targets if not (ROOT / t).exists()]
    assert missing == []


def test_the_api_reference_covers_every_library_package():
    text = "\n".join(p.read_text(encoding="utf-8") for p in (DOCS / "api").glob("*.md"))
    documented = set(re.findall(r"^::: (tvflow\.\w+)\s*$", text, flags=re.M))
    packages = {
        f"tvflow.{d.name}"
        for d in ROOT.iterdir()
        if d.name in {"core", "kernels", "engine", "hardware", "studies", "viz"}
        and (d / "__init__.py").exists()
    }
    assert packages <= documented
