"""Replay: re-decide every step of a recorded run and compare with what was decided.

`ReplayPlant` is a `Plant` that plays a `RecordedRun` back: each `observe` returns the
recorded observation of the next step, each `act` moves on (the recorded world does not
depend on the new decision). The `Runner` drives it like any plant, so a replay re-decides
step k on exactly the positions step k's decision was made on. A served session's
``targets`` lines come back with the observations they applied to (the targets, and the
goal rebuilt from its keys as the bridge parsed it), so the replay steers as the bridge did.

`replay_run` does that with the recorded controller (the header's scenario and seed) or
another scenario's, and reports per step:

- ``match``: the re-decision is identical to the recorded one (its segments: centre,
  angle, duration and scan count exactly equal, or both idle). With the recorded scenario
  and seed every step matches: the controller's random stream is one continuous stream
  from the seed, consumed in the same order (see `_recording.py`).
- ``residual``: the model's residual, observed positions at step k+1 minus the positions
  the replay controller's model predicts for step k's recorded (applied) scan from step k's
  observation [µm] (N, 2); None where no scan ran or the next observation is unknown.

``model_residual_rms_um`` is the RMS of those residuals over every particle of every step
that has one: how well the model predicts this rig.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tvflow.core import ActOutcome, Goal, Observation, goal_from_message, segments_json

from ._loop import RunParams
from ._recording import RecordedRun, RecordError
from ._results import RunSummary, StepRecord


class ReplayPlant:
    """A `RecordedRun` as a `Plant` (see the module docstring).

    `exhausted` turns True once every recorded step has been acted on; the `Runner`
    then stops with `StopReason.END_OF_RECORD`.
    """

    def __init__(self, recorded: RecordedRun) -> None:
        self.recorded = recorded
        self.period = float(recorded.header["period_s"])
        self.half_length = float(recorded.header.get("half_length_um") or math.nan)
        self._k = 0
        self._t = float(recorded.time[0]) if recorded.step_count else 0.0
        self._served = [_served_targets(line) for _, line in recorded.served]

    @property
    def exhausted(self) -> bool:
        return self._k >= self.recorded.step_count

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        self._t = max(self._t, float(t))

    def observe(self) -> Observation:
        r, k = self.recorded, self._k
        if k < r.step_count:
            self._t = float(r.time[k])
            s = r.steps[k]
            truth = r.true_positions[k]
            return Observation(
                positions=r.observed[k],
                true_positions=None if np.isnan(truth).all() else truth,
                fresh=s.get("fresh"),
                warnings=tuple(s.get("warnings") or ()),
                detection_ms=s.get("detection_ms"),
                **self._served_at(k),
            )
        last = r.next_observed[-1] if r.step_count else r.observed[0]
        if np.isnan(last).any():
            last = r.observed[-1]
        end_truth = None if r.end is None else r.end.get("final_positions_um")
        return Observation(positions=last, true_positions=end_truth, **self._served_at(k))

    def _served_at(self, k: int) -> dict:
        """The ``targets`` and ``goal`` of step k's observation in a served session (the
        last targets line before it; the same objects while it is in force), else {}."""
        out: dict = {}
        for (first, _), (targets, goal) in zip(self.recorded.served, self._served, strict=True):
            if first > k:
                break
            out = {"targets": targets, "goal": goal}
        return out

    def act(self, decision, *, decision_time: float, during=None) -> ActOutcome:
        r, k = self.recorded, self._k
        s = r.steps[k]
        self._k += 1
        return ActOutcome(
            applied=bool(r.applied[k]),
            elapsed=float(s.get("elapsed_s") or self.period),
            busy=s.get("busy_s"),
        )


def _served_targets(line: dict) -> tuple[np.ndarray, Goal | None]:
    """A ``targets`` line's targets [µm] (M, 2) and goal (rebuilt as the bridge did)."""
    targets = np.asarray(line.get("positions_um") or [], dtype=np.float64).reshape(-1, 2)
    keys = line.get("goal")
    if not keys:
        return targets, None
    pattern = targets if len(targets) else None
    try:
        goal = goal_from_message(keys, pattern=pattern, stop_rms=float(line["stop_rms_um"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordError(f"a targets line's goal cannot be read again: {exc}") from None
    return targets, goal


def _same_decision(decision, recorded: dict) -> bool:
    """The re-decision equals the recorded one (every segment exactly, or both idle)."""
    keys = ("centre", "angle", "duration", "scan_count")
    mine = [{k: g[k] for k in keys} for g in segments_json(decision, length=math.nan)]
    theirs = [{k: g.get(k) for k in keys} for g in recorded["decision"]["segments"]]
    return mine == theirs


@dataclass(frozen=True, eq=False)
class ReplayStep:
    """One replayed step.

    Attributes:
        step: the recorded step index.
        match: the re-decision is identical to the recorded one.
        residual: observed at k+1 minus the model's prediction of step k's recorded scan
            [µm] (N, 2), or None (no scan ran, or the next observation is unknown).
        predicted: that prediction [µm] (N, 2), or None.
    """

    step: int
    match: bool
    residual: np.ndarray | None
    predicted: np.ndarray | None

    @property
    def residual_rms(self) -> float:
        """RMS of `residual` over the particles [µm] (NaN without one)."""
        if self.residual is None:
            return math.nan
        return float(np.sqrt(np.mean(np.sum(self.residual**2, axis=1))))


class _Judge:
    """A sink comparing each re-decision with the recording, and computing residuals."""

    def __init__(self, recorded: RecordedRun, model) -> None:
        self.recorded = recorded
        self.model = model
        self.steps: list[ReplayStep] = []

    def on_step(self, record: StepRecord) -> None:
        r, k = self.recorded, record.step
        predicted = residual = None
        nxt = r.next_observed[k]
        segs = r.steps[k]["decision"]["segments"]
        if r.applied[k] and len(segs) > 1:
            # A multi-segment program (issue 11): every segment, one after another.
            q = np.asarray(r.observed[k], dtype=np.float64)
            for g in segs:
                path = np.array([[g["centre"][0], g["centre"][1], g["angle"]]])
                q = np.asarray(
                    self.model.trajectories(q, path, scan_count=int(g["scan_count"]))[0],
                    dtype=np.float64,
                )
            predicted = q
            if not np.isnan(nxt).any():
                residual = nxt - predicted
        elif r.applied[k] and not np.isnan(r.paths[k]).any() and r.scan_counts[k] > 0:
            predicted = np.asarray(
                self.model.trajectories(
                    r.observed[k], r.paths[k][None], scan_count=int(r.scan_counts[k])
                )[0],
                dtype=np.float64,
            )
            if not np.isnan(nxt).any():
                residual = nxt - predicted
        self.steps.append(
            ReplayStep(
                step=k,
                match=_same_decision(record.decision, r.steps[k]),
                residual=residual,
                predicted=predicted,
            )
        )


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """A replay: the `RunSummary` of the re-decisions, and the comparison per step.

    `summary.to_dict()` (the `--json` of `tvflow replay`) adds the keys ``replay_steps``
    (steps re-decided), ``replay_matches`` (identical re-decisions), ``replay_match_history``
    (per step), ``model_residual_history_um`` (per-step RMS residual, null without one) and
    ``model_residual_rms_um`` (over every particle of every step with a residual; null
    when none has one).
    """

    summary: RunSummary
    steps: tuple[ReplayStep, ...]
    recorded: RecordedRun

    @property
    def matches(self) -> int:
        return sum(s.match for s in self.steps)

    @property
    def residual_rms(self) -> float:
        res = [s.residual for s in self.steps if s.residual is not None]
        if not res:
            return math.nan
        stacked = np.concatenate(res)
        return float(np.sqrt(np.mean(np.sum(stacked**2, axis=1))))

    def to_dict(self) -> dict:
        return self.summary.to_dict()


def replay_run(
    recorded: RecordedRun,
    *,
    scenario=None,
    arch: str = "cpu",
    mode: str | None = None,
    sinks: Sequence = (),
) -> ReplayResult:
    """Re-decide every recorded step (see the module docstring).

    Args:
        recorded: the recording.
        scenario: the controller's scenario; None: the recorded one.
        arch: Taichi arch for the kernels.
        mode: kernels' mode; None: the recorded one (with the recorded scenario), else
            the scenario's.
        sinks: more sinks (e.g. rerun) for the replay's records.
    """
    from ._setup import loop_setup

    header = recorded.header
    if recorded.step_count == 0:
        raise RecordError(f"{recorded.path}: the recording holds no steps to replay")
    settings: dict = {}
    if scenario is None:
        scenario = recorded.scenario()
        mode = mode or header.get("mode")
        # The run's own calibration and pipeline (command defaults included).
        if header.get("calibrate") is not None:
            settings["calibrate"] = header["calibrate"]
        if header.get("pipeline") is not None:
            settings["pipeline_default"] = bool(header["pipeline"])
    setup = loop_setup(scenario, seed=int(header["seed"]), mode=mode, arch=arch, **settings)
    if len(setup.targets) != len(recorded.targets):
        raise RecordError(
            f"the scenario has {len(setup.targets)} particles but the recording "
            f"{recorded.path} has {len(recorded.targets)}"
        )
    judge = _Judge(recorded, setup.model)
    params = RunParams(
        max_steps=recorded.step_count, stop_rms=0.0, max_stalled_steps=0, decision_time=0.0
    )
    runner = setup.runner(
        ReplayPlant(recorded),
        scenario,
        recorded.targets,
        params=params,
        sinks=[judge, *sinks],
        info={"replay_of": recorded.path},
        goal=setup.goal,
    )
    summary = runner.run()
    steps = tuple(judge.steps)
    result = ReplayResult(summary=summary, steps=steps, recorded=recorded)
    rms = result.residual_rms
    extra = {
        "replay_of": recorded.path,
        "replay_steps": len(steps),
        "replay_matches": result.matches,
        "replay_match_history": [s.match for s in steps],
        "model_residual_history_um": [
            None if math.isnan(s.residual_rms) else s.residual_rms for s in steps
        ],
        "model_residual_rms_um": None if math.isnan(rms) else rms,
    }
    from dataclasses import replace

    summary = replace(summary, extra={**summary.extra, **extra})
    return ReplayResult(summary=summary, steps=steps, recorded=recorded)
