"""What feedback period the loop sustains, and the precision it buys (issues 12 and 18).

The engine's simulated sample (D = 0.01 µm²/s, detection noise 0.02 µm, model = plant,
v = 4) holds 9 (3 × 3) and 25 (5 × 5) beads on a 10 µm grid from the start. Decisions are
charged at their measured wall time on the virtual clock and pipelined (step k+1 is
decided during scan k, by the deadline the loop sets from that scan), with the default
controller (`--method`; best-of-batch gets scan durations T/16 … T and `--candidates`
paths as caps). For every period the table gives the steady RMS distance to the targets
(last `--last` steps), the diffusion floor √(4 D T), the overruns (steps whose check +
max(scan, next decision) exceeded T), the deadline misses (decisions > 10 ms past their
deadline), the median work (candidates or outcomes per decision), the median step
duration and the median full decision time. `--busy N` runs N busy processes meanwhile.

    python benchmarks/periods.py --quick
    python benchmarks/periods.py --json benchmarks/results/periods.json --markdown

Overruns and the shortest sustainable period depend on the machine and its load (the
JSON keeps the 1-minute load average before and after).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import subprocess
import sys
import time

import numpy as np

PERIODS = (1.67, 1.0, 0.5, 0.2, 0.1, 0.05, 0.02)


@contextlib.contextmanager
def busy(count: int):
    """`count` busy processes competing for the CPU while the block runs."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def scenario(
    *,
    count: int,
    period: float,
    steps: int,
    seed: int,
    candidates: int,
    serial: bool,
    method: str | None = None,
):
    from tvflow.engine import scenario_from_dict

    side = round(math.sqrt(count))
    grid = {"rows": side, "cols": side, "spacing": 10.0, "centre": [0.0, 0.0]}
    half = 5.0 * side + 20.0
    controller: dict = {"window": [-half, -half, half, half]}
    if method is not None:  # else the scenario's default controller
        controller["method"] = method
    if method == "best-of-batch":
        controller.update(
            max_candidates=candidates,
            batch=candidates,
            durations=[period * f for f in (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)],
        )
    return scenario_from_dict(
        {
            "seed": seed,
            "flow": {"velocity_factor": 4.0},
            "step": {"duration": period},
            "controller": controller,
            "particles": {"grid": grid},
            "targets": {"grid": grid},
            "run": {
                "max_steps": steps,
                "stop_rms": 0.0,
                "max_stalled_steps": 0,
                "diffusion": 0.01,
                "detection_noise": 0.02,
                "decision_time": "measured",
                "pipeline": not serial,
            },
            "model": {"calibrate": "off"},
        },
        source="periods-benchmark",
    )


def measure(sc, *, seed: int, last: int) -> dict:
    """One run of scenario `sc`: the table's numbers (see the module docstring)."""
    from tvflow.engine import simulate_scenario

    t0 = time.perf_counter()
    r = simulate_scenario(sc, seed=seed)
    wall = time.perf_counter() - t0
    summary = r.to_dict()
    period = float(sc.period)
    hist = np.asarray(r.rms_history[-last:])
    recs = r.records
    return {
        "beads": len(r.final_positions),
        "period_s": period,
        "steady_rms_um": float(np.sqrt(np.mean(hist**2))),
        "floor_um": math.sqrt(4 * 0.01 * period),
        "overruns": int(r.overruns),
        "deadline_misses": int(r.deadline_misses),
        "work_median": summary["work_median"],
        "steps": r.steps,
        "period_median_s": float(np.median([rec.elapsed for rec in recs])),
        "decision_ms_median": float(np.median([rec.decision.decision_ms for rec in recs])),
        "redecisions": r.redecisions,
        "wall_s": wall,
    }


HEADER = (
    f"{'beads':>5} {'period':>7} {'steady':>8} {'floor':>7} {'overruns':>9} {'misses':>7} "
    f"{'work med':>8} {'period med':>10} {'decision med':>12} {'wall':>6}"
)


def line(row: dict) -> str:
    return (
        f"{row['beads']:5d} {row['period_s']:7.3f} {row['steady_rms_um']:8.3f} "
        f"{row['floor_um']:7.3f} {row['overruns']:5d}/{row['steps']:<3d} "
        f"{row['deadline_misses']:7d} {row['work_median'] or 0:8.0f} "
        f"{row['period_median_s']:10.4f} {row['decision_ms_median']:12.1f} {row['wall_s']:6.0f}"
    )


def machine() -> dict:
    return {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--periods", type=float, nargs="+", default=list(PERIODS))
    ap.add_argument("--counts", type=int, nargs="+", default=[9, 25])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--last", type=int, default=150)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--method", default=None, help="controller (default: the scenario default)")
    ap.add_argument("--candidates", type=int, default=8192, help="best-of-batch's cap")
    ap.add_argument("--busy", type=int, default=0, help="busy processes competing meanwhile")
    ap.add_argument("--serial", action="store_true", help="the serial loop instead")
    ap.add_argument("--quick", action="store_true", help="60 steps (last 40), 9 beads")
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", action="store_true", help="print the docs table too")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.last, args.counts = 60, 40, [9]
    load_before = os.getloadavg()[0]
    rows = []
    print(HEADER)
    with busy(args.busy):
        for count in args.counts:
            for period in args.periods:
                sc = scenario(
                    count=count,
                    period=period,
                    steps=args.steps,
                    seed=args.seed,
                    candidates=args.candidates,
                    serial=args.serial,
                    method=args.method,
                )
                row = measure(sc, seed=args.seed, last=args.last)
                rows.append(row)
                print(line(row), flush=True)
    if args.markdown:
        print(
            "\n| beads | period | steady RMS | floor √(4DT) | overruns | deadline misses "
            "| median work |"
        )
        print("|---|---|---|---|---|---|---|")
        for row in rows:
            print(
                f"| {row['beads']} | {row['period_s']:g} s | {row['steady_rms_um']:.3f} µm "
                f"| {row['floor_um']:.3f} µm | {row['overruns']}/{row['steps']} "
                f"| {row['deadline_misses']} | {row['work_median'] or 0:.0f} |"
            )
    if args.json:
        out = {
            **machine(),
            "load_average_1min": [load_before, os.getloadavg()[0]],
            "busy_processes": args.busy,
            "loop": "serial" if args.serial else "pipelined",
            "method": args.method or "default",
            "candidates": args.candidates,
            "steps": args.steps,
            "last": args.last,
            "rows": rows,
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
            fh.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
