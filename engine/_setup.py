"""Seed → layouts → models → controller: the wiring every closed loop shares.

`tvflow simulate`, `tvflow run` (any rig), the closed-loop demos and `tvflow replay` all
build their loop here, so one seed means the same initial layout, targets and controller
stream everywhere.

One seed is split into three independent streams (`numpy.random.SeedSequence.spawn`):
the initial layout and targets, the controller, and the plant (diffusion, detection
noise). The controller draws from one continuous stream, so `tvflow replay` re-decides a
recorded run's steps in order from the recorded seed: with the same controller its stream
advances exactly as in the run, and every decision comes out the same.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from tvflow.core import count
from tvflow.kernels import choose_stuck

from ._controller import Controller, controller_class, make_controller
from ._goals import GoalTracker
from ._loop import Runner
from ._models import flow_model, make_models
from ._pipeline import DecisionPipeline
from ._sample import SimulatedSample
from ._scenario import Scenario
from ._scenario_reader import layout_positions
from ._stuck import StuckDetector, StuckParams
from .calibration import CalibrateMode, OnlineCalibration

_OWN = object()
"""`LoopSetup.runner`'s default targets: the setup's own."""
STUCK_STREAM = 0x57C
"""The spawn key of `[run] stuck_fraction`'s draw under the plant's seed."""


def check_seed(seed) -> int:
    """`seed` as an int >= 0, or a ValueError naming it."""
    return int(count("seed", seed, lo=0))


@dataclass(frozen=True, eq=False)
class LoopSetup:
    """What a scenario and a seed give a closed loop.

    Attributes:
        seed: the seed used.
        positions: initial positions [µm], shape (N, 2) (the simulated plants').
        targets: target positions [µm], shape (N, 2).
        controller: the engine `Controller`.
        model: the controller's `FlowModel`.
        plant_model: the simulated plant's (TRUE) `FlowModel`.
        controller_seed: the controller's `SeedSequence`.
        plant_seed: the simulated plant's `SeedSequence`.
        mode: the kernels' mode used.
        calibration: the `OnlineCalibration` hook (`[model] calibrate = "online"`), or None.
        pipeline: the `DecisionPipeline` (`[run] pipeline`), or None for the serial loop.
        goal: the `GoalTracker` of a scenario with placement, pairs, paths, stages or
            zones (hand it to `Runner(goal=...)`), or None for fixed targets.
        stuck: the beads stuck in the simulated plants (`[run] stuck`, or the seeded draw
            of `stuck_fraction`), sorted indices: fault injection, hand it to both plants.
        stuck_detector: the loop's `StuckDetector` (`[run] detect_stuck`, on by
            default; hand it to `Runner(stuck=...)`), or None.
    """

    seed: int
    positions: np.ndarray
    targets: np.ndarray
    controller: Controller
    model: object
    plant_model: object
    controller_seed: np.random.SeedSequence
    plant_seed: np.random.SeedSequence
    mode: str
    calibration: OnlineCalibration | None = None
    pipeline: DecisionPipeline | None = None
    goal: GoalTracker | None = None
    stuck: tuple[int, ...] = ()
    stuck_detector: StuckDetector | None = None

    def runner(self, plant, scenario: Scenario, targets=_OWN, **options) -> Runner:
        """The `Runner` of this setup on `plant`: its controller, targets, seed,
        calibration and pipeline, and the scenario's name and assignment.

        Args:
            plant: the `Plant` to drive.
            scenario: the scenario the setup came from.
            targets: overrides the setup's targets (None: the plant's observations').
            options: more `Runner` arguments (params, sinks, on_step, hooks, info, and
                ``goal=setup.goal`` to steer to the scenario's goal). The setup's
                `stuck_detector` finds stuck beads.
        """
        return Runner(
            plant,
            self.controller,
            self.targets if targets is _OWN else targets,
            seed=self.seed,
            scenario=scenario.name,
            calibration=self.calibration,
            pipeline=self.pipeline,
            assignment_mode=scenario.assign,
            stuck=self.stuck_detector,
            **options,
        )


def loop_setup(
    scenario: Scenario,
    *,
    seed: int | None = None,
    mode: str | None = None,
    arch: str = "cpu",
    calibrate: str | None = None,
    calibrate_default: str = CalibrateMode.OFF.value,
    diffusion: float | None = None,
    detection_noise: float | None = None,
    pipeline_default: bool | None = None,
) -> LoopSetup:
    """The layout, targets, models and controller for `scenario` (see the module docstring).

    Args:
        scenario: the validated scenario.
        seed: overrides `scenario.seed`.
        mode: overrides `scenario.mode` ("exact", "table" or "map").
        arch: Taichi arch for the kernels ("cpu" or "cuda").
        calibrate: overrides `[model] calibrate` ("online" or "off").
        calibrate_default: `[model] calibrate` where neither says: "off" for `simulate`,
            "online" for `run` and `serve`.
        diffusion, detection_noise: D [µm²/s] and σ [µm] for the estimator's
            measurement noise; None = the scenario's where > 0, else the estimator's
            defaults (0.01 µm²/s, 0.02 µm).
        pipeline_default: `[run] pipeline` where the scenario does not say; None =
            `RunParams.pipelined` (on with a measured decision time). `tvflow run` passes
            True: on a rig, decisions always cost real time.

    `[model] initial_velocity_factor` starts the controller's model at that v (the plant
    keeps `[run] true_velocity_factor`, default `[flow]`'s). With `[run] pipeline` on, the
    controller's scan durations are capped at T − `[run] pipeline_reserve`.
    """
    seed = check_seed(scenario.seed if seed is None else seed)
    mode = mode or scenario.mode
    layout_ss, controller_ss, plant_ss = np.random.SeedSequence(seed).spawn(3)
    positions, targets = _layout(scenario, np.random.default_rng(layout_ss))
    goal = None
    if scenario.goal is not None:
        goal = GoalTracker(scenario.goal, particle_count=len(positions))
    cal = scenario.calibration.resolve(calibrate_default)
    if calibrate is not None:
        cal = replace(cal, calibrate=calibrate)
    model, plant_model = _models(scenario, cal.initial_velocity_factor, mode=mode, arch=arch)
    pipelined = scenario.run.pipelined
    if scenario.run.pipeline is None and pipeline_default is not None:
        pipelined = bool(pipeline_default)
    controller = _controller(scenario, model, pipelined, np.random.default_rng(controller_ss))
    calibration = None
    if cal.online:
        calibration = OnlineCalibration(
            controller, cal, **_noise(scenario, diffusion, detection_noise)
        )
    pipeline = None
    if pipelined:
        # Its own stream (the neighbourhood draws), so the controller's stays as it was.
        pipeline = DecisionPipeline(
            controller, scenario.pipeline, rng=np.random.default_rng(controller_ss.spawn(1)[0])
        )
    if scenario.model_contacts:
        controller.set_contacts(scenario.plant.radius)  # type: ignore[attr-defined]
    return LoopSetup(
        seed=seed,
        positions=positions,
        targets=targets,
        controller=controller,
        model=model,
        plant_model=plant_model,
        controller_seed=controller_ss,
        plant_seed=plant_ss,
        mode=mode,
        calibration=calibration,
        pipeline=pipeline,
        goal=goal,
        stuck=_stuck_beads(scenario, len(positions), plant_ss),
        stuck_detector=_stuck_detector(scenario, diffusion, detection_noise),
    )


def _models(scenario: Scenario, v0: float | None, *, mode: str, arch: str):
    """(controller's model, plant's true model); the controller's starts at `v0` where
    given (`[model] initial_velocity_factor`), the plant keeps the scenario's true flow."""
    model, plant_model = make_models(scenario.flow, scenario.true_flow, mode=mode, arch=arch)
    if v0 is not None and v0 != model.params.velocity_factor:
        model = flow_model(replace(model.params, velocity_factor=v0), mode=mode, arch=arch)
    return model, plant_model


def _layout(scenario: Scenario, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(positions, targets) [µm], each (N, 2), drawn from the layout stream in that
    order; without a target layout the targets are the positions (a goal says where)."""
    positions = np.asarray(layout_positions(scenario.particles, rng), dtype=np.float64)
    if scenario.targets is None:
        return positions, positions.copy()
    return positions, np.asarray(layout_positions(scenario.targets, rng), dtype=np.float64)


def _controller(scenario: Scenario, model, pipelined: bool, rng: np.random.Generator):
    """The scenario's controller on `model`; pipelined, its scans fit the period less the
    reserve (the controller class's `pipelined_params`)."""
    params, scan_time = scenario.controller, scenario.period
    if pipelined:
        params, scan_time = controller_class(params.method).pipelined_params(
            params, period=scenario.period, reserve=scenario.pipeline.reserve_for(scenario.period)
        )
    return make_controller(
        params, model=model, objective=scenario.objective, period=scan_time, rng=rng
    )


def _noise(scenario: Scenario, diffusion: float | None, detection_noise: float | None) -> dict:
    """The online estimator's measurement noise: D [µm²/s] and σ [µm], the arguments'
    or the scenario plant's, where > 0 (else the estimator's defaults)."""
    noise = {}
    D = scenario.plant.diffusion if diffusion is None else diffusion
    sigma = scenario.plant.detection_noise if detection_noise is None else detection_noise
    if D > 0:
        noise["diffusion"] = D
    if sigma > 0:
        noise["detection_noise"] = sigma
    return noise


def _stuck_beads(scenario: Scenario, n: int, plant_ss) -> tuple[int, ...]:
    """`[run] stuck`, or `stuck_fraction`'s draw from its own child of the plant's seed
    (made without spawning, so the plant's own streams stay as they were)."""
    plant = scenario.plant
    if plant.stuck_fraction == 0:
        return tuple(sorted(plant.stuck))
    ss = np.random.SeedSequence(plant_ss.entropy, spawn_key=(*plant_ss.spawn_key, STUCK_STREAM))
    return choose_stuck(n, plant.stuck_fraction, np.random.default_rng(ss))


def _stuck_detector(scenario: Scenario, diffusion, detection_noise) -> StuckDetector | None:
    """The loop's `StuckDetector`, its noise scale from the plant (defaults where 0)."""
    if not scenario.detect_stuck:
        return None
    noise = _noise(scenario, diffusion, detection_noise)
    return StuckDetector(StuckParams(radius=scenario.plant.radius, **noise))


def simulated_sample(scenario: Scenario, setup: LoopSetup, *, plant=None) -> SimulatedSample:
    """The `SimulatedSample` of `setup`: its positions, true model and plant stream.

    Args:
        plant: `PlantParams` overriding `scenario.plant`.
    """
    params = scenario.plant if plant is None else plant
    if plant is None and params.stuck_fraction > 0:  # the setup's draw, as for a rig
        params = replace(params, stuck=setup.stuck, stuck_fraction=0.0)
    return SimulatedSample(
        setup.plant_model,
        setup.positions,
        period=scenario.period,
        params=params,
        rng=np.random.default_rng(setup.plant_seed),
        latency=scenario.run.latency,
    )
