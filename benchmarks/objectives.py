"""The bars of issue 20 on the simulated sample with the default controller ("mpc").

Cases (each prints a table row and lands in the JSON):

- placement: a 3 × 3 pattern (10 µm) from random starts (133.2 µm square, ≥ 8.8 µm
  apart), 5 seeds, `placement = "rigid"` against `"fixed"` centred on the starts' centroid:
  converged runs, median total bead travel (true frames, 32 per step) and median steps;
  beside them the ratio of the least straight-line travels (any rigid placement against
  the centred one), a bound no controller can beat.
- placement_compact: the same from starts of about the pattern's size, the case free
  placement is for: uniform in a 30 µm square (the pattern spans 20 µm), beads ≥ 3 µm
  (two radii) apart.
- contact: two beads 40 µm apart, D = 0.01 µm²/s: the first step with centre distance
  ≤ 3.3 µm (bar: ≤ 100) and the largest distance over the 50 steps after it (bar: ≤ 3.5).
- apart: the 3 × 3 approach with apart pairs (0, 1) and (2, 3) at 8 µm: converged, and the
  closest those pairs come at any sampled frame (bar: ≥ 8 µm).
- transport: one bead round a 60 µm square loop at 0.5 µm/s for 600 s, 4 beads held: the
  tracking RMS after capture (bar: ≤ 1 µm) and the held beads' RMS (bar: ≤ 0.5 µm).
- stages: grid → ring → line, 9 beads, each reached (RMS ≤ 1 µm) and held 20 steps, in
  order: the steps to the end (bar: ≤ 600).
- zone: the 3 × 3 approach beside a zone of radius 10 µm (max rise 0.5 K, keep_out):
  converged, the largest rise at the zone (dense points, recomputed here) and beads inside.

    python benchmarks/objectives.py                      # every case
    python benchmarks/objectives.py --cases contact apart --json out.json

Note the machine load (`uptime`) with the numbers; nothing here is a timing bar.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

GRID = {"rows": 3, "cols": 3, "spacing": 10.0, "centre": [0.0, 0.0]}
APPROACH = {
    "flow": {"velocity_factor": 9.0},
    "step": {"duration": 3.35},
    "controller": {"method": "mpc", "window": [-88.8, -88.8, 88.8, 88.8]},
    "run": {"max_steps": 300, "stop_rms": 0.5, "max_stalled_steps": 20},
}


def _starts(
    seed: int, count: int = 9, *, half: float = 66.6, apart: float = 8.8, avoid=None
) -> list:
    """Random starts in the square of half-width `half` [µm] (default 133.2 µm wide),
    ≥ `apart` [µm] apart (and outside `avoid`)."""
    rng = np.random.default_rng(1000 + seed)
    out: list[np.ndarray] = []
    while len(out) < count:
        p = rng.uniform(-half, half, 2)
        if any(np.hypot(*(p - q)) < apart for q in out):
            continue
        if avoid is not None and avoid(p):
            continue
        out.append(p)
    return [q.tolist() for q in out]


def _run(data: dict, *, seed: int = 0):
    from tvflow.engine import scenario_from_dict, simulate_scenario

    sc = scenario_from_dict(data, source="benchmark", name="objectives")
    t0 = time.perf_counter()
    summary = simulate_scenario(sc, seed=seed)
    return summary, time.perf_counter() - t0


def _travel(summary) -> float:
    """Total path length of all beads [µm], over the true frames of every step."""
    total = 0.0
    for r in summary.records:
        tr = r.trajectory if r.trajectory is not None else np.stack([r.positions] * 2, axis=1)
        total += float(np.sum(np.hypot(*np.diff(tr, axis=1).transpose(2, 0, 1))))
    return total


def _straight_line_bounds(starts, pattern) -> tuple[float, float]:
    """The least total straight-line travel [µm] to the pattern centred on the starts'
    centroid, and to the pattern placed anywhere at any angle (assignment by the summed
    distances; the rigid one by Nelder–Mead from 24 angles): what no controller beats."""
    from scipy.optimize import linear_sum_assignment, minimize

    p = np.asarray(starts, dtype=float)
    q = pattern - pattern.mean(axis=0)

    def cost(x) -> float:
        c, s = math.cos(x[2]), math.sin(x[2])
        t = q @ np.array([[c, -s], [s, c]]).T + x[:2]
        d = np.hypot(*(p[:, None] - t[None]).transpose(2, 0, 1))
        r, k = linear_sum_assignment(d)
        return float(d[r, k].sum())

    centre = p.mean(axis=0)
    fixed = cost(np.array([*centre, 0.0]))
    free = min(
        minimize(cost, np.array([*centre, th]), method="Nelder-Mead").fun
        for th in np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    )
    return fixed, float(free)


def case_placement(seeds: int, *, half: float = 66.6, apart: float = 8.8) -> dict:
    from tvflow.engine import LayoutGrid

    pattern = LayoutGrid(3, 3, 10.0).positions()
    rows: dict[str, list[dict]] = {"rigid": [], "fixed": []}
    for seed in range(seeds):
        starts = _starts(seed, half=half, apart=apart)
        centroid = np.mean(starts, axis=0)
        for mode in ("rigid", "fixed"):
            tgt = {"positions": (pattern + centroid).tolist()}
            if mode == "rigid":
                tgt = {"grid": GRID, "placement": "rigid"}
            data = {**APPROACH, "particles": {"positions": starts}, "targets": tgt}
            s, wall = _run(data, seed=seed)
            rows[mode].append(
                {
                    "seed": seed,
                    "converged": s.converged,
                    "steps": s.steps,
                    "travel_um": _travel(s),
                    "wall_s": wall,
                }
            )
            print(f"  placement {mode} seed {seed}: {rows[mode][-1]}", file=sys.stderr)
        fixed_bound, free_bound = _straight_line_bounds(starts, pattern)
        rows["fixed"][-1]["straight_line_um"] = fixed_bound
        rows["rigid"][-1]["straight_line_um"] = free_bound
    med = {m: statistics.median(r["travel_um"] for r in rows[m]) for m in rows}
    steps = {m: statistics.median(r["steps"] for r in rows[m]) for m in rows}
    conv = sum(r["converged"] for r in rows["rigid"])
    ratio = med["rigid"] / med["fixed"]
    bound = statistics.median(r["straight_line_um"] for r in rows["rigid"]) / statistics.median(
        r["straight_line_um"] for r in rows["fixed"]
    )
    return {
        "case": "placement" if half == 66.6 else "placement_compact",
        "start_square_um": 2.0 * half,
        "start_min_distance_um": apart,
        "rigid_converged": f"{conv}/{seeds}",
        "travel_ratio": ratio,
        "straight_line_ratio_bound": bound,
        "median_steps_rigid": steps["rigid"],
        "median_steps_fixed": steps["fixed"],
        "bar_met": conv == seeds and ratio <= 0.85 and steps["rigid"] <= steps["fixed"],
        "runs": rows,
    }


def case_contact(period: float = 0.5) -> dict:
    data = {
        "step": {"duration": period},
        "controller": {"method": "mpc"},
        "particles": {"positions": [[-20.0, 0.0], [20.0, 0.0]]},
        "objective": {"contact": [{"pairs": [[0, 1]], "gap": 0.0}]},
        "run": {"max_steps": 150, "stop_rms": 0.0, "max_stalled_steps": 0, "diffusion": 0.01},
    }
    s, wall = _run(data, seed=1)
    d = [float(np.hypot(*(r.positions[0] - r.positions[1]))) for r in s.records]
    d.append(float(np.hypot(*(s.final_positions[0] - s.final_positions[1]))))
    first = next((k for k, x in enumerate(d) if x <= 3.3), None)
    after = d[first + 1 : first + 51] if first is not None else []
    worst = max(after) if after else math.nan
    return {
        "case": "contact",
        "period_s": period,
        "first_contact_step": first,
        "max_distance_next_50_um": worst,
        "steps_after_contact": len(after),
        "bar_met": first is not None and first <= 100 and len(after) == 50 and worst <= 3.5,
        "wall_s": wall,
    }


def case_apart(seed: int = 0) -> dict:
    data = {
        **APPROACH,
        "particles": {"positions": _starts(seed)},
        "targets": {"grid": GRID},
        "objective": {"apart": [{"pairs": [[0, 1], [2, 3]], "min_distance": 8.0}]},
    }
    s, wall = _run(data, seed=seed)
    closest = math.inf
    for r in s.records:
        tr = r.trajectory if r.trajectory is not None else r.positions[:, None]
        for i, j in ((0, 1), (2, 3)):
            closest = min(closest, float(np.min(np.hypot(*(tr[i] - tr[j]).T))))
    return {
        "case": "apart",
        "converged": s.converged,
        "steps": s.steps,
        "closest_apart_pair_um": closest,
        "bar_met": s.converged and closest >= 8.0,
        "wall_s": wall,
    }


def case_transport(period: float = 1.0, duration: float = 600.0) -> dict:
    square = [[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0]]
    held = [[-60.0, -60.0], [60.0, -60.0], [60.0, 60.0], [-60.0, 60.0]]
    data = {
        "step": {"duration": period},
        "controller": {"method": "mpc"},
        "particles": {"positions": [square[0], *held]},
        "targets": {
            "positions": held,
            "assign": "fixed",
            "path": [{"particle": 0, "points": square, "speed": 0.5, "loop": True}],
        },
        "run": {"max_steps": round(duration / period), "stop_rms": 0.0, "max_stalled_steps": 0},
    }
    s, wall = _run(data, seed=0)
    track = [r.goal.tracking_error[0] for r in s.records]
    held_err = [
        float(np.sqrt(np.mean(np.sum((r.positions[1:] - r.targets[1:]) ** 2, axis=1))))
        for r in s.records
    ]
    capture = next((k for k, e in enumerate(track) if e <= 1.0), None)
    after = slice(capture, None) if capture is not None else slice(0, 0)
    rms_track = rms_held = math.nan
    if capture is not None:
        rms_track = float(np.sqrt(np.mean(np.square(track[after]))))
        rms_held = float(np.sqrt(np.mean(np.square(held_err[after]))))
    return {
        "case": "transport",
        "period_s": period,
        "capture_step": capture,
        "tracking_rms_um": rms_track,
        "tracking_max_um": max(track[after], default=math.nan),
        "held_rms_um": rms_held,
        "held_max_um": max(held_err[after], default=math.nan),
        "sim_time_s": s.sim_time,
        "bar_met": capture is not None and rms_track <= 1.0 and rms_held <= 0.5,
        "wall_s": wall,
    }


def case_stages(seed: int = 0) -> dict:
    stage = {"hold_steps": 20, "stop_rms": 1.0}
    data = {
        **APPROACH,
        "run": {"max_steps": 600, "stop_rms": 1.0, "max_stalled_steps": 0},
        "particles": {"positions": _starts(seed)},
        "stages": [
            {**stage, "targets": {"grid": GRID}},
            {**stage, "targets": {"ring": {"count": 9, "radius": 15.0}}},
            {**stage, "targets": {"grid": {"rows": 1, "cols": 9, "spacing": 10.0}}},
        ],
    }
    s, wall = _run(data, seed=seed)
    hist = [r.goal.stage for r in s.records]
    rms = [r.rms for r in s.records]
    ok, held = [], []
    for k in range(3):
        steps = [i for i, st in enumerate(hist) if st == k]
        run = 0
        for i in steps:
            run = run + 1 if rms[i] < 1.0 else 0
        # The observation that ended the stage was below stop_rms too (the tracker moves on
        # only then): it is the next stage's first record, or the converged final one.
        ended = (k + 1 in hist) or (k == 2 and s.converged)
        run += int(ended)
        held.append(max(run - 1, 0))  # steps held after the one that reached it
        ok.append(ended and run - 1 >= 20)
    in_order = hist == sorted(hist)
    return {
        "case": "stages",
        "converged": s.converged,
        "steps": s.steps,
        "stage_first_steps": [hist.index(k) if k in hist else None for k in range(3)],
        "held_steps": held,
        "bar_met": s.converged and in_order and all(ok) and s.steps <= 600,
        "wall_s": wall,
    }


def case_zone(seed: int = 0) -> dict:
    from tvflow.core import Zone
    from tvflow.engine import peak_rise
    from tvflow.kernels import FlowParams

    centre, radius = (30.0, 0.0), 10.0
    zone = Zone(centre=centre, radius=radius, max_temperature_rise=0.5, keep_out=True)
    starts = _starts(seed, avoid=lambda p: np.hypot(p[0] - centre[0], p[1] - centre[1]) < 14)
    data = {
        **APPROACH,
        "particles": {"positions": starts},
        "targets": {"grid": GRID},
        "zones": [
            {
                "circle": {"centre": list(centre), "radius": radius},
                "max_temperature_rise": 0.5,
                "keep_out": True,
            }
        ],
    }
    s, wall = _run(data, seed=seed)
    flow = FlowParams(velocity_factor=9.0)
    dense = zone.sample_points(spacing=0.1)
    rises = []
    inside = 0
    for r in s.records:
        if r.applied:
            segs = r.decision.segments or ()
            paths = np.array([g.path for g in segs] or [r.decision.path])
            rises.append(float(np.max(peak_rise(dense, paths, flow))))
        tr = r.trajectory if r.trajectory is not None else r.positions[:, None]
        inside += int(np.sum(zone.distance(tr) <= 0.0))
    return {
        "case": "zone",
        "converged": s.converged,
        "steps": s.steps,
        "max_zone_rise_k": max(rises, default=0.0),
        "max_zone_rise_json_k": s.to_dict()["max_zone_temperature_rise_k"],
        "bead_frames_inside": inside,
        "bar_met": s.converged and max(rises, default=0.0) <= 0.5 and inside == 0,
        "wall_s": wall,
    }


CASES = {
    "placement": lambda a: case_placement(a.seeds),
    "placement_compact": lambda a: case_placement(a.seeds, half=15.0, apart=3.0),
    "contact": lambda a: case_contact(a.contact_period),
    "apart": lambda a: case_apart(),
    "transport": lambda a: case_transport(),
    "stages": lambda a: case_stages(),
    "zone": lambda a: case_zone(),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--contact-period", type=float, default=0.5)
    ap.add_argument("--json", default="benchmarks/results/objectives.json")
    a = ap.parse_args(argv)
    load = os.getloadavg()[0]
    rows = []
    for name in a.cases:
        row = CASES[name](a)
        row["load_1min"] = os.getloadavg()[0]
        rows.append(row)
        brief = {k: v for k, v in row.items() if k != "runs"}
        print(json.dumps(brief, default=str), flush=True)
    print(f"\n{'case':<10} {'bar met':<8} numbers (load at start {load:.1f})")
    for row in rows:
        nums = {k: v for k, v in row.items() if k not in ("case", "bar_met", "runs")}
        text = ", ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in nums.items()
        )
        print(f"{row['case']:<10} {row['bar_met']!s:<8} {text}")
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    old = json.loads(out.read_text()) if out.exists() else {}
    old.update({row["case"]: row for row in rows})
    out.write_text(json.dumps(old, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
