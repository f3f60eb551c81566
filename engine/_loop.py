"""The one closed loop: observe, assign, decide, act, record — for every plant.

`Runner` drives any `Plant` (the simulated sample, a rig, a recorded run) with any
controller (`propose(positions, targets, assignment=...)`), and hands every step to the
sinks as a `StepRecord`. It owns the clock (each step lasts max(period, decision + scan);
a longer one is an overrun, counted), cancellation (`cancel()`), the glitch policy (a
`PlantGlitch` or a plant's `glitch_errors` skip the step; `max_glitches` in a row end the
run) and the sinks.

One step, at the plant's time t:

    observe → [hooks: after_observe] → stop checks → decide (timed) → [hooks: before_act]
    → act (the plant charges the decision time, then scans or idles) → wait until
    t + max(period, busy) → record → sinks

Cleanup happens in one place: however the run ends (converged, out of steps, stalled,
timeout, `cancel()`, Ctrl-C, an error) the plant is stopped (laser blanked, camera
stopped), the `RunSummary` is built and stored in `Runner.summary`, and every started sink
gets `on_end`. KeyboardInterrupt and errors propagate after that.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from tvflow.core import (
    Observation,
    Plant,
    PlantClosed,
    PlantGlitch,
    StopReason,
    count,
    finite_real,
)

from ._assignment import TargetAssignment, assign
from ._deadline import (
    DEADLINE_AUTO,
    DEADLINE_MISS_S,
    accepts_deadline,
    effective_deadline,
    plan_deadline,
    serial_deadline,
)
from ._geometry import nearest_distance
from ._goals import GoalState
from ._history import RECORDS_KEPT, RMS_KEPT, Decimated
from ._objective import min_pair_distance, rms_distance
from ._results import WARNINGS_KEPT, GoalRecord, RunStart, RunSummary, StepRecord

MEASURED = "measured"
"""`RunParams.decision_time` value: charge each decision's measured wall time, as in the lab."""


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
        timeout: [s] wall-clock limit of the whole run; None = none.
        max_glitches: consecutive recoverable glitches (dropped frames) that end the run
            with the glitch's error.
        pipeline: decide step k+1 while step k's scan runs (see `DecisionPipeline`);
            None = where it helps: whenever the decision time is "measured".
    """

    max_steps: int = 200
    stop_rms: float = 0.5
    max_stalled_steps: int = 20
    decision_time: float | str = 0.0
    record_every: int | None = None
    timeout: float | None = None
    max_glitches: int = 5
    pipeline: bool | None = None

    @property
    def pipelined(self) -> bool:
        """`pipeline`, or where None ("where it helps"): decision_time == "measured"."""
        if self.pipeline is not None:
            return bool(self.pipeline)
        return self.decision_time == MEASURED

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name, lo in (("max_steps", 0), ("max_stalled_steps", 0), ("max_glitches", 1)):
            set_(self, name, count(f"RunParams.{name}", getattr(self, name), lo=lo))
        set_(self, "stop_rms", finite_real("RunParams.stop_rms", self.stop_rms, lo=0, unit="µm"))
        if self.decision_time != MEASURED:
            v = finite_real(
                "RunParams.decision_time", self.decision_time, lo=0, unit=f"s (or {MEASURED!r})"
            )
            set_(self, "decision_time", v)
        if self.record_every is not None:
            set_(self, "record_every", count("RunParams.record_every", self.record_every, lo=1))
        if self.timeout is not None:
            v = finite_real("RunParams.timeout", self.timeout, lo=0, lo_open=True, unit="s")
            set_(self, "timeout", v)
        if self.pipeline is not None and not isinstance(self.pipeline, (bool, np.bool_)):
            raise ValueError(
                f"RunParams.pipeline must be true, false or None, got {self.pipeline!r}"
            )
        if self.pipeline is not None:
            object.__setattr__(self, "pipeline", bool(self.pipeline))


def _checked_targets(targets) -> np.ndarray:
    tgt = np.array(targets, dtype=np.float64)
    if tgt.ndim != 2 or tgt.shape[1] != 2 or not np.isfinite(tgt).all():
        raise ValueError(f"targets must be finite, shape (N, 2), got shape {tgt.shape}")
    tgt.setflags(write=False)
    return tgt


class _StepCallback:
    """A plain `on_step` function as a sink."""

    def __init__(self, fn: Callable[[StepRecord], None]) -> None:
        self.on_step = fn

    def on_start(self, start: RunStart) -> None:
        """Nothing: only steps are passed on."""

    def on_end(self, summary: RunSummary) -> None:
        """Nothing: only steps are passed on."""


def _half_length(controller, plant) -> float:
    h = getattr(getattr(getattr(controller, "model", None), "params", None), "half_length", None)
    if h is None:
        h = getattr(plant, "half_length", None)
    return math.nan if h is None else float(h)


class _Tally:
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
        for text in texts:
            self.warning_count += 1
            if len(self.warnings) < WARNINGS_KEPT:
                self.warnings.append(f"step {step}: {text}")

    def seen(self, positions: np.ndarray, rms: float) -> None:
        self.positions = positions
        self.rms_history.append(rms)
        if len(positions) >= 2:
            self.closest = min(self.closest, float(min_pair_distance(positions)))


@dataclass(frozen=True, eq=False)
class _Aim:
    """One observation's goal (a `GoalTracker`'s `GoalState`), in place of an assignment."""

    state: GoalState

    @classmethod
    def of(cls, tracker, controller, positions, t_obs: float, period: float) -> _Aim:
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


class Runner:
    """The closed loop (see the module docstring).

    Args:
        plant: a `Plant` (`SimulatedSample`, the hardware's `RigPlant`, `ReplayPlant`).
        controller: anything with ``propose(positions, targets, assignment=...)`` returning
            a decision with `.path` ((3,) or None) and `.duration` [s] (an engine
            `Controller`); its optional `.predicted_trajectory(...)` serves `record_every`.
        targets: target positions [µm], shape (N, 2); None: the first observation's
            (`Observation.targets`, e.g. a served client's). An observation that carries
            targets replaces them from that step on.
        params: stopping, timing and recording (`RunParams`).
        sinks: objects with optional `on_start`, `on_step`, `on_end` methods, and an
            optional `summary_extra()` whose keys join the summary's (`RunSummary.extra`).
        on_step: a plain callback, called after the sinks for every record.
        hooks: objects with optional ``after_observe(runner, observation, last_record)``
            (called after every observation, before the stop checks and the decision:
            e.g. online calibration from observed vs predicted positions) and
            ``before_act(runner, observation, decision)`` (may return another decision,
            e.g. an idle one when too few beads are fresh).
        seed, scenario: the run's seed and scenario name, for the summary.
        info: JSON-ready settings handed to the sinks in `RunStart.info`.
        goal: a `GoalTracker` (placement, pairs, paths, stages, zones): every observation
            gets its own targets from it (the controller steers to where they are at the
            end of the step), the run converges when its last stage is held, and the
            controller gets the stage's hard constraints (`set_constraints`); `targets`
            is then ignored (None allowed).
        calibration: an `OnlineCalibration` (a hook: it learns v after every observation
            and keeps the controller's model near it); each record carries its estimate.
        pipeline: a `DecisionPipeline`: each step's decision is the plan made during the
            previous scan, checked on the new frame, and the next plan is made while the
            plant scans (`Plant.act(..., during=...)`). With a fixed `decision_time` τ, the
            plan is charged τ overlapping the scan, plus τ serially when decided afresh.

    The stop test uses the observed RMS (all a real loop knows); the records and the
    summary report the true RMS where the plant knows it.
    """

    def __init__(
        self,
        plant: Plant,
        controller,
        targets=None,
        *,
        params=None,
        sinks: Sequence = (),
        on_step: Callable[[StepRecord], None] | None = None,
        hooks: Sequence = (),
        calibration=None,
        pipeline=None,
        seed: int | None = None,
        scenario: str | None = None,
        info: dict | None = None,
        assignment_mode: str = "hungarian",
        goal=None,
    ) -> None:
        if not callable(getattr(controller, "propose", None)):
            raise ValueError(
                f"controller must have propose(positions, targets), got {type(controller).__name__}"
            )
        self.goal = goal
        self._served_goal = None
        if goal is not None and targets is None:
            targets = np.zeros((goal.n, 2))
        self.plant = plant
        self.controller = controller
        self.targets = _checked_targets(np.zeros((0, 2)) if targets is None else targets)
        """The targets in force [µm] (M, 2); a plant's observation may bring new ones."""
        self.params = params or RunParams()
        self.sinks: list = [*sinks]
        if on_step is not None:
            self.sinks.append(_StepCallback(on_step))
        self.hooks = list(hooks)
        self.calibration = calibration
        if calibration is not None:
            self.hooks.insert(0, calibration)
        self.pipeline = pipeline
        self.seed = seed
        self.scenario = scenario
        self.info = dict(info or {})
        self.fixed_assignment = TargetAssignment(assignment_mode) is TargetAssignment.FIXED
        self.summary: RunSummary | None = None
        """The summary of the last run (set however it ended)."""
        self._cancel = threading.Event()
        self._running = threading.Event()
        self._running.set()
        self._target_lock = threading.Lock()
        self._new_targets: np.ndarray | None = None
        self._glitch_types: tuple[type[BaseException], ...] = (
            PlantGlitch,
            *(getattr(plant, "glitch_errors", ()) or ()),
        )
        self._takes_deadline: bool | None = None

    # -- control ------------------------------------------------------------------------
    def cancel(self) -> None:
        """Ask the run to stop before its next decision (thread- and signal-safe)."""
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def set_targets(self, targets) -> None:
        """New target positions [µm] (N, 2), same N, taken at the next step (thread-safe:
        a GUI thread calls it while the loop runs)."""
        tgt = np.array(targets, dtype=np.float64)
        if tgt.shape != self.targets.shape or not np.isfinite(tgt).all():
            raise ValueError(
                f"targets must be finite, shape {self.targets.shape}, got shape {tgt.shape}"
            )
        tgt.setflags(write=False)
        with self._target_lock:
            self._new_targets = tgt

    def pause(self) -> None:
        """Hold the loop before its next decision (laser off between steps) until
        `resume()`; thread-safe. `cancel()` ends a paused run."""
        self._running.clear()

    def resume(self) -> None:
        """Go on after `pause()`."""
        self._running.set()

    @property
    def paused(self) -> bool:
        return not self._running.is_set()

    def _take_targets(self) -> bool:
        """Swap in targets given by `set_targets`; True when there were new ones."""
        with self._target_lock:
            new, self._new_targets = self._new_targets, None
        if new is None:
            return False
        self.targets = new
        return True

    # -- the loop -----------------------------------------------------------------------
    def run(self) -> RunSummary:
        """Run until a stop reason; the plant is stopped and the sinks flushed however it
        ends. KeyboardInterrupt and errors propagate after the cleanup; `self.summary`
        holds what was done either way."""
        plant, tally = self.plant, _Tally()
        wall0 = time.perf_counter()
        t0 = math.nan
        started: list = []
        reason: StopReason | None = None
        error: str | None = None
        try:
            start = getattr(plant, "start", None)
            if start is not None:
                start()
            t0 = plant.now()
            obs, t_obs = self._observe(tally)
            tally.observed = obs.positions
            assignment = self._assign(obs.positions, t_obs)
            tally.seen(*self._truth(obs, assignment))
            if isinstance(assignment, _Aim):
                self._first_targets = assignment.state.targets
            run_start = self._run_start(obs, t_obs)
            for sink in self.sinks:
                fn = getattr(sink, "on_start", None)
                if fn is not None:
                    fn(run_start)
                started.append(sink)
            while True:
                while not self._running.wait(0.05) and not self._cancel.is_set():
                    pass  # paused: no decision, no scan
                if self._take_targets():
                    assignment = self._assign(obs.positions, t_obs)
                self._hook("after_observe", obs, tally.last)
                reason = self._stop_reason(obs, assignment, tally, wall0)
                if reason is not None:
                    break
                record = self._step(tally, obs, t_obs, assignment)
                if record is not None:
                    tally.last = record
                    for sink in self.sinks:
                        fn = getattr(sink, "on_step", None)
                        if fn is not None:
                            fn(record)
                obs, t_obs = self._observe(tally)
                tally.observed = obs.positions
                assignment = self._assign(obs.positions, t_obs)
                tally.seen(*self._truth(obs, assignment))
        except PlantClosed:  # a server stopped while the run waited for its next frame
            reason = StopReason.CANCELLED
        except KeyboardInterrupt:
            reason = StopReason.INTERRUPTED
            raise
        except BaseException as exc:
            reason, error = StopReason.ERROR, f"{type(exc).__name__}: {exc}"
            raise
        finally:
            try:
                stop = getattr(plant, "stop", None)
                if stop is not None:
                    stop()
            finally:
                end = plant.now() if math.isfinite(t0) else math.nan
                self.summary = self._summary(
                    tally, reason or StopReason.ERROR, error, end - t0, wall0
                )
                self._end(started, reason)
        return self.summary

    def _observe(self, tally: _Tally) -> tuple[Observation, float]:
        """One observation and the plant's time before it; glitches retried."""
        while True:
            t = self.plant.now()
            try:
                obs = self.plant.observe()
            except self._glitch_types as exc:
                self._glitch(tally, exc)
                continue
            self._retarget(obs)
            return obs, (t if obs.time is None else obs.time)

    def _retarget(self, obs: Observation) -> None:
        """Take the targets (and goal) an observation carries (a served client's); check
        the count."""
        if obs.goal is not None or self._served_goal is not None:
            self._regoal(obs)
        if obs.targets is not None and not np.array_equal(obs.targets, self.targets):
            self.targets = _checked_targets(obs.targets) if len(obs.targets) else obs.targets
        if len(self.targets) == 0 and self.goal is None:
            raise ValueError("no targets: neither the Runner nor the plant's observation has any")
        if self.goal is None and len(obs.positions) != len(self.targets):
            raise ValueError(
                f"the plant shows {len(obs.positions)} particles but there are "
                f"{len(self.targets)} targets"
            )

    def _regoal(self, obs: Observation) -> None:
        """A served goal: a new `GoalTracker` when the client sends another goal or the
        bead count changes (bead indices are checked then, naming the key); none once
        the client sends plain targets again."""
        from ._goals import GoalTracker

        if obs.goal is None:
            self.goal = self._served_goal = None
            return
        n = len(obs.positions)
        if obs.goal is not self._served_goal or self.goal is None or self.goal.n != n:
            self.goal = GoalTracker(obs.goal, particle_count=n)
            self._served_goal = obs.goal

    def _glitch(self, tally: _Tally, exc: BaseException) -> None:
        tally.glitches += 1
        tally.glitches_in_row += 1
        tally.warn(tally.steps, [f"glitch: {exc}"])
        if tally.glitches_in_row >= self.params.max_glitches:
            raise exc

    def _assign(self, positions: np.ndarray, t_obs: float = math.nan):
        """Particle i's target index: Hungarian, or i itself under "fixed" assignment;
        with a goal, the `_Aim` of this observation."""
        if self.goal is not None:
            return _Aim.of(self.goal, self.controller, positions, t_obs, float(self.plant.period))
        if self.fixed_assignment:
            if len(positions) != len(self.targets):
                raise ValueError(
                    f"fixed assignment needs one target per particle: {len(positions)} "
                    f"particles, {len(self.targets)} targets"
                )
            return np.arange(len(positions))
        return assign(positions, self.targets)

    def _targets(self, assignment) -> np.ndarray:
        """Each particle's target now [µm], (N, 2)."""
        if isinstance(assignment, _Aim):
            return assignment.state.targets
        return self.targets[assignment]

    def _truth(self, obs: Observation, assignment) -> tuple[np.ndarray, float]:
        positions = obs.positions if obs.true_positions is None else obs.true_positions
        return positions, float(rms_distance(positions, self._targets(assignment)))

    def _hook(self, name: str, *args):
        result = None
        for hook in self.hooks:
            fn = getattr(hook, name, None)
            if fn is not None:
                out = fn(self, *args)
                result = out if out is not None else result
        return result

    def _stop_reason(self, obs, assignment, tally: _Tally, wall0: float) -> StopReason | None:
        p = self.params
        if isinstance(assignment, _Aim):
            if self.goal.done:
                return StopReason.CONVERGED
        elif float(rms_distance(obs.positions, self.targets[assignment])) < p.stop_rms:
            return StopReason.CONVERGED
        if p.max_stalled_steps and tally.stalled_run >= p.max_stalled_steps:
            return StopReason.STALLED
        if getattr(self.plant, "exhausted", False):
            return StopReason.END_OF_RECORD
        if tally.steps >= p.max_steps:
            return StopReason.MAX_STEPS
        if self._cancel.is_set():
            return StopReason.CANCELLED
        if p.timeout is not None and time.perf_counter() - wall0 > p.timeout:
            return StopReason.TIMEOUT
        return None

    def _run_start(self, obs: Observation, t_obs: float) -> RunStart:
        ctl = getattr(self.controller, "params", None)
        info = dict(self.info)
        if self.seed is not None:
            info.setdefault("seed", self.seed)
        if self.scenario is not None:
            info.setdefault("scenario", self.scenario)
        return RunStart(
            targets=self.targets if self.goal is None else self._first_targets,
            positions=obs.positions if obs.true_positions is None else obs.true_positions,
            observed=obs.positions,
            period=float(self.plant.period),
            half_length=_half_length(self.controller, self.plant),
            window=getattr(ctl, "window", None),
            method=getattr(ctl, "method", None),
            time=t_obs,
            pixel_to_sample=obs.pixel_to_sample,
            info=info,
        )

    def _velocity_state(self) -> tuple[float, float]:
        """(v, sd): the online estimate, else the controller model's fixed v (sd NaN)."""
        cal = self.calibration
        if cal is not None and getattr(cal, "online", True):
            return float(cal.velocity_factor), float(cal.sd)
        v = getattr(
            getattr(getattr(self.controller, "model", None), "params", None),
            "velocity_factor",
            None,
        )
        return (math.nan if v is None else float(v)), math.nan

    def _step(self, tally: _Tally, obs: Observation, t_obs: float, assignment):
        """Decide and act on one observation; the record, or None after a glitch."""
        p, plant, ctl = self.params, self.plant, self.controller
        k = tally.steps
        v_now, v_sd = self._velocity_state()
        measured = p.decision_time == MEASURED
        fixed = 0.0 if measured else float(p.decision_time)
        pipe = self.pipeline
        aim = assignment if isinstance(assignment, _Aim) else None
        targets = self.targets if aim is None else aim.state.plan_targets
        if aim is not None:
            assignment = np.arange(len(targets))
        period = float(plant.period)
        w0 = time.perf_counter()
        loop_deadline = self._deadline(w0, period) if measured else None
        if pipe is not None:
            redecided, had_plan = pipe.redecisions, pipe.plan is not None
            decision, serial = pipe.decide(
                obs.positions, targets, assignment=assignment, deadline=loop_deadline
            )
            full = (not had_plan) or pipe.redecisions > redecided
            decision_ms = 1e3 * serial
            tally.work.append(pipe.work)
        else:
            decision = ctl.propose(
                obs.positions, targets, assignment=assignment, **self._dl(loop_deadline)
            )
            measured_ms = 1e3 * (time.perf_counter() - w0)
            decision_ms = float(getattr(decision, "decision_ms", None) or measured_ms)
            tally.work.append(int(getattr(decision, "candidates_evaluated", 0) or 0))
            full = True
        if full:
            self._late(tally, loop_deadline, w0)
        replaced = self._hook("before_act", obs, decision)
        if replaced is not None:
            decision = replaced
        if measured:
            wait = decision_ms / 1e3
        else:
            wait = fixed if full else 0.0
        during = None
        planned = [False]
        if pipe is not None:
            chosen = decision

            def during() -> float:
                planned[0] = True
                t = time.perf_counter()
                reserve = pipe.params.reserve_for(period)
                dl: float | None = None
                if measured:
                    dl = plan_deadline(w0, period=period, reserve=reserve)
                seconds = pipe.plan_next(chosen, targets, assignment=assignment, deadline=dl)
                self._late(tally, dl, t)
                return seconds if measured else fixed

        predicted_traj = None
        if p.record_every is not None and hasattr(ctl, "predicted_trajectory"):
            predicted_traj = ctl.predicted_trajectory(
                obs.positions, decision, record_every=p.record_every
            )
        try:
            out = plant.act(decision, decision_time=wait, during=during)
            if during is not None and not planned[0]:  # it did not overlap: plan after it
                during()
        except self._glitch_types as exc:
            self._glitch(tally, exc)
            return None
        t_after = plant.now()
        elapsed = out.elapsed if out.elapsed is not None else max(period, t_after - t_obs)
        plant.sleep_until(t_obs + elapsed)
        busy = out.busy if out.busy is not None else t_after - t_obs
        overrun = busy > period * (1 + 1e-9)
        positions, rms = self._truth(obs, aim if aim is not None else assignment)
        now = targets[assignment] if aim is None else aim.state.targets
        path = getattr(decision, "path", None)
        applied = bool(out.applied)
        half = _half_length(ctl, plant)
        dist = math.nan
        if applied and path is not None and math.isfinite(half):
            dist = float(nearest_distance(np.asarray(path)[None], positions, half)[0])
        closest = out.min_pair_distance
        if closest is None:
            closest = float(min_pair_distance(positions)) if len(positions) >= 2 else math.nan
        tally.closest = min(tally.closest, closest)
        tally.stalled_run = 0 if applied else tally.stalled_run + 1
        tally.stalled += not applied
        tally.overruns += overrun
        tally.glitches_in_row = 0
        warnings = obs.warnings + out.warnings
        tally.warn(k, warnings)
        record = StepRecord(
            step=k,
            time=t_obs,
            positions=positions,
            observed=obs.positions,
            targets=now,
            assignment=assignment if aim is None else aim.state.assignment,
            rms=rms,
            objective=float(getattr(decision, "current_objective", math.nan)),
            decision=decision,
            path_distance=dist,
            min_pair_distance=closest,
            elapsed=float(elapsed),
            stalled_run=tally.stalled_run,
            trajectory=out.trajectory,
            predicted_trajectory=predicted_traj,
            applied=applied,
            true_positions=obs.true_positions,
            predicted_positions=getattr(decision, "predicted_positions", None),
            fresh=obs.fresh,
            warnings=warnings,
            decision_ms=decision_ms,
            decision_time=wait,
            detection_ms=obs.detection_ms,
            busy=float(busy),
            overrun=bool(overrun),
            rms_observed=float(rms_distance(obs.positions, now)),
            frame=obs.frame,
            frame_time=obs.frame_time,
            exposure=obs.exposure,
            pixel_to_sample=obs.pixel_to_sample,
            program=out.program,
            velocity_factor=v_now,
            velocity_factor_sd=v_sd,
            peak_temperature_rise=(
                math.nan if out.peak_temperature_rise is None else float(out.peak_temperature_rise)
            ),
            goal=None if aim is None else aim.record(decision, applied, ctl),
        )
        tally.records.append(record if record.frame is None else replace(record, frame=None))
        tally.steps += 1
        return record

    def _dl(self, deadline) -> dict:
        """``deadline=`` for controllers whose `propose` takes it."""
        if self._takes_deadline is None:
            self._takes_deadline = accepts_deadline(self.controller.propose)
        return {"deadline": deadline} if self._takes_deadline else {}

    def _deadline(self, now: float, period: float) -> float:
        """The loop's deadline for a decision at the frame (see `tvflow.engine` deadlines):
        serially the period less the longest scan and the reserve; pipelined the reserve
        (the plan made during the last scan is only checked; a fresh decision must fit)."""
        from ._pipeline import PipelineParams

        pipe = self.pipeline
        reserve = (pipe.params if pipe is not None else PipelineParams()).reserve_for(period)
        if pipe is not None:
            return now + reserve
        schedule = getattr(self.controller, "schedule", None) or [(period, 0)]
        scan = max(float(d) for d, _ in schedule)
        return serial_deadline(now, period=period, scan=scan, reserve=reserve)

    def _late(self, tally: _Tally, loop_deadline: float | None, start: float) -> None:
        """Count a deadline miss: the decision just made returned more than
        `DEADLINE_MISS_S` past its effective deadline."""
        setting = getattr(getattr(self.controller, "params", None), "deadline", DEADLINE_AUTO)
        deadline = effective_deadline(setting, loop_deadline, start=start)
        if deadline is not None and time.perf_counter() - deadline > DEADLINE_MISS_S:
            tally.deadline_misses += 1

    def _summary(self, tally: _Tally, reason, error, sim_time, wall0) -> RunSummary:
        ctl = getattr(self.controller, "params", None)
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
            seed=self.seed,
            scenario=self.scenario,
            method=getattr(ctl, "method", None),
            final_observed=tally.observed,
            extra={**self._plant_extra(), **self._sink_extra()},
            velocity_factor_final=self._velocity_state()[0],
            velocity_factor_sd_final=self._velocity_state()[1],
            redecisions=0 if self.pipeline is None else int(self.pipeline.redecisions),
            scan_length=2.0 * _half_length(self.controller, self.plant),
            deadline_misses=tally.deadline_misses,
            work_history=tuple(tally.work),
            history_stride=tally.records.stride,
            rms_history_stride=tally.rms_history.stride,
        )

    def _plant_extra(self) -> dict:
        """A plant's own summary keys (`summary_extra()`, e.g. a rig's blind steps)."""
        fn = getattr(self.plant, "summary_extra", None)
        if fn is None:
            return {}
        try:
            return dict(fn())
        except Exception as exc:  # a summary must not fail on a plant's extras
            return {"summary_extra_error": f"{type(exc).__name__}: {exc}"}

    def _sink_extra(self) -> dict:
        """The sinks' own summary keys (`summary_extra()`, e.g. frames_dropped), asked
        before any `on_end`, so that every sink's end sees them."""
        out: dict = {}
        for sink in self.sinks:
            fn = getattr(sink, "summary_extra", None)
            if fn is None:
                continue
            try:
                out.update(fn())
            except Exception as exc:  # a summary must not fail on a sink's extras
                out[f"{type(sink).__name__}_extra_error"] = f"{type(exc).__name__}: {exc}"
        return out

    def _end(self, started: list, reason) -> None:
        first: Exception | None = None
        for sink in started:
            fn = getattr(sink, "on_end", None)
            if fn is None:
                continue
            try:
                fn(self.summary)
            except Exception as exc:  # every sink gets its on_end; the first error wins
                first = first or exc
        if first is not None and reason not in (StopReason.ERROR, StopReason.INTERRUPTED):
            raise first
