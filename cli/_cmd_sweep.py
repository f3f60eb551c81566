"""`tvflow sweep SWEEP.toml`: every grid combination for every seed, one Ray task per run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._flags import add_mode


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `tvflow sweep`."""
    parser.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file")
    add_ray_arguments(parser)
    parser.add_argument("--json", metavar="OUT", help="write the rows and the aggregate as JSON")
    parser.add_argument("--csv", metavar="OUT", help="write one line per run as CSV")
    parser.add_argument(
        "--png", metavar="OUT", help="save a plot of the aggregate (needs matplotlib: [plot])"
    )
    add_mode(parser, "override every run's [model] mode")


def add_ray_arguments(parser: argparse.ArgumentParser) -> None:
    """--address, --workers and --threads, shared with `tvflow tune`."""
    parser.add_argument(
        "--address",
        metavar="ADDR",
        default=None,
        help="a running Ray cluster ('auto', HOST:6379 or ray://HOST:10001); "
        "default: start a local Ray for this command",
    )
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        default=None,
        help="runs in parallel (worker processes); default: one per CPU",
    )
    parser.add_argument(
        "--threads",
        type=int,
        metavar="T",
        default=None,
        help="Taichi CPU threads per worker; default: cores / workers (1 on a cluster)",
    )


def check_ray_arguments(args: argparse.Namespace) -> None:
    """Refuse bad --workers/--threads, and say how to get Ray where it is missing."""
    from tvflow.core import count

    for flag in ("workers", "threads"):
        value = getattr(args, flag)
        if value is not None:
            count(f"--{flag}", value, lo=1)
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ValueError(
            "this command needs Ray: pip install 'tvflow[sweep]' (ray[tune] and optuna)"
        ) from None


def check_output(path: str | None, flag: str) -> None:
    """Fail before the run, not after it, when an output file cannot be written."""
    if path is None:
        return
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise ValueError(f"{flag} {path}: the folder {str(parent)!r} does not exist")
    if Path(path).is_dir():
        raise ValueError(f"{flag} {path}: is a folder")


class Progress:
    """Finished, running and left, with an ETA, on standard error."""

    def __init__(self, stream=None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty()
        self.last_finished = -1

    def __call__(self, p) -> None:
        if not self.tty and p.finished == self.last_finished:
            return
        self.last_finished = p.finished
        eta = "?" if p.eta_s is None else f"{p.eta_s:.0f} s"
        errors = f", {p.errors} failed" if p.errors else ""
        line = (
            f"sweep: {p.finished}/{p.total} finished{errors}, {p.running} running, "
            f"{p.left} left, {p.elapsed_s:.0f} s elapsed, ETA {eta}"
        )
        if self.tty:
            print(f"\r{line}\x1b[K", end="", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty and self.last_finished >= 0:
            print(file=self.stream)


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def aggregate_table(aggregate: list[dict]) -> str:
    """The aggregate as an aligned text table, one line per override combination."""
    keys = list(aggregate[0]["overrides"]) if aggregate else []
    stats = [k for k in (aggregate[0] if aggregate else {}) if k != "overrides"]
    header = [*keys, *stats]
    lines = [
        [_cell(e["overrides"].get(k)) for k in keys] + [_cell(e[k]) for k in stats]
        for e in aggregate
    ]
    widths = [max(len(h), *(len(r[i]) for r in lines)) for i, h in enumerate(header)]
    out = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in lines]
    return "\n".join(out)


def write_csv(path: str, rows: list[dict], grid_keys: list[str]) -> None:
    """One line per run: seed, the overrides, the error, then the summary's scalars."""
    import csv

    scalars: list[str] = []
    for row in rows:
        for key, value in row.get("summary", {}).items():
            if not isinstance(value, (list, dict)) and key not in scalars and key != "seed":
                scalars.append(key)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["seed", *grid_keys, "error", *scalars])
        for row in rows:
            s = row.get("summary", {})
            w.writerow(
                [row["seed"]]
                + [json.dumps(row["overrides"].get(k)) for k in grid_keys]
                + [row.get("error", "")]
                + ["" if s.get(k) is None else s.get(k) for k in scalars]
            )


def run(args: argparse.Namespace) -> int:
    """Run the sweep; print the aggregate; write the outputs (also after Ctrl-C)."""
    from tvflow.studies import load_sweep, run_sweep

    check_ray_arguments(args)
    for flag in ("json", "csv", "png"):
        check_output(getattr(args, flag), f"--{flag}")
    if args.png is not None:
        from tvflow.viz import png_available

        if not png_available():
            raise ValueError("--png needs matplotlib: pip install 'tvflow[plot]'")
    spec = load_sweep(args.sweep)
    runs = len(spec.runs())
    print(
        f"sweep {spec.source}: {spec.base.name}, {len(spec.combinations())} combination(s) × "
        f"{len(spec.seeds)} seed(s) = {runs} runs",
        file=sys.stderr,
    )
    progress = Progress()
    try:
        result = run_sweep(
            spec,
            address=args.address,
            workers=args.workers,
            cpu_threads=args.threads,
            mode=args.mode,
            on_progress=progress,
        )
    except ConnectionError as exc:
        progress.close()
        print(f"tvflow sweep: error: {exc}", file=sys.stderr)
        return 1
    progress.close()
    print(aggregate_table(result.aggregate))
    failed = [r for r in result.rows if "error" in r]
    for row in failed:
        print(f"failed: seed {row['seed']} {row['overrides']}: {row['error']}", file=sys.stderr)
    if args.json:
        text = json.dumps(result.to_dict(), indent=1, allow_nan=False)
        Path(args.json).write_text(text + "\n", encoding="utf-8")
    if args.csv:
        write_csv(args.csv, result.rows, list(spec.grid))
    if args.png and result.aggregate:
        from tvflow.viz import png_sweep

        png_sweep(
            Path(args.png), result.aggregate, title=f"{spec.base.name}: {Path(spec.source).name}"
        )
    nodes = len({i.node_id for i in result.info if i is not None})
    print(
        f"{len(result.rows)} of {result.total} runs finished ({len(failed)} failed) on "
        f"{result.workers} worker(s) × {result.cpu_threads} thread(s), {nodes} node(s), "
        f"in {result.wall_s:.1f} s",
        file=sys.stderr,
    )
    if result.interrupted:
        print("the finished rows were kept", file=sys.stderr)
        # main() reports it and exits as for the signal: 130 for Ctrl-C, 128 + n otherwise
        raise result.interruption or KeyboardInterrupt()
    return 0
