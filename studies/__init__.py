"""Studies: many closed-loop runs of one scenario, on a local or remote Ray.

- sweeps (`tvflow sweep`): a base scenario, seeds and a grid of overrides, every run one
  row, the rows aggregated per grid point (`load_sweep`, `run_sweep`, `aggregate_rows`);
- tuning (`tvflow tune`): Ray Tune with the Optuna searcher over declared ranges of
  scenario fields (`load_tune`, `run_tune`, `scenario_snippet`).

A run of a study is exactly the run `tvflow simulate FILE --seed S` makes of the same
document (`tvflow.engine.simulate_scenario`). Studies import the engine; the engine never
imports studies. Ray and Optuna are imported inside `run_sweep` and `run_tune`.
"""

from ._sweep import (
    WALL_CLOCK_FIELDS,
    SweepError,
    SweepMetrics,
    SweepRun,
    SweepSpec,
    aggregate_rows,
    apply_overrides,
    load_sweep,
    parse_sweep,
)
from ._sweep_run import SweepProgress, SweepResult, run_one, run_sweep
from ._tune import TuneParam, TuneResult, TuneSpec, load_tune, run_tune, scenario_snippet

__all__ = [
    "WALL_CLOCK_FIELDS",
    "SweepError",
    "SweepMetrics",
    "SweepProgress",
    "SweepResult",
    "SweepRun",
    "SweepSpec",
    "TuneParam",
    "TuneResult",
    "TuneSpec",
    "aggregate_rows",
    "apply_overrides",
    "load_sweep",
    "load_tune",
    "parse_sweep",
    "run_one",
    "run_sweep",
    "run_tune",
    "scenario_snippet",
]
