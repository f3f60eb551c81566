"""`tvflow tune TUNE.toml`: Ray Tune + Optuna over controller settings; prints the best."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._cmd_sweep import add_ray_arguments, check_output, check_ray_arguments
from ._flags import add_mode


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `tvflow tune`."""
    parser.add_argument("tune", metavar="TUNE.toml", help="the tune file")
    add_ray_arguments(parser)
    parser.add_argument(
        "--trials", type=int, metavar="N", default=None, help="trials (default: the file's)"
    )
    parser.add_argument("--json", metavar="OUT", help="write the best settings and every trial")
    add_mode(parser, "override every run's [model] mode")


def run(args: argparse.Namespace) -> int:
    """Tune; print each trial on standard error and the best settings as TOML."""
    from tvflow.core import count
    from tvflow.studies import load_tune, run_tune, scenario_snippet

    check_ray_arguments(args)
    if args.trials is not None:
        count("--trials", args.trials, lo=1)
    check_output(args.json, "--json")
    spec = load_tune(args.tune)
    trials = spec.trials if args.trials is None else args.trials
    print(
        f"tune {spec.source}: {spec.base.name}, {trials} trial(s) × {len(spec.seeds)} seed(s), "
        f"{'minimising' if spec.direction == 'min' else 'maximising'} {spec.metric}",
        file=sys.stderr,
    )
    count = [0]

    def on_trial(t: dict) -> None:
        count[0] += 1
        settings = ", ".join(f"{k} = {v!r}" for k, v in t["overrides"].items())
        errors = f" ({t['errors']} failed runs)" if t["errors"] else ""
        print(
            f"trial {count[0]}/{trials}: {spec.metric} = {t['metric']}{errors}  [{settings}]",
            file=sys.stderr,
            flush=True,
        )

    try:
        result = run_tune(
            spec,
            address=args.address,
            workers=args.workers,
            trials=trials,
            cpu_threads=args.threads,
            mode=args.mode,
            on_trial=on_trial,
        )
    except ConnectionError as exc:
        print(f"tvflow tune: error: {exc}", file=sys.stderr)
        return 1
    agg = result.best_aggregate
    value = result.best_value
    if value is None or value in (float("inf"), float("-inf")):
        print(
            f"tvflow tune: warning: no trial gave a finite {spec.metric} (every trial "
            "failed or never converged); widen the ranges or add trials",
            file=sys.stderr,
        )
    print(
        f"# tvflow tune {Path(spec.source).name}: best of {len(result.trials)} trials, "
        f"{spec.metric} = {result.best_value} over seeds {list(spec.seeds)} "
        f"(converged fraction {agg.get('converged_fraction')})"
    )
    print(scenario_snippet(result.best))
    if args.json:
        doc = {"best": result.best, "best_aggregate": agg, "trials": result.trials}
        text = json.dumps(doc, indent=1, default=float)
        Path(args.json).write_text(text + "\n", encoding="utf-8")
    return 0
