"""Options several commands share, each defined once: the kernels' mode and arch, the
JSON summary (and its writer), and one line per step (the flags are contracts: their
spelling stays)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

KERNEL_MODES = ("exact", "table", "map")
"""The kernels' modes (`tvflow.kernels`' `[model] mode`)."""

ARCHES = ("cpu", "cuda")
"""Where the kernels run."""


def add_mode(parser: argparse.ArgumentParser, help: str) -> None:
    """``--mode {exact,table,map}``: overrides a mode (`help` says whose)."""
    parser.add_argument("--mode", choices=KERNEL_MODES, default=None, help=help)


def add_arch(parser: argparse.ArgumentParser, help: str = "where the kernels run (default: cpu)"):
    """``--arch {cpu,cuda}``, default cpu."""
    parser.add_argument("--arch", choices=ARCHES, default="cpu", help=help)


def add_json(parser: argparse.ArgumentParser, what: str) -> None:
    """``--json OUT``: `what` as JSON to OUT ('-' for standard output)."""
    parser.add_argument(
        "--json",
        metavar="OUT",
        default=None,
        help=f"write {what} as JSON to OUT ('-' for standard output)",
    )


def add_frames(parser: argparse.ArgumentParser, help: str) -> None:
    """``--frames RUN.zarr``: a run's camera frames as OME-Zarr (`help` says read or written)."""
    parser.add_argument("--frames", default=None, metavar="RUN.zarr", help=help)


def write_json(target: str | None, data: dict) -> None:
    """`data` as the ``--json`` output: indented, NaN refused; to standard output for
    '-', to the file `target` otherwise, nothing for None."""
    if target is None:
        return
    text = json.dumps(data, indent=2, allow_nan=False)
    if target == "-":
        print(text)
    else:
        Path(target).write_text(text + "\n", encoding="utf-8")


def add_verbose(parser: argparse.ArgumentParser) -> None:
    """``-v/--verbose``: one line per step on standard error."""
    parser.add_argument(
        "-v", "--verbose", action="store_true", help="print one line per step to standard error"
    )
