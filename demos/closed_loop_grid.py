"""Fig. 4: nine beads into a 3 × 3 grid on the simulated microscope, against diffusion.

The crowded case of the paper's experiments: nine diffusing beads (D = 0.01 µm²/s) are
brought to a 3 × 3 grid and held there by the feedback loop (p = 3 %, Δt = 1.67 s; model
velocity factor 4, the true flow 20 % slower; pair repulsion keeps the beads apart). The
demo shows the RMS distance against time (Fig. 4b, `metrics/rms`) and the histogram of the
position error after convergence (Fig. 4c, `plots/position_error`; the paper measured a
precision of 1.2–1.5 µm).

Run: ``tvflow demo closed-loop-grid`` (add ``--tiny`` for a seconds-long smoke test).
"""

from __future__ import annotations

import math

import numpy as np
from tvflow.viz import checks_exit_code, checks_report, summary_table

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
name = "closed-loop-grid"
description = "9 beads into a 3 x 3 grid (12 um spacing), held against diffusion (sim. microscope)"
seed = 4

[flow]
velocity_factor = 4.0

[step]
duration = 1.67

[objective]
rms_weight = 0.023
repulsion_weight = 1.0
critical_distance = 8.8
well_depth = 1.0

[controller]
method = "random-search"
required_improvement = 0.03
window = [-75.0, -75.0, 75.0, 75.0]
max_candidates = 8192
batch = 512

[particles]
random = { count = 9, window = [-55.0, -55.0, 55.0, 55.0], min_distance = 12.0 }

[targets]
grid = { rows = 3, cols = 3, spacing = 12.0, centre = [0.0, 0.0] }

[run]
max_steps = 200
stop_rms = 0.0
max_stalled_steps = 0
diffusion = 0.01
true_velocity_factor = 3.2
record_every = 100
"""

CONVERGED_RMS = 2.5
"""[µm] the run has converged once the true RMS is this small."""

SETTLE_STEPS = 5
"""Steps after convergence left out of the precision statistics."""

PRECISION_MAX = 2.5
"""[µm] per-axis standard deviation of the position error that counts as holding."""

ERROR_PATH = "plots/position_error"


def _views():
    from tvflow.viz import histogram_view

    return (histogram_view(ERROR_PATH, "Fig. 4c: position error after convergence [µm]"),)


DEMO = ClosedLoopDemo(
    name="closed-loop-grid",
    figure="Fig. 4",
    description="nine beads into a 3 × 3 grid on the simulated microscope with diffusion: "
    "RMS against time and the position error after convergence",
    scenario=SCENARIO,
    default_steps=200,
    tiny_steps=4,
    views=_views,
)


def main(argv: list[str] | None = None) -> int:
    from tvflow._rerun_args import rerun_from_args
    from tvflow.engine import min_pair_distance
    from tvflow.viz import log_histogram, png_histogram, png_series

    from ._simulation_demo import png_folder

    args = parser(DEMO).parse_args(argv)
    sc = load_demo_scenario(DEMO, args)
    describe(DEMO, sc, args)
    with rerun_from_args(args, DEMO.name, quiet=True) as out:
        trace = run_closed_loop(DEMO, args, sc, out)
        k = converged_at(trace.rms, CONVERGED_RMS)
        held = trace.errors[k + SETTLE_STEPS :] if k is not None else trace.errors[:0]
        err = held.reshape(-1, 2)
        bins = np.arange(-5.0, 5.0001, 0.25)
        if out.recording is not None and len(err):
            log_histogram(out.recording, ERROR_PATH, err.ravel(), bins=bins)
        folder = png_folder(args, out)
        pngs = []
        if folder is not None:
            pngs.append(
                png_series(
                    folder / "tvflow-closed-loop-grid-rms.png",
                    [(trace.time, trace.rms, "true"), (trace.time, trace.rms_seen, "detected")],
                    xlabel="time [s]",
                    ylabel="RMS distance to targets [µm]",
                    title="Fig. 4b: RMS distance against time",
                    logy=True,
                )
            )
            if len(err):
                pngs.append(
                    png_histogram(
                        folder / "tvflow-closed-loop-grid-position-error.png",
                        err.ravel(),
                        bins=bins,
                        xlabel="position error per axis [µm]",
                        title="Fig. 4c: position error after convergence",
                    )
                )
            pngs = [f for f in pngs if f is not None]
    sigma = float(np.std(err)) if len(err) else math.nan
    closest = float(np.min(min_pair_distance(trace.positions))) if len(trace.time) else math.nan
    print(
        summary_table(
            f"{DEMO.name}: {len(trace.time)} steps on the {trace.plant}",
            [
                ("RMS distance to targets", f"{trace.rms[0]:.2f} µm → {trace.rms[-1]:.3f} µm"),
                (
                    f"converged (RMS ≤ {CONVERGED_RMS:g} µm)",
                    "never" if k is None else f"at step {k}, t = {trace.time[k]:.1f} s",
                ),
                *held_rows(trace, k, held, sigma, paper="1.2–1.5 µm"),
                ("steps without a scan", f"{trace.stalled}"),
                ("closest pair at the frames", f"{closest:.2f} µm (bead diameter 3 µm)"),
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
    print(checks_report(checks))
    code = checks_exit_code(checks)
    print(f"\n{out.describe()}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
