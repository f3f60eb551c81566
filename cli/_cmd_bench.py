"""`tvflow bench`: run the kernel benchmark from the source tree's `benchmarks/` folder."""

from __future__ import annotations

import argparse
import runpy
from pathlib import Path


def _script() -> Path:
    return Path(__file__).resolve().parent.parent / "benchmarks" / "kernels.py"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--json", default=None, help="where to write the JSON results")
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")


def run(args) -> int:
    script = _script()
    if not script.is_file():
        raise FileNotFoundError(
            f"benchmarks live in the source tree ({script} not found); "
            "run from a clone installed with `pip install -e .`"
        )
    argv = ["--arch", args.arch] + (["--json", args.json] if args.json else [])
    argv += ["--quick"] if args.quick else []
    return int(runpy.run_path(str(script))["main"](argv))
