"""Latency compensation's bar (issue 18, item 5): steady RMS with old frames.

The engine's simulated sample (D = 0.01 µm²/s, detection noise 0.02 µm, model = plant,
v = 4) holds 9 (3 × 3) beads on a 10 µm grid from the start, at T = 0.2 s, pipelined,
with the default controller and decisions charged 0 s (so that a seed reproduces a run
exactly, whatever the machine's load). Each frame shows the beads where they were
`latency` earlier (`[run] latency`): at 0.1 s, mid-scan of the step before. The loop
carries the positions forward through the rest of that scan with the controller's model.
The bar: the steady RMS (last `--last` of `--steps` steps) with latency 0.1 s is within
1.25× of the same run with latency 0 (same seed). `--uncompensated` also runs the
sample's old frames with compensation off (the controller decides on the old positions),
for comparison.

    python benchmarks/latency_compensation.py
    python benchmarks/latency_compensation.py --seeds 1 2 3 --json benchmarks/results/latency.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np

try:
    from benchmarks import periods
except ImportError:  # run as a script from the repository root
    import periods  # type: ignore[no-redef]


def scenario(*, latency: float, period: float, steps: int, seed: int, count: int):
    """The periods benchmark's scenario (`benchmarks/periods.py`), charged 0 s a decision,
    pipelined, with frames `latency` old."""
    from dataclasses import replace

    sc = periods.scenario(
        count=count, period=period, steps=steps, seed=seed, candidates=8192, serial=False
    )
    run = replace(sc.run, decision_time=0.0, pipeline=True, latency=latency)
    return replace(sc, run=run)


def steady(sc, *, last: int, compensate: bool = True) -> dict:
    """One run: the steady RMS over the last `last` steps, and the run's facts."""
    from tvflow.engine import Runner, loop_setup, simulated_sample

    setup = loop_setup(sc)
    runner = Runner(
        simulated_sample(sc, setup),
        setup.controller,
        setup.targets,
        params=sc.run,
        pipeline=setup.pipeline,
        seed=setup.seed,
    )
    if not compensate:
        runner.latency.acted = lambda *a, **k: None  # type: ignore[method-assign]
    t0 = time.perf_counter()
    r = runner.run()
    hist = np.asarray(r.rms_history[-last:])
    return {
        "latency_s": r.latency,
        "compensated": compensate,
        "steady_rms_um": float(np.sqrt(np.mean(hist**2))),
        "steps": r.steps,
        "stalled_steps": r.stalled_steps,
        "latency_compensated_steps": r.latency_compensated,
        "wall_s": time.perf_counter() - t0,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--period", type=float, default=0.2)
    ap.add_argument("--latency", type=float, default=0.1)
    ap.add_argument("--count", type=int, default=9)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--last", type=int, default=150)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--uncompensated", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    floor = math.sqrt(4 * 0.01 * args.period)
    print(f"floor sqrt(4DT) = {floor:.3f} um; bar: ratio <= 1.25")
    for seed in args.seeds:
        kw = {"period": args.period, "steps": args.steps, "seed": seed, "count": args.count}
        base = steady(scenario(latency=0.0, **kw), last=args.last)
        old = steady(scenario(latency=args.latency, **kw), last=args.last)
        row = {"seed": seed, "baseline": base, "latency": old}
        row["ratio"] = old["steady_rms_um"] / base["steady_rms_um"]
        if args.uncompensated:
            raw = steady(scenario(latency=args.latency, **kw), last=args.last, compensate=False)
            row["uncompensated"] = raw
            row["ratio_uncompensated"] = raw["steady_rms_um"] / base["steady_rms_um"]
        rows.append(row)
        extra = (
            f"  uncompensated {row['uncompensated']['steady_rms_um']:.4f} um "
            f"({row['ratio_uncompensated']:.3f}x)"
            if args.uncompensated
            else ""
        )
        print(
            f"seed {seed}: latency 0 {base['steady_rms_um']:.4f} um, latency "
            f"{args.latency:g} {old['steady_rms_um']:.4f} um, ratio {row['ratio']:.3f}{extra}"
            f"  (wall {base['wall_s']:.0f} + {old['wall_s']:.0f} s)",
            flush=True,
        )
    if args.json:
        out = {
            "period_s": args.period,
            "latency_s": args.latency,
            "beads": args.count,
            "steps": args.steps,
            "last": args.last,
            "floor_um": floor,
            "load_average_1min": os.getloadavg()[0],
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "rows": rows,
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
