"""Online calibration and pipelined decisions: the acceptance bars of issue 12.

All on the engine's simulated sample: D = 0.01 µm²/s, detection noise 0.02 µm, 9 beads
from random starts (±30 µm) to a 3 × 3 grid (10 µm), the default controller, step maps.

1. v is estimated, not guessed: model v = 4, true v ∈ {2, 8} (and `--extra-v`): the
   estimate after 30 steps (within 5 %), and the steady RMS (last 200 of 300 steps)
   against the run whose model is told the true v (within 15 %).
2. Calibration does no harm: matched model, online against off (steady RMS ≤ +10 %).
3. The pipeline keeps its period: T = 0.2 s, decisions charged at their measured wall
   time, pipelined: overruns (≤ 1 %) and the steady RMS (≤ 0.13 µm; floor 0.089 µm),
   beside the serial loop.
4. Offline calibration: a run with true v = 6 (model 4, calibration off), fitted
   afterwards from its records (what `tvflow replay RUN.jsonl --calibrate` does):
   6 ± 0.3.

    python benchmarks/calibration.py --quick          # fewer steps, one seed
    python benchmarks/calibration.py --json benchmarks/results/calibration.json

Timings (and so overruns) depend on the machine and its load: say which.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time

import numpy as np

BASE = {
    "flow": {"velocity_factor": 4.0},
    "step": {"duration": 1.67},
    "particles": {
        "random": {"count": 9, "window": [-30.0, -30.0, 30.0, 30.0], "min_distance": 6.0}
    },
    "targets": {"grid": {"rows": 3, "cols": 3, "spacing": 10.0, "centre": [0.0, 0.0]}},
    "run": {
        "stop_rms": 0.0,
        "max_stalled_steps": 0,
        "diffusion": 0.01,
        "detection_noise": 0.02,
    },
}


_SETTINGS = {"candidates": 20000}
"""Paths per decision of the best-of-batch controller (`--candidates`)."""


def scenario(
    *,
    seed,
    steps,
    v_model,
    v_true,
    calibrate,
    period=1.67,
    decision_time=0.0,
    pipeline=None,
    count=9,
    start="random",
    controller="default",
):
    """A scenario dict of the benchmark, validated.

    start: "random" (±30 µm, converge then hold) or "targets" (hold from the start).
    controller: "default" (no [controller] table: whatever the default is) or
        "best-of-batch" (20000 paths × durations T/16 … T in a ±45 µm window, as
        benchmarks/closed_loop.py).
    """
    from tvflow.engine import scenario_from_dict

    d = json.loads(json.dumps(BASE))
    if controller == "best-of-batch":
        d["controller"] = {
            "method": "best-of-batch",
            "window": [-45.0, -45.0, 45.0, 45.0],
            "max_candidates": _SETTINGS["candidates"],
            "batch": _SETTINGS["candidates"],
            "durations": [period * f for f in (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)],
        }
    elif controller != "default":
        raise ValueError(f"controller must be 'default' or 'best-of-batch', got {controller!r}")
    d["seed"] = seed
    d["flow"]["velocity_factor"] = v_model
    d["step"]["duration"] = period
    d["run"].update(max_steps=steps, true_velocity_factor=v_true, decision_time=decision_time)
    if pipeline is not None:
        d["run"]["pipeline"] = pipeline
    if count != 9:
        side = round(math.sqrt(count))
        d["particles"]["random"]["count"] = side * side
        d["particles"]["random"]["window"] = [-40.0, -40.0, 40.0, 40.0]
        d["targets"]["grid"].update(rows=side, cols=side)
    if start == "targets":
        d["particles"] = d["targets"]
    d["model"] = {"calibrate": calibrate}
    return scenario_from_dict(d, source="calibration-benchmark")


def steady_rms(result, last: int) -> float:
    r = np.asarray(result.rms_history[-last:], dtype=np.float64)
    return float(np.sqrt(np.mean(r**2)))


def run(sc, *, seed):
    from tvflow.engine import simulate_scenario

    t0 = time.perf_counter()
    r = simulate_scenario(sc, seed=seed)
    return r, time.perf_counter() - t0


def bar_estimate(args, out):
    print("\n1. v is estimated, not guessed (model v = 4)")
    print(
        f"{'true v':>7} {'seed':>4} {'v@30':>8} {'err':>7} {'sd':>6} {'steady':>8} "
        f"{'told v':>8} {'ratio':>6} {'wall':>6}"
    )
    rows = []
    for v_true in [2.0, 8.0, *args.extra_v]:
        for seed in args.seeds:
            online, w1 = run(
                scenario(
                    seed=seed,
                    steps=args.steps,
                    v_model=4.0,
                    v_true=v_true,
                    calibrate="online",
                    controller=args.controller,
                ),
                seed=seed,
            )
            told, w2 = run(
                scenario(
                    seed=seed,
                    steps=args.steps,
                    v_model=v_true,
                    v_true=v_true,
                    calibrate="off",
                    controller=args.controller,
                ),
                seed=seed,
            )
            k = min(30, len(online.records)) - 1
            v30 = online.records[k].velocity_factor
            a, b = steady_rms(online, args.last), steady_rms(told, args.last)
            row = {
                "v_true": v_true,
                "seed": seed,
                "v_at_30": v30,
                "v_at_30_error": abs(v30 - v_true) / v_true,
                "v_final": online.velocity_factor_final,
                "v_final_sd": online.velocity_factor_sd_final,
                "steady_rms_um": a,
                "steady_rms_told_um": b,
                "ratio": a / b,
                "wall_s": w1 + w2,
            }
            rows.append(row)
            print(
                f"{v_true:7.2f} {seed:4d} {v30:8.3f} {100 * row['v_at_30_error']:6.2f}% "
                f"{online.records[k].velocity_factor_sd:6.3f} {a:8.3f} {b:8.3f} "
                f"{a / b:6.3f} {w1 + w2:6.0f}",
                flush=True,
            )
    out["estimate"] = rows


def bar_no_harm(args, out):
    print("\n2. Calibration does no harm (matched model v = 4)")
    print(f"{'seed':>4} {'online':>8} {'off':>8} {'ratio':>6} {'v final':>8}")
    rows = []
    for seed in args.seeds:
        online, _ = run(
            scenario(
                seed=seed,
                steps=args.steps,
                v_model=4.0,
                v_true=4.0,
                calibrate="online",
                controller=args.controller,
            ),
            seed=seed,
        )
        off, _ = run(
            scenario(
                seed=seed,
                steps=args.steps,
                v_model=4.0,
                v_true=4.0,
                calibrate="off",
                controller=args.controller,
            ),
            seed=seed,
        )
        a, b = steady_rms(online, args.last), steady_rms(off, args.last)
        rows.append(
            {
                "seed": seed,
                "steady_rms_online_um": a,
                "steady_rms_off_um": b,
                "ratio": a / b,
                "v_final": online.velocity_factor_final,
            }
        )
        print(
            f"{seed:4d} {a:8.3f} {b:8.3f} {a / b:6.3f} {online.velocity_factor_final:8.3f}",
            flush=True,
        )
    out["no_harm"] = rows


def bar_pipeline(args, out):
    print("\n3. The pipeline keeps its period (T = 0.2 s, measured decision time)")
    print(
        f"{'loop':>10} {'seed':>4} {'overruns':>9} {'period med':>10} {'steady':>8} "
        f"{'floor':>6} {'redecide':>8} {'decision med':>12}"
    )
    rows = []
    floor = math.sqrt(4 * 0.01 * 0.2)
    for seed in args.seeds:
        for pipeline in (True, False):
            sc = scenario(
                seed=seed,
                steps=args.steps,
                v_model=4.0,
                v_true=4.0,
                calibrate="off",
                period=0.2,
                decision_time="measured",
                pipeline=pipeline,
                start="targets",
                controller=args.controller,
            )
            r, wall = run(sc, seed=seed)
            over = sum(rec.overrun for rec in r.records)
            med = float(np.median([rec.elapsed for rec in r.records]))
            dec = float(np.median([rec.decision.decision_ms for rec in r.records]))
            s = steady_rms(r, args.last)
            name = "pipelined" if pipeline else "serial"
            rows.append(
                {
                    "loop": name,
                    "seed": seed,
                    "overruns": over,
                    "steps": r.steps,
                    "overrun_fraction": over / max(r.steps, 1),
                    "period_median_s": med,
                    "steady_rms_um": s,
                    "floor_um": floor,
                    "redecisions": r.redecisions,
                    "decision_ms_median": dec,
                    "wall_s": wall,
                }
            )
            print(
                f"{name:>10} {seed:4d} {over:5d}/{r.steps:<3d} {med:10.4f} {s:8.3f} "
                f"{floor:6.3f} {r.redecisions:8d} {dec:12.1f}",
                flush=True,
            )
    out["pipeline"] = rows


def bar_offline(args, out):
    from tvflow.engine import flow_model
    from tvflow.engine.calibration import fit_velocity_factor, steps_from_records
    from tvflow.kernels import FlowParams

    print("\n4. Offline calibration (true v = 6, model 4, calibration off)")
    rows = []
    for seed in args.seeds:
        r, _ = run(
            scenario(
                seed=seed,
                steps=min(args.steps, 100),
                v_model=4.0,
                v_true=6.0,
                calibrate="off",
                controller=args.controller,
            ),
            seed=seed,
        )
        recs = [
            *r.records,
            {"observed_um": r.final_observed if hasattr(r, "final_observed") else None},
        ]
        fit = fit_velocity_factor(
            steps_from_records(recs), flow_model(FlowParams(velocity_factor=4.0), mode="table")
        )
        rows.append({"seed": seed, **fit.to_dict()})
        print(
            f"seed {seed}: v = {fit.velocity_factor:.3f} ± {fit.sd:.3f} "
            f"({fit.steps_used} steps, residual {fit.residual_rms_um:.3f} µm)",
            flush=True,
        )
    out["offline"] = rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--last", type=int, default=200, help="steady state: the last N steps")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--extra-v", type=float, nargs="*", default=[], help="more true v")
    ap.add_argument("--bars", default="1234", help="which bars to run, e.g. 13")
    ap.add_argument("--quick", action="store_true", help="60 steps (last 30), one seed")
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--controller",
        choices=("default", "best-of-batch"),
        default="default",
        help="the scenario's default controller, or best-of-batch with durations",
    )
    ap.add_argument("--candidates", type=int, default=20000, help="best-of-batch paths")
    args = ap.parse_args(argv)
    _SETTINGS["candidates"] = args.candidates
    if args.quick:
        args.steps, args.last, args.seeds = 60, 30, args.seeds[:1]
    out = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "python": sys.version.split()[0],
        "steps": args.steps,
        "last": args.last,
    }
    for key, fn in (
        ("1", bar_estimate),
        ("2", bar_no_harm),
        ("3", bar_pipeline),
        ("4", bar_offline),
    ):
        if key in args.bars:
            fn(args, out)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
            fh.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
