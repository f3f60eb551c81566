"""The record phase of a `Runner` step: what the step did, counted in the run's tally and
written into its `StepRecord`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import ActOutcome, Observation

from ._geometry import nearest_distance
from ._loop_state import RunTally, StepSetting, half_length
from ._objective import min_pair_distance
from ._results import StepRecord


@dataclass(frozen=True)
class StepTiming:
    """How long one step's parts took.

    Attributes:
        decision_ms: [ms] the decision's time (serial part, where pipelined).
        decision_time: [s] what the plant was asked to charge for the decision.
        elapsed: [s] observation to the next one.
        busy: [s] decision plus scan, from the frame.
        overrun: the step was busy for longer than the period.
    """

    decision_ms: float
    decision_time: float
    elapsed: float
    busy: float
    overrun: bool


def wait_out(plant, s: StepSetting, out: ActOutcome, decision_ms: float, wait: float) -> StepTiming:
    """Wait until the step's end, t + max(period, busy) by the plant's clock (the
    plant's `elapsed` where it says); the step's timing, with the decision's `decision_ms`
    [ms] and the decision time `wait` [s] charged."""
    t_after = plant.now()
    elapsed = out.elapsed if out.elapsed is not None else max(s.period, t_after - s.t_obs)
    plant.sleep_until(s.t_obs + elapsed)
    busy = out.busy if out.busy is not None else t_after - s.t_obs
    return StepTiming(
        decision_ms=decision_ms,
        decision_time=wait,
        elapsed=float(elapsed),
        busy=float(busy),
        overrun=busy > s.period * (1 + 1e-9),
    )


def _path_distance(decision, applied: bool, positions: np.ndarray, half: float) -> float:
    """[µm] the applied path's distance to the nearest particle; NaN where none applied."""
    path = getattr(decision, "path", None)
    if applied and path is not None and math.isfinite(half):
        return float(nearest_distance(np.asarray(path)[None], positions, half)[0])
    return math.nan


def step_record(
    runner,
    tally: RunTally,
    s: StepSetting,
    obs: Observation,
    decision,
    out: ActOutcome,
    timing: StepTiming,
    *,
    predicted_trajectory,
    velocity: tuple[float, float],
) -> StepRecord:
    """The record of step `s`: the observation `obs`, the `decision` acted on, what the
    plant reported (`out`) and the `timing`; the step is counted in `tally` (closest
    pair, stalls, overruns, warnings) as it is recorded. `velocity` is (v, sd) when the
    step began; `predicted_trajectory` the model's, where `record_every` asks for it."""
    positions = obs.positions if obs.true_positions is None else obs.true_positions
    now = s.targets_now
    applied = bool(out.applied)
    closest = out.min_pair_distance
    if closest is None:
        closest = float(min_pair_distance(positions)) if len(positions) >= 2 else math.nan
    tally.acted(applied, timing.overrun, closest)
    warnings = obs.warnings + out.warnings
    tally.warn(s.step, warnings)
    aim = s.aim
    rise = out.peak_temperature_rise
    return StepRecord(
        step=s.step,
        time=s.t_obs,
        positions=positions,
        observed=obs.positions,
        targets=now,
        assignment=s.assignment if aim is None else aim.state.assignment,
        rms=runner.rms(positions, now),
        objective=float(getattr(decision, "current_objective", math.nan)),
        decision=decision,
        path_distance=_path_distance(
            decision, applied, positions, half_length(runner.controller, runner.plant)
        ),
        min_pair_distance=closest,
        elapsed=float(timing.elapsed),
        stalled_run=tally.stalled_run,
        trajectory=out.trajectory,
        predicted_trajectory=predicted_trajectory,
        applied=applied,
        true_positions=obs.true_positions,
        predicted_positions=getattr(decision, "predicted_positions", None),
        fresh=obs.fresh,
        warnings=warnings,
        decision_ms=timing.decision_ms,
        decision_time=timing.decision_time,
        detection_ms=obs.detection_ms,
        busy=float(timing.busy),
        overrun=bool(timing.overrun),
        rms_observed=runner.rms(obs.positions, now),
        frame=obs.frame,
        frame_time=obs.frame_time,
        exposure=obs.exposure,
        pixel_to_sample=obs.pixel_to_sample,
        program=out.program,
        velocity_factor=velocity[0],
        velocity_factor_sd=velocity[1],
        peak_temperature_rise=math.nan if rise is None else float(rise),
        goal=None if aim is None else aim.record(decision, applied, runner.controller),
        stuck=runner.stuck_beads,
    )
