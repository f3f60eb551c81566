"""The controllers compared on the same scenarios and seeds (issue 11).

Every scenario sets only physics, particles, targets and the run, so the controller is
the default ("mpc") unless `--methods` adds the others with the settings the README and
measurements quote for them:

* ``random-search``: the paper's (p = 0.05, full-period scans);
* ``best-of-batch``: 16384 paths × the six built-in doses.

Convergence cases (v = 9, Δt = 3.35 s, no diffusion) report steps to RMS ≤ 0.5 µm, wall
time, the closest pair over the run and the hottest particle; precision cases (1.67 s,
D = 0.01 µm²/s, plant 20 % slower, detection noise 0.02 µm) run `--precision-steps` steps
and report the steady RMS over the last quarter, against the floor √(4 D T).

    python benchmarks/controllers.py --quick                  # 3 × 3 and 4 × 4, one seed
    python benchmarks/controllers.py --json benchmarks/results/controllers.json
    python benchmarks/controllers.py --cases grid3x3 ring8 --seeds 1 2 3 --methods mpc random-search

Timings depend on the machine's load; the table says which machine ran it.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time

import numpy as np

V = 9.0
PERIOD = 3.35
PARTICLE_WINDOW = [-66.6, -66.6, 66.6, 66.6]


def _grid(rows: int, spacing: float, *, repulsion: bool, window=PARTICLE_WINDOW, steps=200):
    return {
        "flow": {"velocity_factor": V},
        "step": {"duration": PERIOD},
        "objective": {"repulsion_weight": 1.0 if repulsion else 0.0},
        "particles": {"random": {"count": rows * rows, "window": window, "min_distance": 8.8}},
        "targets": {"grid": {"rows": rows, "cols": rows, "spacing": spacing}},
        "run": {"max_steps": steps},
    }


def _ring(count: int, radius: float):
    ang = 2 * math.pi * np.arange(count) / count
    pts = np.column_stack([radius * np.cos(ang), radius * np.sin(ang)]).tolist()
    return {
        "flow": {"velocity_factor": V},
        "step": {"duration": PERIOD},
        "objective": {"repulsion_weight": 1.0},
        "particles": {"random": {"count": count, "window": PARTICLE_WINDOW, "min_distance": 8.8}},
        "targets": {"positions": pts},
        "run": {"max_steps": 200},
    }


def swap_scenario(*, gap: float = 18.0, spacing: float = 12.0, steps: int = 200) -> dict:
    """Two 2 × 2 groups swap sides (labelled particles, fixed assignment), repulsion on."""
    block = np.array([[0.0, 0.0], [0.0, spacing], [spacing, 0.0], [spacing, spacing]])
    block -= block.mean(axis=0)
    left = block + np.array([-gap, 0.0])
    right = block + np.array([gap, 0.0])
    return {
        "flow": {"velocity_factor": V},
        "step": {"duration": PERIOD},
        "objective": {"repulsion_weight": 1.0},
        "particles": {"positions": np.concatenate([left, right]).tolist()},
        "targets": {"positions": np.concatenate([right, left]).tolist(), "assign": "fixed"},
        "run": {"max_steps": steps},
    }


def _precision(rows: int, steps: int):
    return {
        "flow": {"velocity_factor": V},
        "step": {"duration": 1.67},
        "particles": {"grid": {"rows": rows, "cols": rows, "spacing": 12.0}},
        "targets": {"grid": {"rows": rows, "cols": rows, "spacing": 12.0}},
        "run": {
            "max_steps": steps,
            "stop_rms": 0.0,
            "max_stalled_steps": 0,
            "diffusion": 0.01,
            "true_velocity_factor": 0.8 * V,
            "detection_noise": 0.02,
        },
    }


def cases(precision_steps: int) -> dict[str, dict]:
    """Scenario mappings by case name."""
    temp = _grid(3, 10.0, repulsion=False)
    temp["controller"] = {"max_temperature_rise": 1.0}
    return {
        "grid3x3": _grid(3, 10.0, repulsion=False),
        "grid4x4": _grid(4, 12.0, repulsion=False),
        "grid5x5-repulsion": _grid(5, 12.0, repulsion=True),
        "grid7x7": _grid(7, 12.0, repulsion=False, window=[-90, -90, 90, 90], steps=300),
        "grid10x10": _grid(10, 12.0, repulsion=False, window=[-88, -88, 88, 88], steps=400),
        "ring8-repulsion": _ring(8, 20.0),
        "swap-repulsion": swap_scenario(),
        "grid3x3-temperature-1K": temp,
        "precision-9": _precision(3, precision_steps),
        "precision-25": _precision(5, precision_steps),
    }


def with_method(data: dict, method: str) -> dict:
    """The scenario with `method`'s settings (the default controller: unchanged)."""
    d = json.loads(json.dumps(data))
    ctl = d.setdefault("controller", {})
    if method == "random-search":
        ctl.update(method="random-search", required_improvement=0.05)
    elif method == "best-of-batch":
        p = d["step"]["duration"]
        ctl.update(
            method="best-of-batch",
            max_candidates=16384,
            batch=4096,
            durations=[p, p / 4, p / 10, p / 25, p / 50, p / 100],
        )
    if method != "mpc":
        ctl.pop("max_temperature_rise", None)
    return d


def run_case(name: str, data: dict, method: str, seed: int) -> dict:
    from tvflow.engine import scenario_from_dict, simulate_scenario

    sc = scenario_from_dict(with_method(data, method), source=f"{name}.toml", name=name)
    t0 = time.perf_counter()
    res = simulate_scenario(sc, seed=seed)
    wall = time.perf_counter() - t0
    s = res.to_dict()
    rms = s["rms_history_um"]
    row = {
        "case": name,
        "method": method,
        "seed": seed,
        "particles": len(s["final_positions_um"]),
        "converged": s["converged"],
        "stop_reason": s["stop_reason"],
        "steps": s["steps"],
        "wall_s": wall,
        "final_rms_um": s["final_rms_um"],
        "min_pair_distance_um": s["min_pair_distance_um"],
        "max_temperature_rise_k": s["max_particle_temperature_rise_k"],
        "decision_ms_median": s["decision_ms_median"],
        "stall_reason": s["stall_reason"],
    }
    if name.startswith("precision"):
        tail = np.array(rms[len(rms) - max(1, len(rms) // 4) :])
        row["steady_rms_um"] = float(np.sqrt(np.mean(tail**2)))
        row["floor_um"] = math.sqrt(4 * 0.01 * sc.period)
    return row


def _fmt(x, spec):
    return "—" if x is None else format(x, spec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cases", nargs="*", default=None, help="case names (default: all)")
    ap.add_argument("--methods", nargs="*", default=["mpc"])
    ap.add_argument("--seeds", nargs="*", type=int, default=[1, 2, 3])
    ap.add_argument("--precision-steps", type=int, default=400)
    ap.add_argument("--quick", action="store_true", help="3 × 3 and 4 × 4, one seed")
    ap.add_argument("--json", default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    table = cases(args.precision_steps)
    names = args.cases or list(table)
    seeds = args.seeds
    if args.quick:
        names, seeds = ["grid3x3", "grid4x4"], [1]
    unknown = [n for n in names if n not in table]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {', '.join(table)}")
    rows = []
    print(
        f"{'case':24s} {'method':14s} {'seed':>4s} {'conv':>5s} {'steps':>5s} {'wall s':>7s} "
        f"{'final µm':>9s} {'steady µm':>9s} {'closest µm':>10s} {'max K':>6s} {'ms/dec':>7s}"
    )
    for name in names:
        for method in args.methods:
            for seed in seeds:
                r = run_case(name, table[name], method, seed)
                rows.append(r)
                print(
                    f"{name:24s} {method:14s} {seed:4d} {'yes' if r['converged'] else 'no':>5s} "
                    f"{r['steps']:5d} {r['wall_s']:7.1f} {r['final_rms_um']:9.3f} "
                    f"{_fmt(r.get('steady_rms_um'), '9.3f')} "
                    f"{_fmt(r['min_pair_distance_um'], '10.2f')} "
                    f"{_fmt(r['max_temperature_rise_k'], '6.2f')} "
                    f"{_fmt(r['decision_ms_median'], '7.0f')}",
                    flush=True,
                )
    print("\nmedians over seeds")
    for name in names:
        for method in args.methods:
            sel = [r for r in rows if r["case"] == name and r["method"] == method]
            steps = statistics.median(r["steps"] for r in sel)
            wall = statistics.median(r["wall_s"] for r in sel)
            conv = sum(r["converged"] for r in sel)
            steady = [r["steady_rms_um"] for r in sel if "steady_rms_um" in r]
            extra = f", steady RMS {statistics.median(steady):.3f} µm" if steady else ""
            print(
                f"  {name:24s} {method:14s} converged {conv}/{len(sel)}, {steps:g} steps, "
                f"{wall:.1f} s{extra}"
            )
    if args.json:
        doc = {
            "machine": f"{platform.machine()} {platform.system()}, {platform.processor() or '?'}",
            "python": sys.version.split()[0],
            "rows": rows,
        }
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
