"""The paper's Fig. 2 demos: a built-in scenario on the simulated sample, live in rerun.

Each demo runs the engine's built-in scenario of the same name with the paper's settings;
only the step budget, the kernels' mode and (with --tiny) the search budget change.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tvflow.viz import Check, ProgressSink, checks_exit_code, checks_report, summary_table

from ._args import demo_parser, kernel_mode, step_budget

TINY_CANDIDATES = 2048
"""--tiny: candidate paths per step (the scenarios allow thousands)."""

RECORD_EVERY = 100
"""Scans between the frames of the predicted trajectories drawn at `scan/trajectories`."""


@dataclass(frozen=True)
class SimulationDemo:
    """One Fig. 2 demo.

    Attributes:
        name: demo name = built-in scenario name.
        figure: the paper's panel it reproduces.
        description: one paragraph for --help and --list.
        tiny_steps: the step budget with --tiny.
        checks: (result, initial RMS µm, tiny) -> the physical outcome's checks.
        plots: optional (recording, result, png folder or None) -> PNG files written;
            logs the demo's extra plots (entities under ``plots/``).
        views: optional () -> extra rerun blueprint views for those plots.
    """

    name: str
    figure: str
    description: str
    tiny_steps: int
    checks: Callable
    plots: Callable | None = None
    views: Callable | None = None


def _scenario(demo: SimulationDemo, args):
    from tvflow.engine import builtin_scenarios, load_scenario

    if demo.name not in builtin_scenarios():
        raise ValueError(
            f"tvflow.engine has no built-in scenario {demo.name!r} yet "
            f"(it has: {', '.join(builtin_scenarios())})"
        )
    sc = load_scenario(demo.name)
    steps = step_budget(args, tiny=demo.tiny_steps, default=sc.run.max_steps)
    run = dataclasses.replace(
        sc.run, max_steps=steps, record_every=sc.run.record_every or RECORD_EVERY
    )
    ctl = sc.controller
    if args.tiny:
        ctl = dataclasses.replace(
            ctl, max_candidates=min(ctl.max_candidates, TINY_CANDIDATES), batch=min(ctl.batch, 256)
        )
        run = dataclasses.replace(run, max_stalled_steps=min(run.max_stalled_steps or 3, 3))
    return dataclasses.replace(sc, run=run, controller=ctl)


def png_folder(args, out) -> Path | None:
    """Where PNG plots go: --png-dir, else beside the .rrd, else the working directory."""
    if args.no_png:
        return None
    if args.png_dir:
        folder = Path(args.png_dir)
    elif out.rrd_path is not None:
        folder = out.rrd_path.parent
    else:
        folder = Path.cwd()
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def run_simulation_demo(demo: SimulationDemo, argv: list[str] | None) -> int:
    """Parse `argv`, run the demo, print its summary and checks; returns the exit code."""
    from tvflow._rerun_args import rerun_from_args
    from tvflow.engine import simulate_scenario

    args = demo_parser(demo.name, f"{demo.figure}: {demo.description}", steps=None).parse_args(argv)
    sc = _scenario(demo, args)
    mode = kernel_mode(args)
    print(f"tvflow demo {demo.name} ({demo.figure}): {sc.description}")
    print(
        f"  {sc.controller.method}, p = {sc.controller.required_improvement:g}, "
        f"v = {sc.flow.velocity_factor:g}, Δt = {sc.period:g} s, up to {sc.run.max_steps} steps, "
        f"{sc.controller.max_candidates} candidates per step, kernels: {mode} on {args.arch}"
    )
    if mode == "map":
        print("  (mode map: the step maps are built once and cached; the first run builds them)")
    sys.stdout.flush()
    pngs: list[Path] = []
    with rerun_from_args(args, demo.name, quiet=True) as out:
        views = demo.views() if (demo.views and out.recording is not None) else ()
        sinks = [*out.sinks(extra_views=views), ProgressSink(sc.run.max_steps, label=demo.name)]
        result = simulate_scenario(sc, seed=args.seed, arch=args.arch, mode=mode, sinks=sinks)
        if demo.plots is not None:
            pngs = demo.plots(out.recording, result, png_folder(args, out)) or []
    initial = float(result.rms_history[0])
    decision_ms = [r.decision.decision_ms for r in result.records]
    print(
        summary_table(
            f"{demo.name}: {result.stop_reason} after {result.steps} steps",
            [
                ("RMS distance to targets", f"{initial:.2f} µm → {result.final_rms:.3f} µm"),
                (
                    "scenario stop_rms reached",
                    f"{result.converged} (stop_rms {sc.run.stop_rms:g} µm)",
                ),
                ("stalled steps", f"{result.stalled_steps}"),
                ("closest pair over the run", f"{result.min_pair_distance:.2f} µm"),
                ("simulated time", f"{result.sim_time:.1f} s"),
                (
                    "decision time (median)",
                    f"{np.median(decision_ms) if decision_ms else math.nan:.1f} ms",
                ),
                ("wall time of the loop", f"{result.wall_time:.1f} s"),
                *[("plot", str(p)) for p in pngs],
            ],
        )
    )
    checks = demo.checks(result, initial, args.tiny)
    print(checks_report(checks))
    code = checks_exit_code(checks)
    print(f"\n{out.describe()}")
    return code


def rms_checks(result, initial: float, tiny: bool, *, final_max: float, drop: float) -> list[Check]:
    """The RMS fell: by the fraction `drop` and below `final_max` [µm] (tiny: it fell at all)."""
    final = float(result.final_rms)
    if tiny:
        return [Check("the RMS distance fell", final < initial, f"{initial:.2f} → {final:.2f} µm")]
    return [
        Check(
            f"the RMS distance fell by at least {drop:.0%}",
            final <= (1 - drop) * initial,
            f"{initial:.2f} → {final:.3f} µm ({1 - final / initial:.1%})",
        ),
        Check(
            f"the particles reached their targets (RMS ≤ {final_max:g} µm)",
            final <= final_max,
            f"final RMS {final:.3f} µm after {result.steps} steps",
        ),
    ]
