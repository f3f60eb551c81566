"""Run a `Scenario` on the simulated sample."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from ._results import RunSummary, StepRecord
from ._scenario import Scenario
from ._setup import loop_setup, simulated_sample
from .calibration import CalibrateMode

SIMULATE_CALIBRATE = CalibrateMode.OFF.value
"""`[model] calibrate` of `tvflow simulate` where the scenario does not say: "off".

A scenario states its plant's true v (`[run] true_velocity_factor`), so seeded runs stay
exactly what the file says; `calibrate = "online"` (or `--calibrate online`) lets the
model learn it."""


def simulate_scenario(
    scenario: Scenario,
    *,
    seed: int | None = None,
    arch: str = "cpu",
    mode: str | None = None,
    sinks: Sequence = (),
    on_step: Callable[[StepRecord], None] | None = None,
    hooks: Sequence = (),
    calibrate: str | None = None,
) -> RunSummary:
    """Run `scenario` on a `SimulatedSample` under its true flow model.

    Args:
        scenario: the validated scenario.
        seed: overrides `scenario.seed`. One seed fixes the whole run (`loop_setup`).
        arch: Taichi arch for the kernels ("cpu" or "cuda").
        mode: overrides `scenario.mode` ("exact", "table" or "map").
        sinks, on_step, hooks: see `Runner`.
        calibrate: overrides `[model] calibrate` ("online" or "off"); where neither
            says, `SIMULATE_CALIBRATE` ("off").

    Returns:
        The `RunSummary`; its `to_dict()` is what ``tvflow simulate --json`` writes.
    """
    setup = loop_setup(
        scenario,
        seed=seed,
        mode=mode,
        arch=arch,
        calibrate=calibrate,
        calibrate_default=SIMULATE_CALIBRATE,
    )
    runner = setup.runner(
        simulated_sample(scenario, setup),
        scenario,
        params=scenario.run,
        sinks=sinks,
        on_step=on_step,
        hooks=hooks,
        goal=setup.goal,
    )
    return runner.run()
