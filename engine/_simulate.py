"""Run a `Scenario` on the simulated sample."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from tvflow._validate import count

from ._controllers import make_controller
from ._loop import RunResult, Sink, StepRecord, run_loop
from ._models import make_models
from ._scenario import Scenario, layout_positions
from ._simulation import SimulatedSample


def simulate_scenario(
    scenario: Scenario,
    *,
    seed: int | None = None,
    arch: str = "cpu",
    mode: str | None = None,
    sinks: Sequence[Sink] = (),
    on_step: Callable[[StepRecord], None] | None = None,
) -> RunResult:
    """Run `scenario` on a `SimulatedSample` under its true flow model.

    Args:
        scenario: the validated scenario.
        seed: overrides `scenario.seed`. One seed fixes the whole run: it is split into
            independent streams for the initial layout, the controller and the plant.
        arch: Taichi arch for the kernels ("cpu" or "cuda").
        mode: overrides `scenario.mode` ("exact", "table" or "map").
        sinks, on_step: see `run_loop`.
    """
    seed = scenario.seed if seed is None else seed
    seed = count("seed", seed, lo=0)
    layout_ss, controller_ss, plant_ss = np.random.SeedSequence(int(seed)).spawn(3)
    layout_rng = np.random.default_rng(layout_ss)
    positions = layout_positions(scenario.particles, layout_rng)
    targets = layout_positions(scenario.targets, layout_rng)
    model, plant_model = make_models(
        scenario.flow, scenario.true_flow, mode=mode or scenario.mode, arch=arch
    )
    controller = make_controller(
        scenario.controller,
        model=model,
        objective=scenario.objective,
        period=scenario.period,
        rng=np.random.default_rng(controller_ss),
    )
    sample = SimulatedSample(
        plant_model,
        positions,
        period=scenario.period,
        params=scenario.plant,
        rng=np.random.default_rng(plant_ss),
    )
    return run_loop(sample, controller, targets, params=scenario.run, sinks=sinks, on_step=on_step)
