"""The faithful sample (issue 19): excluded volume's cost and the bars it re-checks.

1. cost: one plant step (3340 scans, v = 4, frames every 104 scans) of 100 beads on the
   engine's `SimulatedSample`, with contacts and without, in the same run (median of
   `--repeats`); a sparse 10 × 10 grid (12 µm) over the path, a dense one (3.4 µm,
   contacts everywhere), a touching one (3.0 µm) and two lines pushed head-on.
2. bars, with `excluded_volume` on (the default) and, beside it, off (points), on the
   cases of benchmarks/controllers.py and the default controller: the 10 × 10 grid
   approach without repulsion and the paper's 3 × 3 (closest pair ≥ 2.97 µm, converged);
   the 3 × 3 with `max_temperature_rise = 1.0` (3 seeds, ≤ 500 steps, hottest ≤ 1 K);
   precision, 9 and 25 beads (1.67 s, plant 20 % slower; steady RMS ≤ 0.30 / 0.40 µm).
   Decisions are charged 0 s (`[run] decision_time`, the default), so every row is
   deterministic under its seed and valid under any load; `verdicts` says per bar
   whether each run meets it.

    python benchmarks/sample.py --cost                    # seconds
    python benchmarks/sample.py --bars grid3x3 grid10x10  # minutes each
    python benchmarks/sample.py --cost --bars --json benchmarks/results/sample.json
    python benchmarks/sample.py --bars --excluded-volume on   # hard spheres only
    python benchmarks/sample.py --bars grid3x3-temperature-1K --model-contacts  # item 2

Timings depend on the machine and its load (recorded with the results).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BAR_CASES = {
    "grid10x10": [1],
    "grid3x3": [1],
    "grid3x3-temperature-1K": [1, 2, 3],
    "precision-9": [1, 2, 3],
    "precision-25": [1],
}


def cost(repeats: int) -> list[dict]:
    """Plant-step time with contacts over without, 100 beads, same run."""
    from tvflow.engine import PlantParams, SimulatedSample, flow_model
    from tvflow.kernels import FlowParams

    model = flow_model(FlowParams(velocity_factor=4.0), mode="table")
    rows = []
    for name, start, path in _cost_cases():
        times: dict[bool, list[float]] = {True: [], False: []}
        for _ in range(repeats + 1):  # the first round compiles
            for ev in (False, True):
                s = SimulatedSample(
                    model, start, period=1.67, rng=0, params=PlantParams(excluded_volume=ev)
                )
                t0 = time.perf_counter()
                out = s.advance(path, scan_count=3340, duration=1.67)
                times[ev].append(time.perf_counter() - t0)
                if ev:
                    closest = out.min_pair_distance
        on = statistics.median(times[True][1:]) * 1e3
        off = statistics.median(times[False][1:]) * 1e3
        rows.append(
            {
                "case": name,
                "with_contacts_ms": on,
                "without_ms": off,
                "ratio": on / off,
                "closest_pair_um": closest,
                "meets_bar": on / off <= 1.5,
            }
        )
        print(f"cost {name:12s} contacts {on:8.1f} ms  points {off:8.1f} ms  ratio {on / off:5.2f}")
    return rows


def _cost_cases() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, 100 start positions [µm], path) of the cost cases: 10 × 10 grids over the
    path at 12 µm (no contact), 3.4 µm (0.4 µm gaps) and 3.0 µm (touching), and two
    lines of 50 beads on the path's axis, 10 µm apart, pushed into each other (head-on)."""
    cases = []
    path = np.array([0.0, 0.0, 0.3])
    for name, spacing in (("sparse-12um", 12.0), ("dense-3.4um", 3.4), ("touching-3.0um", 3.0)):
        k = (np.arange(10) - 4.5) * spacing
        cases.append((name, np.stack(np.meshgrid(k, k), axis=-1).reshape(-1, 2), path))
    x = np.concatenate([np.arange(50) * 3.2 - 160.0, np.arange(50) * 3.2 + 10.0])
    lines = np.stack([x, np.full(100, 0.05)], axis=1)
    cases.append(("head-on-lines", lines, np.zeros(3)))
    return cases


def bars(
    names: list[str], max_steps: int, modes=(True, False), seeds=None, *, model_contacts=False
) -> list[dict]:
    from tvflow.benchmarks.controllers import cases, run_case

    table = cases(max_steps)
    rows = []
    for name in names:
        for ev in modes:
            data = json.loads(json.dumps(table[name]))
            data.setdefault("run", {})["excluded_volume"] = ev
            if model_contacts and ev:  # the controller models what the plant has
                data.setdefault("model", {})["contacts"] = True
            if name.startswith("grid3x3-temperature"):
                data["run"]["max_steps"] = 500
            for seed in seeds or BAR_CASES.get(name, [1]):
                r = run_case(name, data, "mpc", seed)
                r["excluded_volume"] = ev
                rows.append(r)
                print(
                    f"{name:24s} ev={'on ' if ev else 'off'} seed {seed} "
                    f"conv {r['converged']!s:5s} steps {r['steps']:4d} "
                    f"final {r['final_rms_um']:.3f} steady {r.get('steady_rms_um')} "
                    f"closest {r['min_pair_distance_um']:.2f} hottest "
                    f"{r['max_temperature_rise_k']} wall {r['wall_s']:.0f} s",
                    flush=True,
                )
    return rows


BARS = {
    "no-overlap": (("grid10x10", "grid3x3"), "closest pair >= 2.97 um and converged"),
    "temperature": (("grid3x3-temperature-1K",), "converged within 500 steps, hottest <= 1.0 K"),
    "precision-9": (("precision-9",), "steady RMS <= 0.30 um"),
    "precision-25": (("precision-25",), "steady RMS <= 0.40 um"),
}
"""Issue 19's convergence bars: the cases each reads (hard spheres only) and what it asks."""


def _row_meets(bar: str, r: dict) -> bool:
    if bar == "no-overlap":
        return bool(r["converged"]) and r["min_pair_distance_um"] >= 2.97
    if bar == "temperature":
        hot = r["max_temperature_rise_k"]
        return bool(r["converged"]) and r["steps"] <= 500 and hot is not None and hot <= 1.0
    limit = {"precision-9": 0.30, "precision-25": 0.40}[bar]
    return r["steady_rms_um"] <= limit


def verdicts(rows: list[dict]) -> dict:
    """Per bar of `BARS`: the hard-sphere rows it reads (case, seed) and whether each and
    all meet it; bars without rows are left out."""
    out = {}
    for bar, (names, asks) in BARS.items():
        sel = [r for r in rows if r["case"] in names and r.get("excluded_volume", True)]
        if sel:
            each = [
                {"case": r["case"], "seed": r["seed"], "meets": _row_meets(bar, r)} for r in sel
            ]
            out[bar] = {"asks": asks, "runs": each, "met": all(e["meets"] for e in each)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cost", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bars", nargs="*", default=None, help=f"cases (default: {list(BAR_CASES)})")
    ap.add_argument("--precision-steps", type=int, default=400)
    ap.add_argument(
        "--model-contacts", action="store_true", help="the bars with [model] contacts = true"
    )
    ap.add_argument(
        "--excluded-volume",
        choices=("both", "on", "off"),
        default="both",
        help="run the bars on hard spheres, on points, or both (default)",
    )
    ap.add_argument("--seeds", nargs="*", type=int, default=None, help="replace the cases' seeds")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "sample.json")
    args = ap.parse_args(argv)
    out: dict = {
        "benchmark": "sample",
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "load_before": list(os.getloadavg()),
    }
    if args.cost:
        out["cost"] = cost(args.repeats)
    if args.bars is not None:
        modes = {"both": (True, False), "on": (True,), "off": (False,)}[args.excluded_volume]
        names = args.bars or list(BAR_CASES)
        out["bars"] = bars(
            names, args.precision_steps, modes, args.seeds, model_contacts=args.model_contacts
        )
        out["verdicts"] = verdicts(out["bars"])
        for bar, v in out["verdicts"].items():
            print(f"bar {bar:14s} {'met' if v['met'] else 'NOT met'} ({v['asks']})")
    out["load_after"] = list(os.getloadavg())
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1, default=float) + "\n")
    print(f"load {out['load_before']} -> {out['load_after']}; wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
