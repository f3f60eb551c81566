"""The step loop: observe, assign, decide, act, record — and the records it produces.

`run_loop` drives any sample that implements the `Sample` protocol (the simulated sample, or
a microscope) with any `Controller`, and hands every step to the sinks as a `StepRecord`.
"""

from __future__ import annotations

import enum
import math
import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ._assignment import assign
from ._decision import Decision
from ._geometry import nearest_distance
from ._objective import min_pair_distance, rms_distance


class StopReason(str, enum.Enum):
    """Why a run ended."""

    CONVERGED = "converged"
    """The observed RMS distance fell below `stop_rms`."""
    MAX_STEPS = "max-steps"
    """`max_steps` steps were taken."""
    STALLED = "stalled"
    """`max_stalled_steps` consecutive steps applied no scan."""


MEASURED = "measured"
"""`RunParams.decision_time` value: let the plant wait for the measured wall time."""


@dataclass(frozen=True)
class RunParams:
    """When a run stops, and what it records.

    Attributes:
        max_steps: the most steps taken.
        stop_rms: [µm] stop as soon as the observed RMS distance is below this.
        max_stalled_steps: stop after this many consecutive stalled steps; 0 = never.
        decision_time: [s] how long the plant waits for each decision (laser off, particles
            diffusing): a fixed number keeps seeded runs exactly reproducible;
            "measured" uses each decision's wall time, as in the lab.
        record_every: if set (scans), each record holds the model's predicted trajectory
            of the chosen path, a frame every `record_every` scans.
    """

    max_steps: int = 200
    stop_rms: float = 0.5
    max_stalled_steps: int = 20
    decision_time: float | str = 0.0
    record_every: int | None = None

    def __post_init__(self) -> None:
        for name, lo in (("max_steps", 0), ("max_stalled_steps", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
                raise ValueError(f"RunParams.{name} must be an integer >= {lo}, got {v!r}")
            object.__setattr__(self, name, int(v))
        v = self.stop_rms
        if (
            isinstance(v, bool)
            or not isinstance(v, numbers.Real)
            or not (math.isfinite(v) and v >= 0)
        ):
            raise ValueError(f"RunParams.stop_rms must be a finite number >= 0 µm, got {v!r}")
        object.__setattr__(self, "stop_rms", float(v))
        v = self.decision_time
        if v != MEASURED:
            if (
                isinstance(v, bool)
                or not isinstance(v, numbers.Real)
                or not (math.isfinite(v) and v >= 0)
            ):
                raise ValueError(
                    f"RunParams.decision_time must be a number >= 0 s or {MEASURED!r}, got {v!r}"
                )
            object.__setattr__(self, "decision_time", float(v))
        v = self.record_every
        if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1):
            raise ValueError(f"RunParams.record_every must be an integer >= 1 or None, got {v!r}")


class Sample(Protocol):
    """What the loop drives: a simulated sample, or a microscope."""

    time: float
    """Time since the start [s]."""

    def observe(self) -> np.ndarray:
        """Detected positions [µm], shape (N, 2)."""

    def true_positions(self) -> np.ndarray | None:
        """True positions [µm], shape (N, 2), where known (simulation); else None."""

    def advance(self, path, *, scan_count: int, duration: float, decision_time: float):
        """Apply one step; returns an object with `elapsed` [s], `trajectory` (N, K, 2) and
        `min_pair_distance` [µm] (or None where unknown)."""


def _frozen(a):
    if a is None:
        return None
    a = np.array(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class RunStart:
    """Handed to `Sink.on_start` before the first step.

    Attributes:
        targets: target positions [µm], shape (N, 2), in the order given.
        positions: true initial positions [µm], shape (N, 2) (observed where unknown).
        observed: initial observed positions [µm], shape (N, 2).
        period: the feedback period [s].
        half_length: l [µm], half the scan path length (to draw paths).
        window: (xmin, ymin, xmax, ymax) [µm] of the path centres.
        method: the controller method.
    """

    targets: np.ndarray
    positions: np.ndarray
    observed: np.ndarray
    period: float
    half_length: float
    window: tuple[float, float, float, float]
    method: str

    def __post_init__(self) -> None:
        for name in ("targets", "positions", "observed"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))


@dataclass(frozen=True, eq=False)
class StepRecord:
    """One step of the loop, as the sinks see it.

    Attributes:
        step: step index, 0-based.
        time: simulated (or lab) time at the observation [s].
        positions: true positions at the observation [µm], shape (N, 2).
        observed: observed positions the decision was made on [µm], shape (N, 2).
        targets: the target of each particle under this step's assignment [µm], (N, 2).
        assignment: particle i goes to target ``assignment[i]`` (of the run's targets), (N,).
        rms: true RMS distance to the assigned targets at the observation [µm].
        objective: σ at the observed positions.
        decision: the controller's `Decision`.
        path_distance: distance from the chosen scan segment to the nearest particle
            (true positions) [µm]; NaN when stalled.
        min_pair_distance: smallest pair distance during the step (true frames) [µm].
        elapsed: how long the step took [s].
        stalled_run: consecutive stalled steps up to and including this one.
        trajectory: true positions during the step [µm], shape (N, K, 2).
        predicted_trajectory: the model's trajectory of the chosen path [µm], shape
            (N, n // record_every + 1, 2), when `RunParams.record_every` is set; else None.
    """

    step: int
    time: float
    positions: np.ndarray
    observed: np.ndarray
    targets: np.ndarray
    assignment: np.ndarray
    rms: float
    objective: float
    decision: Decision
    path_distance: float
    min_pair_distance: float
    elapsed: float
    stalled_run: int
    trajectory: np.ndarray | None = None
    predicted_trajectory: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in (
            "positions",
            "observed",
            "targets",
            "assignment",
            "trajectory",
            "predicted_trajectory",
        ):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    @property
    def stalled(self) -> bool:
        """True when the step applied no scan."""
        return self.decision.stalled


@dataclass(frozen=True, eq=False)
class RunResult:
    """The outcome of `run_loop`.

    Attributes:
        converged: whether the observed RMS fell below `stop_rms`.
        stop_reason: a `StopReason` value.
        steps: steps taken.
        stalled_steps: steps that applied no scan.
        records: one `StepRecord` per step.
        rms_history: true RMS [µm] at each observation, shape (steps + 1,), initial first.
        final_positions: true positions at the end [µm], shape (N, 2).
        final_rms: true RMS distance at the end [µm].
        min_pair_distance: smallest pair distance over the whole run [µm].
        sim_time: simulated time [s].
        wall_time: wall-clock time of the run [s].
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


class Sink(Protocol):
    """Receives the run as it happens (a logger, a viewer). Every method is optional."""

    def on_start(self, start: RunStart) -> None: ...

    def on_step(self, record: StepRecord) -> None: ...

    def on_end(self, result: RunResult) -> None: ...


class _StepCallback:
    """A plain `on_step` function as a sink."""

    def __init__(self, fn: Callable[[StepRecord], None]) -> None:
        self.on_step = fn

    def on_start(self, start: RunStart) -> None:
        """Nothing: only steps are passed on."""

    def on_end(self, result: RunResult) -> None:
        """Nothing: only steps are passed on."""


def _notify(sinks, method: str, arg) -> None:
    for sink in sinks:
        fn = getattr(sink, method, None)
        if fn is not None:
            fn(arg)


def run_loop(
    sample,
    controller,
    targets,
    *,
    params: RunParams | None = None,
    sinks: Sequence[Sink] = (),
    on_step: Callable[[StepRecord], None] | None = None,
) -> RunResult:
    """Observe, assign, decide, act and record until converged, out of steps, or stalled.

    Args:
        sample: a `Sample` (e.g. `SimulatedSample`).
        controller: a `Controller` (its `propose(observed, targets, assignment=...)`).
        targets: target positions [µm], shape (N, 2).
        params: stopping and recording.
        sinks: objects with optional `on_start`, `on_step`, `on_end` methods.
        on_step: a plain callback, called after the sinks for every record.

    The stop test uses the observed RMS (all a real loop knows); the records and the
    result report the true RMS where the sample knows it.
    """
    params = params or RunParams()
    tgt = np.asarray(targets, dtype=np.float64)
    sinks = [*sinks]
    if on_step is not None:
        sinks.append(_StepCallback(on_step))
    wall0 = time.perf_counter()
    half_length = controller.model.params.half_length

    def look():
        obs = sample.observe()
        true = sample.true_positions()
        true = obs if true is None else true
        a = assign(obs, tgt)
        return obs, true, a

    observed, positions, assignment = look()
    if len(observed) != len(tgt):
        raise ValueError(
            f"the sample has {len(observed)} particles but there are {len(tgt)} targets"
        )
    _notify(
        sinks,
        "on_start",
        RunStart(
            targets=tgt,
            positions=positions,
            observed=observed,
            period=controller.period,
            half_length=half_length,
            window=controller.params.window,
            method=controller.params.method,
        ),
    )
    rms_history = [float(rms_distance(positions, tgt[assignment]))]
    closest = float(min_pair_distance(positions))
    records: list[StepRecord] = []
    stalled_run = stalled_total = 0
    while True:
        if float(rms_distance(observed, tgt[assignment])) < params.stop_rms:
            reason = StopReason.CONVERGED
            break
        if params.max_stalled_steps and stalled_run >= params.max_stalled_steps:
            reason = StopReason.STALLED
            break
        if len(records) >= params.max_steps:
            reason = StopReason.MAX_STEPS
            break
        t_obs = sample.time
        decision = controller.propose(observed, tgt, assignment=assignment)
        predicted = None
        if params.record_every is not None:
            predicted = controller.predicted_trajectory(
                observed, decision, record_every=params.record_every
            )
        wait = (
            decision.decision_ms / 1e3 if params.decision_time == MEASURED else params.decision_time
        )
        if decision.stalled:
            stalled_run += 1
            stalled_total += 1
            dist = math.nan
        else:
            stalled_run = 0
            dist = float(nearest_distance(decision.path[None], positions, half_length)[0])
        outcome = sample.advance(
            decision.path,
            scan_count=decision.scan_count,
            duration=decision.duration,
            decision_time=wait,
        )
        step_closest = outcome.min_pair_distance
        if step_closest is None:
            step_closest = float(min_pair_distance(positions))
        closest = min(closest, step_closest)
        record = StepRecord(
            step=len(records),
            time=t_obs,
            positions=positions,
            observed=observed,
            targets=tgt[assignment],
            assignment=assignment,
            rms=rms_history[-1],
            objective=decision.current_objective,
            decision=decision,
            path_distance=dist,
            min_pair_distance=step_closest,
            elapsed=outcome.elapsed,
            stalled_run=stalled_run,
            trajectory=outcome.trajectory,
            predicted_trajectory=predicted,
        )
        records.append(record)
        _notify(sinks, "on_step", record)
        observed, positions, assignment = look()
        rms_history.append(float(rms_distance(positions, tgt[assignment])))
        closest = min(closest, float(min_pair_distance(positions)))
    result = RunResult(
        converged=reason is StopReason.CONVERGED,
        stop_reason=reason.value,
        steps=len(records),
        stalled_steps=stalled_total,
        records=tuple(records),
        rms_history=_frozen(np.array(rms_history)),
        final_positions=_frozen(positions),
        final_rms=rms_history[-1],
        min_pair_distance=closest,
        sim_time=sample.time,
        wall_time=time.perf_counter() - wall0,
    )
    _notify(sinks, "on_end", result)
    return result
