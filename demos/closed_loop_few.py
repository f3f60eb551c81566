"""Fig. 3: a few beads on the simulated microscope: convergence, precision, action at a distance.

Three beads diffusing in glycerol–water (D = 0.01 µm²/s) are brought to three targets and
held there by the feedback loop (p = 10 %, Δt = 1.67 s; the model's velocity factor 4, the
true flow 20 % slower). The demo shows

- the RMS distance against time (Fig. 3c, `metrics/rms`);
- the histogram of the position error after convergence (Fig. 3d, `plots/position_error`;
  the paper measured about 0.35 µm);
- the distance from the scan path's centre to the nearest bead against the RMS distance L,
  on log-log axes, with the bound r ≈ (v B Δt / p)^{1/2} L^{−1/2} (Fig. 3e,
  `plots/action_at_distance`): as L falls the paths move away from the beads.

Run: ``tvflow demo closed-loop-few`` (add ``--tiny`` for a seconds-long smoke test).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from tvflow.viz import Check, checks_exit_code, checks_report, summary_table

from ._closed_loop import (
    ClosedLoopDemo,
    converged_at,
    describe,
    held_checks,
    held_rows,
    load_demo_scenario,
    parser,
    run_closed_loop,
)

SCENARIO = """
name = "closed-loop-few"
description = "3 beads to 3 targets 15 um apart, held against diffusion (simulated microscope)"
seed = 3

[flow]
velocity_factor = 4.0

[step]
duration = 1.67

[objective]
rms_weight = 0.023
repulsion_weight = 0.0

[controller]
method = "random-search"
required_improvement = 0.10
window = [-75.0, -75.0, 75.0, 75.0]
max_candidates = 8192
batch = 512

[particles]
random = { count = 3, window = [-50.0, -50.0, 50.0, 50.0], min_distance = 15.0 }

[targets]
positions = [[-15.0, 0.0], [0.0, 0.0], [15.0, 0.0]]

[run]
max_steps = 160
stop_rms = 0.0
max_stalled_steps = 0
diffusion = 0.01
true_velocity_factor = 3.2
record_every = 100
"""

CONVERGED_RMS = 1.0
"""[µm] the run has converged once the true RMS is this small."""

SETTLE_STEPS = 5
"""Steps after convergence left out of the precision statistics."""

PRECISION_MAX = 1.0
"""[µm] per-axis standard deviation of the position error that counts as holding."""

SLOPE_RANGE = (-0.85, -0.15)
"""Accepted log-log slope of the upper envelope of path distance against L (theory −1/2)."""

ERROR_PATH = "plots/position_error"
REACH_PATH = "plots/action_at_distance"


def _views():
    from tvflow.viz import histogram_view, loglog_view

    return (
        loglog_view(REACH_PATH, "Fig. 3e: path distance vs RMS (log-log)"),
        histogram_view(ERROR_PATH, "Fig. 3d: position error after convergence [µm]"),
    )


DEMO = ClosedLoopDemo(
    name="closed-loop-few",
    figure="Fig. 3",
    description="three beads on the simulated microscope with diffusion: RMS against time, "
    "the position error after convergence, and the scan path's distance against the RMS "
    "with the r ∝ L^(−1/2) bound (action at a distance)",
    scenario=SCENARIO,
    default_steps=160,
    tiny_steps=5,
    views=_views,
)


def upper_envelope_slope(L: np.ndarray, r: np.ndarray, *, bins: int = 6) -> tuple[float, int]:
    """Least-squares slope of log r_max against log L, r_max the largest r per log-L bin.

    Returns (slope, bins used); NaN with fewer than 3 bins of at least 2 points.
    """
    ok = (L > 0) & (r > 0) & np.isfinite(L) & np.isfinite(r)
    L, r = np.log10(L[ok]), np.log10(r[ok])
    if len(L) < 6:
        return math.nan, 0
    edges = np.linspace(L.min(), L.max() + 1e-12, bins + 1)
    xs, ys = [], []
    for a, b in itertools.pairwise(edges):
        sel = (L >= a) & (L < b)
        if sel.sum() >= 2:
            i = np.argmax(np.where(sel, r, -np.inf))
            xs.append(L[i])
            ys.append(r[i])
    if len(xs) < 3:
        return math.nan, len(xs)
    return float(np.polyfit(xs, ys, 1)[0]), len(xs)


def main(argv: list[str] | None = None) -> int:
    from tvflow._rerun_args import rerun_from_args
    from tvflow.engine import path_distance_cap
    from tvflow.viz import (
        log_histogram,
        log_loglog,
        png_histogram,
        png_loglog,
        png_series,
    )

    from ._simulation_demo import png_folder

    args = parser(DEMO).parse_args(argv)
    sc = load_demo_scenario(DEMO, args)
    describe(DEMO, sc, args)
    p = sc.controller.required_improvement
    with rerun_from_args(args, DEMO.name, quiet=True) as out:
        trace = run_closed_loop(DEMO, args, sc, out)
        k = converged_at(trace.rms, CONVERGED_RMS)
        held = trace.errors[k + SETTLE_STEPS :] if k is not None else trace.errors[:0]
        err = held.reshape(-1, 2)
        scan = np.isfinite(trace.path_distance)
        L, r = trace.rms_seen[scan], trace.path_distance[scan]
        Lb = np.geomspace(max(L.min(), 1e-2), L.max(), 50) if len(L) else np.array([])
        rb = np.array(
            [path_distance_cap(sc.flow, duration=sc.period, improvement=p, rms=x) for x in Lb]
        )
        bins = np.arange(-2.0, 2.0001, 0.1)
        if out.recording is not None:
            if len(err):
                log_histogram(out.recording, ERROR_PATH, err.ravel(), bins=bins)
            log_loglog(
                out.recording,
                REACH_PATH,
                L,
                r,
                bound=(Lb, rb),
                x_label="RMS distance L [µm]",
                y_label="path centre → nearest bead r [µm]",
            )
        folder = png_folder(args, out)
        pngs = []
        if folder is not None:
            pngs = [
                png_series(
                    folder / "tvflow-closed-loop-few-rms.png",
                    [(trace.time, trace.rms, "true"), (trace.time, trace.rms_seen, "detected")],
                    xlabel="time [s]",
                    ylabel="RMS distance to targets [µm]",
                    title="Fig. 3c: RMS distance against time",
                    logy=True,
                ),
                png_loglog(
                    folder / "tvflow-closed-loop-few-action-at-a-distance.png",
                    L,
                    r,
                    bound=(Lb, rb),
                    bound_label="(v B Δt / p)^½ L^−½",
                    xlabel="RMS distance L [µm]",
                    ylabel="path centre → nearest bead [µm]",
                    title="Fig. 3e: action at a distance",
                ),
            ]
            if len(err):
                pngs.append(
                    png_histogram(
                        folder / "tvflow-closed-loop-few-position-error.png",
                        err.ravel(),
                        bins=bins,
                        xlabel="position error per axis [µm]",
                        title="Fig. 3d: position error after convergence",
                    )
                )
            pngs = [f for f in pngs if f is not None]
    slope, nbins = upper_envelope_slope(L, r)
    sigma = float(np.std(err)) if len(err) else math.nan
    print(
        summary_table(
            f"{DEMO.name}: {len(trace.time)} steps on the {trace.plant}",
            [
                ("RMS distance to targets", f"{trace.rms[0]:.2f} µm → {trace.rms[-1]:.3f} µm"),
                (
                    f"converged (RMS ≤ {CONVERGED_RMS:g} µm)",
                    "never" if k is None else f"at step {k}, t = {trace.time[k]:.1f} s",
                ),
                *held_rows(trace, k, held, sigma, paper="about 0.35 µm"),
                ("steps without a scan", f"{trace.stalled}"),
                (
                    "path distance, upper envelope slope",
                    f"{slope:.2f} over {nbins} bins (theory −0.5)"
                    if nbins and math.isfinite(slope)
                    else "not measured: too few steps (theory −0.5)",
                ),
                ("wall time of the loop", f"{trace.wall_time:.1f} s"),
                *[("plot", str(f)) for f in pngs],
            ],
        )
    )
    checks = held_checks(
        trace,
        k,
        err,
        sigma,
        tiny=args.tiny,
        converged_rms=CONVERGED_RMS,
        precision_max=PRECISION_MAX,
    )
    if not args.tiny:
        checks.append(
            Check(
                "action at a distance: the farthest useful path scales as L^(−1/2)",
                SLOPE_RANGE[0] <= slope <= SLOPE_RANGE[1],
                f"slope {slope:.2f}, accepted {SLOPE_RANGE[0]}…{SLOPE_RANGE[1]}",
            )
        )
    print(checks_report(checks))
    code = checks_exit_code(checks)
    print(f"\n{out.describe()}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
