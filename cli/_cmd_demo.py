"""`tvflow demo NAME [options]` and `tvflow demo --list`: the paper's figures, live in rerun.

Each demo is a script in this folder with a ``main(argv) -> int``; its options (--tiny,
--steps, --seed, --rrd, --spawn, ...) are listed by ``tvflow demo NAME --help``.
"""

from __future__ import annotations

import argparse
import importlib

from tvflow.core import did_you_mean

from ._cli import UsageError

# name -> (module, the paper's figure, one line)
DEMOS: dict[str, tuple[str, str, str]] = {
    "grid3x3-approach": (
        "tvflow.demos.grid3x3_approach",
        "Fig. 2a/c",
        "nine particles approach a dense 3 x 3 grid (simulation; the main demo)",
    ),
    "grid3x3-expansion": (
        "tvflow.demos.grid3x3_expansion",
        "Fig. 2b",
        "the dense 3 x 3 grid expands to a wide one (simulation)",
    ),
    "grid3x3-repulsion": (
        "tvflow.demos.grid3x3_repulsion",
        "Fig. 2e/f",
        "the approach with pair repulsion: no two beads overlap (simulation)",
    ),
    "swap": (
        "tvflow.demos.swap",
        "beyond the paper",
        "two groups of labelled particles swap sides with repulsion on (simulation)",
    ),
    "assemble": (
        "tvflow.demos.assemble",
        "stages",
        "nine beads form a 3 x 3 grid, then a ring, then a line (stages; simulation)",
    ),
    "closed-loop-few": (
        "tvflow.demos.closed_loop_few",
        "Fig. 3",
        "three beads on the simulated microscope with diffusion: precision, action at a distance",
    ),
    "closed-loop-grid": (
        "tvflow.demos.closed_loop_grid",
        "Fig. 4",
        "nine beads into a 3 x 3 grid on the simulated microscope with diffusion",
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", metavar="NAME", help="the demo to run (see --list)")
    parser.add_argument("--list", action="store_true", help="list the demos and exit")
    parser.add_argument(
        "options",
        nargs=argparse.REMAINDER,
        metavar="...",
        help="the demo's own options (tvflow demo NAME --help)",
    )


def print_list() -> None:
    width = max(map(len, DEMOS))
    for name, (_, figure, line) in DEMOS.items():
        print(f"  {name:<{width}}  {figure:<10} {line}")


def run(args: argparse.Namespace) -> int:
    if args.list or not args.name:
        print("tvflow demos (tvflow demo NAME --help for options):")
        print_list()
        return 0 if args.list else 2
    if args.name not in DEMOS:
        hint = did_you_mean(args.name, DEMOS, cutoff=0.5)
        raise UsageError(f"no demo {args.name!r}{hint}; the demos are: {', '.join(DEMOS)}")
    module = importlib.import_module(DEMOS[args.name][0])
    return int(module.main(list(args.options)) or 0)
