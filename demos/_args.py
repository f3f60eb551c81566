"""The command line every demo shares: size, seed, kernels, and where the recording goes."""

from __future__ import annotations

import argparse

from tvflow._rerun_args import add_rerun_args


def demo_parser(name: str, description: str, *, steps: int | None) -> argparse.ArgumentParser:
    """An `ArgumentParser` for `tvflow demo NAME`.

    Args:
        name: the demo's name (also the default recording name).
        description: one paragraph shown by ``--help``.
        steps: the default step budget; None: the scenario's.
    """
    p = argparse.ArgumentParser(prog=f"tvflow demo {name}", description=description)
    size = p.add_argument_group("size")
    size.add_argument(
        "--tiny",
        action="store_true",
        help="a few steps with a small search (CI smoke test, seconds on a CPU)",
    )
    size.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"step budget (default {steps if steps else 'the scenario max_steps'})",
    )
    size.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    kern = p.add_argument_group("kernels")
    kern.add_argument(
        "--mode",
        choices=("exact", "table", "map"),
        default=None,
        help="trajectory kernels (default map: the whole step tabulated once, cached on "
        "disk; table with --tiny)",
    )
    kern.add_argument("--arch", choices=("cpu", "cuda"), default="cpu", help="Taichi arch")
    out = p.add_argument_group("plots")
    out.add_argument(
        "--png-dir",
        default=None,
        help="write the demo's plots as PNG here (needs matplotlib: pip install -e .[plot]); "
        "default: beside the .rrd, else the working directory",
    )
    out.add_argument("--no-png", action="store_true", help="write no PNG plots")
    add_rerun_args(p)
    p.set_defaults(default_steps=steps, demo_name=name)
    return p


def step_budget(args: argparse.Namespace, *, tiny: int, default: int) -> int:
    """--steps if given, else `tiny` with --tiny, else the demo's default (or `default`)."""
    if args.steps is not None:
        if args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
        return args.steps
    if args.tiny:
        return tiny
    return args.default_steps or default


def kernel_mode(args: argparse.Namespace) -> str:
    """--mode if given; "table" with --tiny (no step-map build); else "map"."""
    return args.mode or ("table" if args.tiny else "map")
