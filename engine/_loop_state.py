"""What one `Runner` run keeps while it runs: the tally, a goal's aim, one step's setting.

The Runner (engine/_loop.py) owns the loop; these are the small pieces of state it passes
between its phases (observe, decide, act, record) and to the summary (engine/_loop_summary.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from tvflow.core import points

from ._goals import GoalState
from ._history import RECORDS_KEPT, RMS_KEPT, Decimated
from ._objective import min_pair_distance
from ._results import WARNINGS_KEPT, GoalRecord, RunStart, RunSummary, StepRecord


def checked_targets(targets) -> np.ndarray:
    """Target positions [µm] as a read-only float array, shape (N, 2); finite."""
    tgt = points("targets", targets, max_abs=None)
    tgt.setflags(write=False)
    return tgt


def model_param(controller, name: str):
    """The controller's flow-model parameter `name` (`controller.model.params.<name>`), or
    None where the controller has no model with it."""
    return getattr(getattr(getattr(controller, "model", None), "params", None), name, None)


def half_length(controller, plant) -> float:
    """[µm] the scan's half length: the controller model's, else the plant's, else NaN."""
    h = model_param(controller, "half_length")
    if h is None:
        h = getattr(plant, "half_length", None)
    return math.nan if h is None else float(h)


def velocity_state(calibration, controller) -> tuple[float, float]:
    """(v, sd): the online estimate, else the controller model's fixed v (sd NaN)."""
    if calibration is not None and getattr(calibration, "online", True):
        return float(calibration.velocity_factor), float(calibration.sd)
    v = model_param(controller, "velocity_factor")
    return (math.nan if v is None else float(v)), math.nan


class StepCallback:
    """A plain `on_step` function as a sink."""

    def __init__(self, fn: Callable[[StepRecord], None]) -> None:
        self.on_step = fn

    def on_start(self, start: RunStart) -> None:
        """Nothing: only steps are passed on."""

    def on_end(self, summary: RunSummary) -> None:
        """Nothing: only steps are passed on."""


class RunTally:
    """What the run has done so far: bounded histories (`Decimated`: every step up to
    their capacity, evenly decimated after) and counters; memory stays bounded however
    long the run."""

    def __init__(self) -> None:
        self.steps = 0
        self.records: Decimated[StepRecord] = Decimated(RECORDS_KEPT)
        self.rms_history: Decimated[float] = Decimated(RMS_KEPT)
        self.work: Decimated[int] = Decimated(RMS_KEPT)
        self.deadline_misses = 0
        self.closest = math.inf
        self.positions = np.zeros((0, 2))
        self.observed: np.ndarray | None = None
        self.stalled_run = self.stalled = self.overruns = 0
        self.glitches = self.glitches_in_row = 0
        self.warning_count = 0
        self.warnings: list[str] = []
        self.last: StepRecord | None = None

    def warn(self, step: int, texts) -> None:
        """Count warnings, and keep the first `WARNINGS_KEPT` of them ("step k: text")."""
        for text in texts:
            self.warning_count += 1
            if len(self.warnings) < WARNINGS_KEPT:
                self.warnings.append(f"step {step}: {text}")

    def seen(self, positions: np.ndarray, rms: float) -> None:
        """An observation's (true) positions [µm] (N, 2) and RMS distance [µm]."""
        self.positions = positions
        self.rms_history.append(rms)
        if len(positions) >= 2:
            self.closest = min(self.closest, float(min_pair_distance(positions)))

    def acted(self, applied: bool, overrun: bool, closest: float) -> None:
        """A step that acted: its closest pair [µm], whether its scan was applied and
        whether it overran the period; the glitch run ends."""
        self.closest = min(self.closest, closest)
        self.stalled_run = 0 if applied else self.stalled_run + 1
        self.stalled += not applied
        self.overruns += overrun
        self.glitches_in_row = 0


@dataclass(frozen=True, eq=False)
class GoalAim:
    """One observation's goal (a `GoalTracker`'s `GoalState`), in place of an assignment."""

    state: GoalState

    @classmethod
    def of(cls, tracker, controller, positions, t_obs: float, period: float) -> GoalAim:
        """The tracker's goal at this observation; its hard constraints go to the
        controller (`set_constraints`), which must take them where there are any."""
        state = tracker.observe(positions, t_obs, period=period)
        constrain = getattr(controller, "set_constraints", None)
        if constrain is not None:
            constrain(state.constraints)
        elif state.constraints.active:
            raise ValueError(
                "apart pairs and zones need a controller with set_constraints "
                f"(method 'mpc'), got {type(controller).__name__}"
            )
        return cls(state)

    def record(self, decision, applied: bool, controller) -> GoalRecord:
        """What the step's record keeps of the goal."""
        s = self.state
        rise = math.nan
        if applied and s.constraints.zones:
            segs = getattr(decision, "segments", None) or ()
            paths = [seg.path for seg in segs] or [decision.path]
            rise = s.constraints.zone_rise(np.array(paths), controller.model.params)
        return GoalRecord(
            stage=s.stage,
            placed=s.placed,
            centre=s.centre,
            rotation=s.rotation,
            tracking_error=s.tracking_error,
            zone_temperature_rise=rise,
        )


@dataclass(frozen=True)
class StepSetting:
    """One step's fixed setting, shared by its phases (decide, act, record).

    Attributes:
        step: the step's index k.
        t_obs: [s] the plant's time of the observation.
        targets: [µm] the targets the controller steers to, (M, 2).
        assignment: particle i's index into `targets`, (N,).
        aim: the goal's aim, or None for plain targets.
        period: [s] the plant's period.
        wall0: [s] `time.perf_counter()` when the decision began.
        deadline: the loop's deadline for the decision (perf_counter seconds), or None.
        measured: whether decisions are charged their measured wall time.
        fixed: [s] the fixed decision time (0 when measured).
    """

    step: int
    t_obs: float
    targets: np.ndarray
    assignment: np.ndarray
    aim: GoalAim | None
    period: float
    wall0: float
    deadline: float | None
    measured: bool
    fixed: float

    @property
    def targets_now(self) -> np.ndarray:
        """Each particle's target now [µm], (N, 2)."""
        if self.aim is None:
            return self.targets[self.assignment]
        return self.aim.state.targets
