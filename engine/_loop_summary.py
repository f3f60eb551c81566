"""How a `Runner` run starts and ends: the `RunStart` the sinks get first, the stop
conditions checked before every decision, the `RunSummary` built however the run ended,
and every started sink's `on_end`."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np
from tvflow.core import Observation, StopReason

from ._loop_state import RunTally, half_length, velocity_state
from ._results import RunStart, RunSummary
from ._run_params import RunParams


def run_start(runner, obs: Observation, t_obs: float, targets: np.ndarray) -> RunStart:
    """What the sinks get before the first step: `targets` [µm] (M, 2), the first
    observation `obs` at the plant's time `t_obs` [s], and the runner's settings."""
    ctl = getattr(runner.controller, "params", None)
    info = dict(runner.info)
    if runner.seed is not None:
        info.setdefault("seed", runner.seed)
    if runner.scenario is not None:
        info.setdefault("scenario", runner.scenario)
    return RunStart(
        targets=targets,
        positions=obs.positions if obs.true_positions is None else obs.true_positions,
        observed=obs.positions,
        period=float(runner.plant.period),
        half_length=half_length(runner.controller, runner.plant),
        window=getattr(ctl, "window", None),
        method=getattr(ctl, "method", None),
        time=t_obs,
        pixel_to_sample=obs.pixel_to_sample,
        info=info,
    )


def stop_reason(
    params: RunParams, plant, tally: RunTally, *, converged: bool, cancelled: bool, wall0: float
) -> StopReason | None:
    """Why the run stops before its next decision, or None to go on; in this order:
    converged (the observed RMS below `stop_rms`, or the goal's last stage held),
    stalled, the plant's record at its end, out of steps, cancelled, out of time (since
    `wall0`, `time.perf_counter()` seconds)."""
    if converged:
        return StopReason.CONVERGED
    if params.max_stalled_steps and tally.stalled_run >= params.max_stalled_steps:
        return StopReason.STALLED
    if getattr(plant, "exhausted", False):
        return StopReason.END_OF_RECORD
    if tally.steps >= params.max_steps:
        return StopReason.MAX_STEPS
    if cancelled:
        return StopReason.CANCELLED
    if params.timeout is not None and time.perf_counter() - wall0 > params.timeout:
        return StopReason.TIMEOUT
    return None


def run_summary(
    runner, tally: RunTally, reason, error: str | None, sim_time: float, wall0: float
) -> RunSummary:
    """The run's summary: `tally`, the stop `reason`, the `error` that ended it (or None),
    the plant's time spent `sim_time` [s] and the wall clock's start `wall0`
    (`time.perf_counter()` seconds)."""
    ctl = getattr(runner.controller, "params", None)
    v, v_sd = velocity_state(runner.calibration, runner.controller)
    return RunSummary(
        converged=reason is StopReason.CONVERGED,
        stop_reason=StopReason(reason).value,
        steps=tally.steps,
        stalled_steps=tally.stalled,
        records=tuple(tally.records),
        rms_history=np.array(tally.rms_history.to_list()),
        final_positions=tally.positions,
        final_rms=tally.rms_history[-1] if len(tally.rms_history) else math.nan,
        min_pair_distance=tally.closest if math.isfinite(tally.closest) else math.nan,
        sim_time=float(sim_time),
        wall_time=time.perf_counter() - wall0,
        overruns=tally.overruns,
        glitches=tally.glitches,
        warning_count=tally.warning_count,
        warnings=tuple(tally.warnings),
        error=error,
        seed=runner.seed,
        scenario=runner.scenario,
        method=getattr(ctl, "method", None),
        final_observed=tally.observed,
        extra={
            **plant_extra(runner.plant),
            **sink_extra(runner.sinks),
            **({} if runner.stuck is None else runner.stuck.summary_extra()),
        },
        velocity_factor_final=v,
        velocity_factor_sd_final=v_sd,
        redecisions=0 if runner.pipeline is None else int(runner.pipeline.redecisions),
        scan_length=2.0 * half_length(runner.controller, runner.plant),
        deadline_misses=tally.deadline_misses,
        work_history=tuple(tally.work),
        history_stride=tally.records.stride,
        rms_history_stride=tally.rms_history.stride,
        latency=runner.latency.median_age,
        latency_compensated=runner.latency.compensated,
    )


def plant_extra(plant) -> dict:
    """A plant's own summary keys (`summary_extra()`, e.g. a rig's blind steps)."""
    fn = getattr(plant, "summary_extra", None)
    if fn is None:
        return {}
    try:
        return dict(fn())
    except Exception as exc:  # a summary must not fail on a plant's extras
        return {"summary_extra_error": f"{type(exc).__name__}: {exc}"}


def sink_extra(sinks: Sequence) -> dict:
    """The sinks' own summary keys (`summary_extra()`, e.g. frames_dropped), asked
    before any `on_end`, so that every sink's end sees them."""
    out: dict = {}
    for sink in sinks:
        fn = getattr(sink, "summary_extra", None)
        if fn is None:
            continue
        try:
            out.update(fn())
        except Exception as exc:  # a summary must not fail on a sink's extras
            out[f"{type(sink).__name__}_extra_error"] = f"{type(exc).__name__}: {exc}"
    return out


def end_sinks(started: Sequence, summary: RunSummary | None, reason) -> None:
    """Every started sink's `on_end(summary)`; the first sink error is raised after all
    have run, unless the run already ends with an error or an interrupt."""
    first: Exception | None = None
    for sink in started:
        fn = getattr(sink, "on_end", None)
        if fn is None:
            continue
        try:
            fn(summary)
        except Exception as exc:  # every sink gets its on_end; the first error wins
            first = first or exc
    if first is not None and reason not in (StopReason.ERROR, StopReason.INTERRUPTED):
        raise first
