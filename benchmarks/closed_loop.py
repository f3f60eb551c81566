"""Closed-loop acceptance on the simulated microscope (issue 5).

Everything goes through the rig: rendered camera frames, OpenCV detection, tracking, the
engine's controller, the AOD program, the TRUE flow model (velocity factor 20 % below the
controller's) and Brownian diffusion D = 0.01 µm²/s. The rig is calibrated end to end
first (slide, then parked beam), as a lab would.

1. Convergence: 9 beads from random starts to a 3 × 3 grid (10 µm), RMS < 1 µm, per seed.
2. Steady state: start on the targets, run `--warmup` + `--steps` cycles, and report the
   RMS of the TRUE bead–target distance over the last `--steps` cycles (2-D), against the
   feedback period, for random search (paper) and best-of-batch with the scan duration as
   a decision variable; 9 beads and 1 bead; beside the diffusion floor √(4 D T).

    python benchmarks/closed_loop.py --quick              # small sizes first
    python benchmarks/closed_loop.py --json closed_loop.json

Decision time is charged as `--latency` seconds (default 0: the numbers then show what the
controller achieves, not how fast this CPU is); measured decision times are reported.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np


def scenario_dict(
    *,
    period,
    method,
    count,
    seed,
    candidates,
    starts,
    p,
    durations=True,
    max_steps=200,
    stop_rms=0.0,
    v_model=3.0,
    v_true=2.4,
    window=45.0,
):
    targets = (
        {"grid": {"rows": 3, "cols": 3, "spacing": 10.0, "centre": [0.0, 0.0]}}
        if count == 9
        else {"positions": [[0.0, 0.0]]}
    )
    controller = {
        "method": method,
        "window": [-window, -window, window, window],
        "max_candidates": candidates,
        "batch": min(candidates, 8192),
        "required_improvement": p,
    }
    if method == "best-of-batch" and durations:
        controller["durations"] = [period * f for f in (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)]
    return {
        "seed": seed,
        "flow": {"velocity_factor": v_model},
        "step": {"duration": period},
        "objective": {
            "rms_weight": 0.023,
            "repulsion_weight": 1.0 if count > 1 else 0.0,
            "critical_distance": 8.8,
        },
        "controller": controller,
        "particles": starts,
        "targets": targets,
        "run": {
            "max_steps": max_steps,
            "stop_rms": stop_rms,
            "max_stalled_steps": 0,
            "diffusion": 0.01,
            "true_velocity_factor": v_true,
        },
        "model": {"mode": "map"},
    }


def run_rig(data, *, latency, shape, calibration_cache):
    from dataclasses import replace

    from tvflow._rig_setup import sim_rig
    from tvflow.engine import MemorySink, Runner, loop_setup, scenario_from_dict
    from tvflow.hardware import Detector, RigPlant, RigSettings, calibrate_sim, hardware_config

    scenario = scenario_from_dict(data, source="<closed_loop>", name="closed_loop")
    hw = hardware_config({"sim": {"shape": list(shape)}})
    parts = loop_setup(scenario)
    scope = sim_rig(scenario, hw, parts)
    key = tuple(shape)
    if key not in calibration_cache:
        calibration_cache[key] = calibrate_sim(
            scope, slide_count=7, slide_spacing=15.0, drive_span=5.5, drive_count=5
        )
    cal = calibration_cache[key]
    scope.scanner.calibration = cal
    sink = MemorySink()
    plant = RigPlant(
        scope.camera,
        scope.scanner,
        bead_count=len(parts.targets),
        settings=RigSettings(period=scenario.period),
        detector=Detector(cal),
        flow=scenario.flow,
        clock=scope.clock,
        truth=lambda: scope.positions,
    )
    params = replace(scenario.run, decision_time="measured" if latency is None else latency)
    runner = Runner(plant, parts.controller, parts.targets, params=params, sinks=[sink])
    summary = runner.run()
    scope.close()
    return summary, sink.records


def _rms_to_targets(positions, data) -> float:
    """RMS of `positions` to the scenario's targets, optimally assigned [µm]."""
    from tvflow.engine import assign, layout_positions, rms_distance, scenario_from_dict

    targets = layout_positions(scenario_from_dict(data).targets, np.random.default_rng(0))
    return float(rms_distance(positions, targets[assign(positions, targets)]))


def converge(args, cache):
    rows = []
    for seed in range(args.seeds):
        data = scenario_dict(
            period=1.67,
            method="best-of-batch",
            count=9,
            seed=seed,
            candidates=args.candidates,
            p=0.05,
            starts={"random": {"count": 9, "window": [-30, -30, 30, 30], "min_distance": 6.0}},
            max_steps=args.converge_steps,
            stop_rms=1.0,
        )
        t0 = time.perf_counter()
        s, _ = run_rig(data, latency=args.latency, shape=args.shape, calibration_cache=cache)
        summary = s.to_dict()
        rows.append(
            {
                "seed": seed,
                "converged": s.converged,
                "steps": s.steps,
                "final_rms_um": _rms_to_targets(s.final_observed, data),
                "final_true_rms_um": s.final_rms,
                "decision_ms_median": summary["decision_ms_median"],
                "wall_s": time.perf_counter() - t0,
            }
        )
        r = rows[-1]
        print(
            f"converge seed {seed}: {'yes' if r['converged'] else 'NO '} in {r['steps']:3d} "
            f"steps, true RMS {r['final_true_rms_um']:.3f} µm, decision "
            f"{r['decision_ms_median']:.0f} ms, {r['wall_s']:.0f} s",
            flush=True,
        )
    return rows


def steady(args, cache):
    rows = []
    for count in args.counts:
        for period in args.periods:
            for method in ("random-search", "best-of-batch"):
                if count == 9:
                    from tvflow.hardware import grid as _grid

                    start = {"positions": _grid(3, 10.0).tolist()}
                else:
                    start = {"positions": [[0.0, 0.0]]}
                data = scenario_dict(
                    period=period,
                    method=method,
                    count=count,
                    seed=args.seed,
                    candidates=args.candidates,
                    starts=start,
                    p=args.p,
                    max_steps=args.warmup + args.steps,
                )
                t0 = time.perf_counter()
                _, recs = run_rig(
                    data, latency=args.latency, shape=args.shape, calibration_cache=cache
                )
                last = recs[-args.steps :]
                d2 = [
                    np.sum((r.true_positions[:, None] - r.targets[None]) ** 2, axis=2) for r in last
                ]
                from scipy.optimize import linear_sum_assignment

                per_step = []
                for m in d2:
                    i, j = linear_sum_assignment(m)
                    per_step.append(m[i, j].mean())
                rms = float(np.sqrt(np.mean(per_step)))
                floor = math.sqrt(4 * 0.01 * period)
                rows.append(
                    {
                        "beads": count,
                        "period_s": period,
                        "method": method,
                        "rms_um": rms,
                        "floor_um": floor,
                        "ratio": rms / floor,
                        "stalled_fraction": sum(not r.applied for r in last) / len(last),
                        "mean_duration_s": float(
                            np.mean([r.decision.duration if r.applied else 0.0 for r in last])
                        ),
                        "decision_ms_median": float(np.median([r.decision_ms for r in last])),
                        "wall_s": time.perf_counter() - t0,
                    }
                )
                r = rows[-1]
                print(
                    f"steady {count} bead(s) T={period:.2f} s {method:13s}: RMS "
                    f"{rms:.3f} µm (floor {floor:.3f}, ×{r['ratio']:.2f}), stalled "
                    f"{100 * r['stalled_fraction']:.0f} %, mean scan "
                    f"{r['mean_duration_s']:.3f} s, decision {r['decision_ms_median']:.0f} ms, "
                    f"{r['wall_s']:.0f} s",
                    flush=True,
                )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1, help="seed of the steady-state runs")
    ap.add_argument("--candidates", type=int, default=100_000)
    ap.add_argument("--p", type=float, default=0.1, help="random search's required improvement")
    ap.add_argument("--periods", type=float, nargs="+", default=[1.67, 0.5, 0.2])
    ap.add_argument("--counts", type=int, nargs="+", default=[9, 1])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--converge-steps", type=int, default=300)
    ap.add_argument("--latency", type=float, default=0.0)
    ap.add_argument("--shape", type=int, nargs=2, default=[768, 768])
    ap.add_argument("--skip-converge", action="store_true")
    ap.add_argument("--skip-steady", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.candidates, args.steps, args.warmup = 2, 2000, 10, 3
        args.periods, args.counts, args.converge_steps = [0.5], [9], 60
    cache: dict = {}
    out: dict[str, Any] = {"settings": {k: v for k, v in vars(args).items() if k != "json"}}
    if not args.skip_converge:
        out["convergence"] = converge(args, cache)
        ok = sum(r["converged"] for r in out["convergence"])
        print(f"convergence: {ok}/{len(out['convergence'])} seeds below 1 µm")
    if not args.skip_steady:
        out["steady_state"] = steady(args, cache)
        print("\n| beads | period | method | RMS (µm) | floor (µm) | ×floor | stalled |")
        print("|---|---|---|---|---|---|---|")
        for r in out["steady_state"]:
            print(
                f"| {r['beads']} | {r['period_s']:.2f} s | {r['method']} | {r['rms_um']:.3f} | "
                f"{r['floor_um']:.3f} | {r['ratio']:.2f} | {100 * r['stalled_fraction']:.0f} % |"
            )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
