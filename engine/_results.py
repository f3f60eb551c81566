"""The one vocabulary of a run, for the simulated sample, a rig and a replay alike:
`RunStart`, `StepRecord`, `RunSummary` (whose `to_dict()` is every
command's `--json`), the `Sink` protocol and a `MemorySink`."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from tvflow.core import StopReason, frozen_array, segments_json

from ._objective import min_pair_distance


@dataclass(frozen=True, eq=False)
class RunStart:
    """Handed to `Sink.on_start` after the first observation, before the first step.

    Attributes:
        targets: target positions [µm], shape (N, 2), in the order given.
        positions: true initial positions [µm], shape (N, 2) (observed where unknown).
        observed: initial observed positions [µm], shape (N, 2).
        period: the feedback period [s].
        half_length: l [µm], half the scan path length (to draw paths).
        window: (xmin, ymin, xmax, ymax) [µm] of the path centres, or None.
        method: the controller method, or None.
        time: the plant's clock at the first observation [s].
        pixel_to_sample: the camera's pixel → µm affine, shape (2, 3), where there is one.
        info: free-form settings of the run (seed, scenario name, ...), JSON-ready.
    """

    targets: np.ndarray
    positions: np.ndarray
    observed: np.ndarray
    period: float
    half_length: float
    window: tuple[float, float, float, float] | None
    method: str | None
    time: float = 0.0
    pixel_to_sample: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("targets", "positions", "observed", "pixel_to_sample"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))


@dataclass(frozen=True, eq=False)
class GoalRecord:
    """What a step's record keeps of a goal beyond fixed targets (`GoalTracker`).

    Attributes:
        stage: the stage index the step was steered to.
        placed: the placed pattern [µm], shape (M, 2) (M = 0 without a pattern).
        centre: the pattern's placed centre [µm] (2,), NaN without a pattern.
        rotation: its rotation [rad].
        tracking_error: per transport path, the bead's distance to its target [µm].
        zone_temperature_rise: the largest rise at the protected zones under the applied
            scans [K] (NaN without zones or without a scan).
    """

    stage: int
    placed: np.ndarray
    centre: np.ndarray
    rotation: float
    tracking_error: tuple[float, ...] = ()
    zone_temperature_rise: float = math.nan

    def __post_init__(self) -> None:
        object.__setattr__(self, "placed", frozen_array(self.placed))
        object.__setattr__(self, "centre", frozen_array(self.centre))

    def to_dict(self) -> dict:
        """The placement as JSON: {"centre_um", "rotation_rad", "points_um"}, or None
        without a pattern."""
        if not len(self.placed):
            return {}
        return {
            "centre_um": [float(v) for v in self.centre],
            "rotation_rad": float(self.rotation),
            "points_um": self.placed.tolist(),
        }


@dataclass(frozen=True, eq=False)
class StepRecord:
    """One step of the loop, as the sinks see it.

    Attributes:
        step: step index, 0-based.
        time: the plant's clock at the observation [s].
        positions: true positions at the observation [µm], shape (N, 2) (the observed
            ones where the truth is unknown).
        observed: observed positions the decision was made on [µm], shape (N, 2).
        targets: the target of each particle under this step's assignment [µm], (N, 2).
        assignment: particle i goes to target ``assignment[i]`` (of the run's targets), (N,).
        rms: RMS distance to the assigned targets at the observation, true where known [µm].
        objective: σ at the observed positions (NaN where the controller does not say).
        decision: the controller's decision (`Decision`, or any object with `.path`,
            `.duration`).
        path_distance: distance from the chosen scan segment to the nearest particle
            (true positions) [µm]; NaN when no scan was applied.
        min_pair_distance: smallest pair distance during the step (true frames where
            known) [µm].
        elapsed: how long the step took, observation to the next observation [s].
        stalled_run: consecutive steps without a scan up to and including this one.
        trajectory: true positions during the step [µm], shape (N, K, 2), where known.
        predicted_trajectory: the model's trajectory of the chosen path [µm], shape
            (N, n // record_every + 1, 2), when `RunParams.record_every` is set; else None.
        applied: a scan ran (False: the decision was idle, or the plant refused it);
            None: whether the decision has a path.
        true_positions: the true positions at the observation [µm] (N, 2), or None.
        predicted_positions: where the controller predicted the particles after the
            chosen scan [µm] (N, 2), in the order of `observed`; None where it does not say.
        fresh: per bead, detected in this frame (N,) bool, or None (all fresh).
        warnings: detection, tracking and plant warnings of this step.
        decision_ms: decision wall time [ms].
        decision_time: the decision time charged to the plant's clock [s].
        detection_ms: detection wall time [ms], or None.
        busy: decision plus scan time from the frame [s].
        overrun: `busy` exceeded the period.
        rms_observed: RMS of the observed positions to their assigned targets [µm].
        frame: the camera image the decision was made on (H, W), or None. Not kept in
            `RunSummary.records`.
        pixel_to_sample: the camera's pixel → µm affine (2, 3), or None.
        program: what the plant applied (e.g. a hardware `ScanProgram`), or None.
        velocity_factor: the model's v this step was decided with: the online estimate
            (`[model] calibrate = "online"`), else the model's fixed v.
        velocity_factor_sd: the standard deviation of that estimate (NaN when fixed).
        peak_temperature_rise: the largest temperature rise [K] any particle saw during
            the step, from the plant (NaN where the plant does not say).
        frame_time: when `frame` was exposed, on the plant's clock [s] (a camera's
            hardware or driver timestamp where it gives one), or None.
        exposure: the exposure time of `frame` [s], or None.
        goal: stage, placement, tracking errors and zone heating (`GoalRecord`) when the
            run has a goal beyond fixed targets; else None.
        stuck: indices of the beads found stuck up to this step (`StuckDetector`): each
            is steered to stay (its `targets` row is where it was observed) and left out
            of `rms` and `rms_observed`.
    """

    step: int
    time: float
    positions: np.ndarray
    observed: np.ndarray
    targets: np.ndarray
    assignment: np.ndarray
    rms: float
    objective: float
    decision: Any
    path_distance: float
    min_pair_distance: float
    elapsed: float
    stalled_run: int
    trajectory: np.ndarray | None = None
    predicted_trajectory: np.ndarray | None = None
    applied: bool | None = None
    true_positions: np.ndarray | None = None
    predicted_positions: np.ndarray | None = None
    fresh: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    decision_ms: float = math.nan
    decision_time: float = 0.0
    detection_ms: float | None = None
    busy: float = math.nan
    overrun: bool = False
    rms_observed: float = math.nan
    frame: np.ndarray | None = None
    pixel_to_sample: np.ndarray | None = None
    program: object | None = None
    velocity_factor: float = math.nan
    velocity_factor_sd: float = math.nan
    peak_temperature_rise: float = math.nan
    frame_time: float | None = None
    exposure: float | None = None
    goal: GoalRecord | None = None
    stuck: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "stuck", tuple(int(i) for i in self.stuck))
        for name in (
            "positions",
            "observed",
            "targets",
            "trajectory",
            "predicted_trajectory",
            "true_positions",
            "predicted_positions",
            "pixel_to_sample",
        ):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))
        object.__setattr__(self, "assignment", frozen_array(self.assignment, np.intp))
        object.__setattr__(self, "fresh", frozen_array(self.fresh, bool))
        if self.applied is None:
            object.__setattr__(self, "applied", getattr(self.decision, "path", None) is not None)

    @property
    def stalled(self) -> bool:
        """True when the step applied no scan."""
        return not self.applied


def _finite(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _median(values) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(values) if values else None


WARNINGS_KEPT = 200
"""At most this many warning lines are kept in a `RunSummary` (the count is exact)."""


@dataclass(frozen=True, eq=False)
class RunSummary:
    """How a run went; `to_dict()` is the `--json` of `simulate`, `run` and `replay`.

    Attributes:
        converged: whether the observed RMS fell below `stop_rms`.
        stop_reason: a `StopReason` value.
        steps: steps taken.
        stalled_steps: steps that applied no scan.
        records: one `StepRecord` per step (without camera frames).
        rms_history: RMS [µm] at each observation (true where known), shape (steps + 1,),
            the initial one first (shorter when the run ended by an error).
        final_positions: true positions at the end [µm], shape (N, 2) (observed where the
            truth is unknown).
        final_rms: RMS distance at the end [µm].
        min_pair_distance: smallest pair distance over the whole run [µm].
        sim_time: the plant's clock from the first observation to the end [s].
        wall_time: wall-clock time of the run [s].
        overruns: steps whose decision plus scan outlasted the period.
        glitches: steps skipped by a recoverable glitch (a dropped frame).
        warning_count: warnings over the run.
        warnings: the first `WARNINGS_KEPT` of them, "step k: text".
        error: the error's message when `stop_reason` is "error", else None.
        seed: the run's seed, where it has one.
        scenario: the scenario's name, where there is one.
        method: the controller method, where known.
        extra: more JSON keys (a replay's), merged into `to_dict()`.
        final_observed: the last observed positions [µm] (N, 2), or None.
        velocity_factor_final: the model's v at the end (the online estimate after the
            last observation, or the fixed v); NaN where unknown.
        velocity_factor_sd_final: its standard deviation (NaN when not estimated).
        redecisions: pipelined steps whose plan missed and were decided afresh.
        scan_length: 2l [µm], the scan path length (for `segments_history`), or NaN.
        deadline_misses: decisions that returned more than 10 ms past their deadline.
        work_history: candidates (or outcomes) of the full decision behind each step,
            every `rms_history_stride`-th step.
        history_stride: steps between the kept `records` (1 up to `RECORDS_KEPT` steps;
            the per-step histories of `to_dict` come from them).
        rms_history_stride: steps between the kept `rms_history` entries (1 up to
            `RMS_KEPT` steps).
        latency: the median age of the frames when they reached the controller [s]
            (`[run] latency`, or the plant's stamps); their positions were carried
            forward through the scans run since.
        latency_compensated: observations carried forward through some scan.
    """

    converged: bool
    stop_reason: str
    steps: int
    stalled_steps: int
    records: tuple[StepRecord, ...]
    rms_history: np.ndarray
    final_positions: np.ndarray
    final_rms: float
    min_pair_distance: float
    sim_time: float
    wall_time: float
    overruns: int = 0
    glitches: int = 0
    warning_count: int = 0
    warnings: tuple[str, ...] = ()
    error: str | None = None
    seed: int | None = None
    scenario: str | None = None
    method: str | None = None
    extra: dict = field(default_factory=dict)
    final_observed: np.ndarray | None = None
    velocity_factor_final: float = math.nan
    velocity_factor_sd_final: float = math.nan
    redecisions: int = 0
    scan_length: float = math.nan
    deadline_misses: int = 0
    work_history: tuple[int, ...] = ()
    history_stride: int = 1
    rms_history_stride: int = 1
    latency: float = 0.0
    latency_compensated: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "rms_history", frozen_array(self.rms_history))
        object.__setattr__(self, "final_positions", frozen_array(self.final_positions))
        object.__setattr__(self, "final_observed", frozen_array(self.final_observed))

    def to_dict(self) -> dict:
        """The JSON-ready summary (the `--json` contract; NaN and empty medians are null).

        Keys: scenario, method, seed, converged, stop_reason, steps, stalled_steps,
        final_rms_um, rms_history_um (initial state first, one value per step after it),
        rms_observed_history_um, objective_history, min_pair_distance_um (over the whole
        run, frames during the scans included where known), min_pair_distance_observed_um
        (at the observations only, as the paper's Fig. 2d/e), path_distance_history_um
        (null when no scan), duration_history_s (0 when no scan), decision_ms_history,
        candidates_history, decision_ms_median, decision_ms_max, candidates_median,
        detection_ms_median, overruns, glitches, warning_count, warnings, error,
        sim_time_s, wall_time_s, final_positions_um; velocity_factor_history (the model's
        v each step was decided with: the online estimate, or the fixed v),
        velocity_factor_sd_history, velocity_factor_final, velocity_factor_sd_final (null
        when not estimated), period_median_s (median step duration on the plant's clock),
        busy_median_s, redecisions; segments_history (per step, the
        scan program applied: a list of {"centre" [x, y] µm, "angle" rad, "length" µm,
        "duration" s}, [] when no scan), max_particle_temperature_rise_k (the hottest any
        particle got, from the plant; null where it does not say), stall_reason (when the
        run stopped stalled: why, and what to change; else null) and
        stall_reasons_history (per step, null when a scan ran); stage_history (per step,
        the stage index steered to; null without a goal), tracking_error_history_um (per
        step, each transport path's bead-to-target distance), placement_history (per step,
        {"centre_um", "rotation_rad", "points_um"} of the placed pattern, {} without one),
        max_zone_temperature_rise_k (the hottest a protected zone got under the applied
        scans; null without zones); deadline_misses
        (decisions more than 10 ms past their deadline), work_history (candidates or
        outcomes of the full decision behind each step) and work_median; history_stride
        and rms_history_stride (steps between kept history entries: 1 unless the run was
        longer than the Runner keeps, then the histories are evenly decimated and the
        JSONL holds every step); latency_s (the median age of the frames when they
        reached the controller) and latency_compensated_steps (observations carried
        forward through the scans run since their frame); plus `extra`.
        """
        recs = self.records
        return {
            **self._outcome_keys(),
            **_decision_keys(recs),
            **self._run_keys(),
            **_scan_keys(recs, self.scan_length, stalled=self.stop_reason == _STALLED),
            **_goal_keys(recs),
            **self.extra,
        }

    def _outcome_keys(self) -> dict:
        """Where the run got: its identity, stop, RMS and distance histories."""
        recs = self.records
        observed_pairs = [float(min_pair_distance(r.positions)) for r in recs]
        if len(self.final_positions) >= 2:
            observed_pairs.append(float(min_pair_distance(self.final_positions)))
        return {
            "scenario": self.scenario,
            "method": self.method,
            "seed": None if self.seed is None else int(self.seed),
            "converged": bool(self.converged),
            "stop_reason": str(self.stop_reason),
            "steps": int(self.steps),
            "stalled_steps": int(self.stalled_steps),
            "final_rms_um": _finite(self.final_rms),
            "rms_history_um": [_finite(x) for x in self.rms_history],
            "rms_observed_history_um": [_finite(r.rms_observed) for r in recs],
            "objective_history": [_finite(r.objective) for r in recs],
            "min_pair_distance_um": _finite(self.min_pair_distance),
            "min_pair_distance_observed_um": _finite(min(observed_pairs, default=math.nan)),
            "path_distance_history_um": [_finite(r.path_distance) for r in recs],
            "duration_history_s": [float(r.decision.duration) if r.applied else 0.0 for r in recs],
        }

    def _run_keys(self) -> dict:
        """How the run went: counts, times, the velocity factor, timing medians, strides."""
        recs = self.records
        return {
            "overruns": int(self.overruns),
            "glitches": int(self.glitches),
            "warning_count": int(self.warning_count),
            "warnings": list(self.warnings),
            "error": self.error,
            "sim_time_s": float(self.sim_time),
            "wall_time_s": float(self.wall_time),
            "final_positions_um": self.final_positions.tolist(),
            "velocity_factor_history": [_finite(r.velocity_factor) for r in recs],
            "velocity_factor_sd_history": [_finite(r.velocity_factor_sd) for r in recs],
            "velocity_factor_final": _finite(self.velocity_factor_final),
            "velocity_factor_sd_final": _finite(self.velocity_factor_sd_final),
            "period_median_s": _median([r.elapsed for r in recs]),
            "busy_median_s": _median([r.busy for r in recs]),
            "redecisions": int(self.redecisions),
            "deadline_misses": int(self.deadline_misses),
            "work_history": [int(w) for w in self.work_history],
            "work_median": _median(list(self.work_history)),
            "history_stride": int(self.history_stride),
            "rms_history_stride": int(self.rms_history_stride),
            "latency_s": _finite(self.latency),
            "latency_compensated_steps": int(self.latency_compensated),
        }


_STALLED = StopReason.STALLED.value


def _decision_keys(recs) -> dict:
    """The decisions' times [ms] and sizes (candidates), per step and their medians."""
    decision_ms = [float(r.decision_ms) for r in recs]
    candidates = [getattr(r.decision, "candidates_evaluated", None) for r in recs]
    return {
        "decision_ms_history": decision_ms,
        "candidates_history": candidates,
        "decision_ms_median": _median(decision_ms),
        "decision_ms_max": _finite(max(decision_ms, default=math.nan)),
        "candidates_median": _median([c for c in candidates if c is not None]),
        "detection_ms_median": _median([r.detection_ms for r in recs]),
    }


def _scan_keys(recs, scan_length: float, *, stalled: bool) -> dict:
    """The applied scans (segments, the hottest particle) and why steps stalled."""
    rises = (r.peak_temperature_rise for r in recs if math.isfinite(r.peak_temperature_rise))
    return {
        "segments_history": [
            segments_json(r.decision, length=scan_length) if r.applied else [] for r in recs
        ],
        "max_particle_temperature_rise_k": _finite(max(rises, default=math.nan)),
        "stall_reason": (
            getattr(recs[-1].decision, "stall_reason", None) if recs and stalled else None
        ),
        "stall_reasons_history": [
            None if r.applied else getattr(r.decision, "stall_reason", None) for r in recs
        ],
    }


def _goal_keys(recs) -> dict:
    """The JSON keys of goals beyond fixed targets (`GoalRecord`)."""
    goals = [r.goal for r in recs]
    rises = [g.zone_temperature_rise for g in goals if g is not None]
    return {
        "stage_history": [None if g is None else int(g.stage) for g in goals],
        "tracking_error_history_um": [
            [] if g is None else [float(e) for e in g.tracking_error] for g in goals
        ],
        "placement_history": [{} if g is None else g.to_dict() for g in goals],
        "max_zone_temperature_rise_k": _finite(
            max((x for x in rises if math.isfinite(x)), default=math.nan)
        ),
    }


class Sink(Protocol):
    """Receives the run as it happens (a logger, a viewer, a recorder). Every method is
    optional. `on_end` is called however the run ends, once `on_start` was called."""

    def on_start(self, start: RunStart) -> None: ...

    def on_step(self, record: StepRecord) -> None: ...

    def on_end(self, summary: RunSummary) -> None: ...


class MemorySink:
    """Keeps the start, every record and the summary (tests, notebooks)."""

    def __init__(self) -> None:
        self.start: RunStart | None = None
        self.records: list[StepRecord] = []
        self.summary: RunSummary | None = None

    @property
    def started(self) -> bool:
        return self.start is not None

    def on_start(self, start: RunStart) -> None:
        self.start = start

    def on_step(self, record: StepRecord) -> None:
        self.records.append(record)

    def on_end(self, summary: RunSummary) -> None:
        self.summary = summary
