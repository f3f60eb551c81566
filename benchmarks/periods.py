"""What feedback period the loop sustains, and the precision it buys (issue 12, item 4).

The engine's simulated sample (D = 0.01 µm²/s, detection noise 0.02 µm, model = plant,
v = 4) holds 9 (3 × 3) and 25 (5 × 5) beads on a 10 µm grid from the start. Decisions are
charged at their measured wall time on the virtual clock and pipelined (step k+1 is
decided during scan k); the scan durations are T/16 … T (capped by the pipeline's check
reserve), best-of-batch over `--candidates` paths. For every period the table gives the
steady RMS distance to the targets (last `--last` steps), the diffusion floor √(4 D T),
the overruns (steps whose check + max(scan, next decision) exceeded T), the median step
duration and the median full decision time.

    python benchmarks/periods.py --quick
    python benchmarks/periods.py --json benchmarks/results/periods.json --markdown

Overruns and the shortest sustainable period depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time

import numpy as np

PERIODS = (1.67, 1.0, 0.5, 0.2, 0.1)


def scenario(*, count: int, period: float, steps: int, seed: int, candidates: int, serial: bool):
    from tvflow.engine import scenario_from_dict

    side = round(math.sqrt(count))
    grid = {"rows": side, "cols": side, "spacing": 10.0, "centre": [0.0, 0.0]}
    half = 5.0 * side + 20.0
    return scenario_from_dict(
        {
            "seed": seed,
            "flow": {"velocity_factor": 4.0},
            "step": {"duration": period},
            "controller": {
                "method": "best-of-batch",
                "window": [-half, -half, half, half],
                "max_candidates": candidates,
                "batch": candidates,
                "durations": [period * f for f in (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)],
            },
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--periods", type=float, nargs="+", default=list(PERIODS))
    ap.add_argument("--counts", type=int, nargs="+", default=[9, 25])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--last", type=int, default=150)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--candidates", type=int, default=8192)
    ap.add_argument("--serial", action="store_true", help="the serial loop instead")
    ap.add_argument("--quick", action="store_true", help="60 steps (last 40), 9 beads")
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", action="store_true", help="print the README table too")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.last, args.counts = 60, 40, [9]
    from tvflow.engine import simulate_scenario

    rows = []
    print(
        f"{'beads':>5} {'period':>7} {'steady':>8} {'floor':>7} {'overruns':>9} "
        f"{'period med':>10} {'decision med':>12} {'wall':>6}"
    )
    for count in args.counts:
        for period in args.periods:
            sc = scenario(
                count=count,
                period=period,
                steps=args.steps,
                seed=args.seed,
                candidates=args.candidates,
                serial=args.serial,
            )
            t0 = time.perf_counter()
            r = simulate_scenario(sc, seed=args.seed)
            wall = time.perf_counter() - t0
            hist = np.asarray(r.rms_history[-args.last :])
            steady = float(np.sqrt(np.mean(hist**2)))
            floor = math.sqrt(4 * 0.01 * period)
            over = sum(rec.overrun for rec in r.records)
            med = float(np.median([rec.elapsed for rec in r.records]))
            dec = float(np.median([rec.decision.decision_ms for rec in r.records]))
            row = {
                "beads": count,
                "period_s": period,
                "steady_rms_um": steady,
                "floor_um": floor,
                "overruns": over,
                "steps": r.steps,
                "period_median_s": med,
                "decision_ms_median": dec,
                "redecisions": r.redecisions,
                "wall_s": wall,
            }
            rows.append(row)
            print(
                f"{count:5d} {period:7.3f} {steady:8.3f} {floor:7.3f} {over:5d}/{r.steps:<3d} "
                f"{med:10.4f} {dec:12.1f} {wall:6.0f}",
                flush=True,
            )
    if args.markdown:
        print("\n| beads | period | steady RMS | floor √(4DT) | overruns | median step |")
        print("|---|---|---|---|---|---|")
        for row in rows:
            print(
                f"| {row['beads']} | {row['period_s']:g} s | {row['steady_rms_um']:.3f} µm "
                f"| {row['floor_um']:.3f} µm | {row['overruns']}/{row['steps']} "
                f"| {row['period_median_s']:.3f} s |"
            )
    if args.json:
        out = {
            "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            "python": sys.version.split()[0],
            "loop": "serial" if args.serial else "pipelined",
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
