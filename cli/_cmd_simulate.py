"""`tvflow simulate SCENARIO [--seed N] [--json OUT]`: run a scenario on the simulated sample."""

from __future__ import annotations

import argparse
import sys

from ._cli import UsageError
from ._flags import add_arch, add_json, add_mode, add_verbose, write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `tvflow simulate`."""
    parser.add_argument(
        "scenario",
        nargs="?",
        metavar="SCENARIO",
        help="a scenario .toml file, or the name of a built-in scenario (see --list)",
    )
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    add_json(parser, "the run summary")
    parser.add_argument(
        "--record",
        metavar="RUN.jsonl",
        default=None,
        help="record the run as JSON lines for `tvflow replay` (flushed line by line)",
    )
    add_mode(parser, "override the scenario's [model] mode")
    add_arch(parser)
    add_verbose(parser)
    parser.add_argument(
        "--calibrate",
        choices=("online", "off"),
        default=None,
        help="override [model] calibrate: estimate the velocity factor online (default: "
        "the scenario's, else off for simulate)",
    )
    parser.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    from tvflow._rerun_args import add_rerun_args

    add_rerun_args(parser)


def _step_line(record) -> str:
    d = record.decision
    what = (
        "stalled"
        if d.stalled
        else (
            f"path ({d.path[0]:7.2f}, {d.path[1]:7.2f}) µm {d.path[2]:5.2f} rad, {d.duration:g} s, "
            f"{record.path_distance:6.2f} µm from nearest"
        )
    )
    return (
        f"step {record.step:4d}  t {record.time:8.2f} s  rms {record.rms:8.3f} µm  "
        f"σ {record.objective:9.4g}  {d.candidates_evaluated:6d} cand  "
        f"{d.decision_ms:8.1f} ms  {what}"
    )


def run(args: argparse.Namespace) -> int:
    """Run the scenario; print a summary table; optionally write the JSON summary."""
    from tvflow._rerun_args import rerun_from_args
    from tvflow.core import count, output_path
    from tvflow.engine import builtin_scenarios, load_scenario, simulate_scenario
    from tvflow.viz import ProgressSink

    if args.list:
        for name in builtin_scenarios():
            scenario = load_scenario(name)
            print(f"{name:24s} {scenario.description}")
        return 0
    if args.scenario is None:
        raise UsageError("give a SCENARIO (.toml file or built-in name; see --list)")
    if args.seed is not None:
        count("--seed", args.seed, lo=0)
    # Every output is checked before the run: a bad path fails now, not after it.
    if args.json not in (None, "-"):
        output_path("--json", args.json)
    if args.record is not None:
        output_path("--record", args.record)
    scenario = load_scenario(args.scenario)
    seed = scenario.seed if args.seed is None else args.seed
    on_step = None
    if args.verbose:

        def on_step(record):
            print(_step_line(record), file=sys.stderr, flush=True)

    sinks: list = []
    if args.record is not None:
        from tvflow.engine import RunRecorder, recording_header

        calibrate = args.calibrate or scenario.calibration.calibrate or "off"
        header = recording_header(
            scenario, seed=seed, mode=args.mode, command="simulate", calibrate=calibrate
        )
        sinks.append(RunRecorder(args.record, header=header))
    out = sys.stderr if args.json == "-" else sys.stdout
    # A progress bar where `out` is a terminal (and no per-step lines compete with it).
    if not args.verbose:
        sinks.append(ProgressSink(scenario.run.max_steps, stream=out))
    with rerun_from_args(args, scenario.name) as rerun:
        result = simulate_scenario(
            rerun.prepare(scenario),
            seed=seed,
            arch=args.arch,
            calibrate=args.calibrate,
            mode=args.mode,
            on_step=on_step,
            sinks=[*sinks, *rerun.sinks()],
        )
    summary = result.to_dict()
    _print_report(scenario, seed, result, summary, out)
    write_json(args.json, summary)
    return 0


def _print_report(scenario, seed: int, result, summary: dict, out) -> None:
    """The run in one line, the summary table, the online v estimate and a stall's reason."""
    from tvflow.viz import summary_table

    from ._report import summary_rows

    state = "converged" if result.converged else f"not converged ({result.stop_reason})"
    print(
        f"{scenario.name} (seed {seed}, {scenario.controller.method}): {state} after "
        f"{result.steps} steps ({result.stalled_steps} stalled), {result.sim_time:.1f} s "
        f"simulated, {result.wall_time:.1f} s wall; final RMS {result.final_rms:.3f} µm, "
        f"closest pair {result.min_pair_distance:.2f} µm",
        file=out,
    )
    print(
        summary_table(f"tvflow simulate {scenario.name}", summary_rows(summary)),
        file=out,
        flush=True,
    )
    if summary.get("velocity_factor_sd_final") is not None:
        print(
            f"velocity factor estimated online: {summary['velocity_factor_final']:.4g} ± "
            f"{summary['velocity_factor_sd_final']:.2g}",
            file=out,
        )
    if summary.get("stuck_particles"):
        found = ", ".join(f"{b['particle']} (step {b['step']})" for b in summary["stuck_particles"])
        print(f"stuck beads found: {found}; their targets went to the free beads", file=out)
    if summary.get("stall_reason"):
        print(f"stalled: {summary['stall_reason']}", file=out)
