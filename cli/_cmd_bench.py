"""`tvflow bench [--arch cpu|cuda] [--json OUT] [--quick] [--sections ...]`: the kernel
benchmark; `tvflow bench latency --hardware sim|CONFIG [--cycles N | --blink [--blinks N]]
[--json L.json]`: the loop's latency on a running rig, or the blink test's optical
latency (`tvflow._latency`).

The benchmark scripts install with the package (`tvflow.benchmarks`), so this works from
a wheel as well as from a clone; it runs `benchmarks/kernels.py`, the same script as
``python benchmarks/kernels.py``. Without --json the results go where that script puts
them in a clone (`benchmarks/results/kernels-<arch>.json`), and to
``tvflow-bench-<arch>.json`` in the working directory from any other install.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ._flags import add_arch

SECTIONS = ("kernels", "builds", "decisions")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "what",
        nargs="?",
        default="kernels",
        choices=("kernels", "latency"),
        help="kernels (default): the kernel benchmark; latency: the loop's latency, stage "
        "by stage, on a running rig",
    )
    parser.add_argument(
        "--hardware",
        default="sim",
        metavar="sim|CONFIG",
        help="latency: the simulated microscope (default) or a tvflow run config",
    )
    parser.add_argument(
        "--cycles", type=int, default=100, help="latency: cycles measured (default 100)"
    )
    parser.add_argument(
        "--blink",
        action="store_true",
        help="latency: the blink test instead (park the laser spot, time the first frame "
        "that shows it: the true optical latency)",
    )
    parser.add_argument(
        "--blinks", type=int, default=10, help="latency --blink: blinks measured (default 10)"
    )
    add_arch(parser)
    parser.add_argument("--json", default=None, help="where to write the JSON results")
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    parser.add_argument(
        "--sections",
        nargs="+",
        default=list(SECTIONS),
        choices=SECTIONS,
        help="which parts to run (default all)",
    )


def default_json(arch: str) -> Path:
    """benchmarks/results/ in a clone (where it exists), else the working directory."""
    from tvflow.benchmarks import kernels

    results = Path(kernels.__file__).resolve().with_name("results")
    if results.is_dir():
        return results / f"kernels-{arch}.json"
    return Path(f"tvflow-bench-{arch}.json")


def run(args: argparse.Namespace) -> int:
    if args.what == "latency":
        from tvflow import _latency

        return _latency.run(args)
    from tvflow.benchmarks import kernels
    from tvflow.core import output_path

    out = output_path("--json", args.json or default_json(args.arch))
    argv = ["--arch", args.arch, "--json", str(out), "--sections", *args.sections]
    return int(kernels.main(argv + (["--quick"] if args.quick else [])))
