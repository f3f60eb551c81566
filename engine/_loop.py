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

The Runner's pieces live beside it: `RunParams` (_run_params), the run's tally and one
step's setting (_loop_state), the decide phase and the pipeline's plan during the scan
(_loop_decide), the record phase (_loop_record), and the start, stop conditions and
summary (_loop_summary).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from tvflow.core import Observation, Plant, PlantClosed, PlantGlitch, StopReason, points

from ._assignment import TargetAssignment, assign
from ._controllers import SampledController
from ._deadline import DeadlineProposer, loop_deadline
from ._interrupts import held_interrupts
from ._latency import LatencyCompensation
from ._loop_decide import decide, planner
from ._loop_record import step_record, wait_out
from ._loop_state import (
    GoalAim,
    RunTally,
    StepCallback,
    StepSetting,
    checked_targets,
    velocity_state,
)
from ._loop_summary import end_sinks, run_start, run_summary, stop_reason
from ._map_builds import MapBuilds
from ._objective import rms_distance
from ._results import RunStart, RunSummary, StepRecord
from ._run_params import MEASURED, RunParams
from ._stuck import assign_free, free_rms, steered_targets

__all__ = ["MEASURED", "RunParams", "Runner"]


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
        stuck: a `StuckDetector` (a hook, after the calibration): a bead it finds stuck is
            steered to stay where it is (the controller holds it as an obstacle), the
            targets are reassigned among the free beads (`assign_free`; with a goal
            beyond fixed targets it is only marked), and the RMS of the stop test and of
            the records is over the free beads (`Runner.rms`).
        warm_up: with decisions charged their measured time, compile the kernels before
            the first frame (`MapBuilds.warm_up`: the maps built, one throw-away decision
            of a built-in controller); False where the caller has already (`tvflow
            serve`, before it says "listening").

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
        stuck=None,
        warm_up: bool = True,
    ) -> None:
        if not callable(getattr(controller, "propose", None)):
            raise ValueError(
                f"controller must have propose(positions, targets), got {type(controller).__name__}"
            )
        self.goal = goal
        self._warm_up = bool(warm_up)
        self._served_goal = None
        if goal is not None and targets is None:
            targets = np.zeros((goal.n, 2))
        self.plant = plant
        self.controller = controller
        self.targets = checked_targets(np.zeros((0, 2)) if targets is None else targets)
        """The targets in force [µm] (M, 2); a plant's observation may bring new ones."""
        self.params = params or RunParams()
        self.sinks: list = [*sinks]
        if on_step is not None:
            self.sinks.append(StepCallback(on_step))
        self.hooks = list(hooks)
        self.calibration = calibration
        if calibration is not None:
            self.hooks.insert(0, calibration)
        self.pipeline = pipeline
        self.stuck = stuck
        if stuck is not None:
            self.hooks.append(stuck)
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
        self._proposer = DeadlineProposer()
        self.latency = LatencyCompensation(self.params.latency)
        """Latency compensation: the scans run lately, to carry old frames forward."""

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
        tgt = points("targets", targets, shape=self.targets.shape, max_abs=None)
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
        plant, tally = self.plant, RunTally()
        self.latency.reset()
        self.latency.latency = float(self.params.latency)
        wall0 = time.perf_counter()
        t0 = math.nan
        started: list = []
        reason: StopReason | None = None
        error: str | None = None
        try:
            if self._warm_up and self.params.decision_time == MEASURED:  # before the clock
                builds = MapBuilds(self.controller)
                if isinstance(self.controller, SampledController):  # (no side effects)
                    builds.warm_up(self.targets)
                else:  # a controller of one's own: no throw-away decision
                    builds.prebuild()
            start = getattr(plant, "start", None)
            if start is not None:
                start()
            t0 = plant.now()
            obs, t_obs, assignment = self._next(tally)
            first = assignment.state.targets if isinstance(assignment, GoalAim) else self.targets
            self._start_sinks(run_start(self, obs, t_obs, first), started)
            while True:
                while not self._running.wait(0.05) and not self._cancel.is_set():
                    pass  # paused: no decision, no scan
                if self._take_targets():
                    assignment = self._assign(obs.positions, t_obs)
                found = self.stuck_beads
                self._hook("after_observe", obs, tally.last)
                if self.stuck_beads != found:  # reassigned among the free beads
                    assignment = self._assign(obs.positions, t_obs)
                reason = self._stop_reason(obs, assignment, tally, wall0)
                if reason is not None:
                    break
                self._step(tally, obs, t_obs, assignment)
                obs, t_obs, assignment = self._next(tally)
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
                self.summary = run_summary(
                    self, tally, reason or StopReason.ERROR, error, end - t0, wall0
                )
                end_sinks(started, self.summary, reason)
        return self.summary

    def _start_sinks(self, start: RunStart, started: list) -> None:
        """Every sink's `on_start(start)`; each joins `started` (they get `on_end`)."""
        for sink in self.sinks:
            fn = getattr(sink, "on_start", None)
            if fn is not None:
                fn(start)
            started.append(sink)

    def _next(self, tally: RunTally):
        """The next observation, the plant's time of it [s] and its assignment (or goal
        aim); counted in the tally. An old frame's positions are carried forward through
        the scans run since it was taken (`LatencyCompensation`): every controller, the
        hooks and the records see them at the start of the coming scan."""
        obs, t_obs = self._observe(tally)
        obs = self.latency.observe(obs, t_obs, getattr(self.controller, "model", None))
        tally.observed = obs.positions
        assignment = self._assign(obs.positions, t_obs)
        tally.seen(*self._truth(obs, assignment))
        return obs, t_obs, assignment

    def _observe(self, tally: RunTally) -> tuple[Observation, float]:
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
            self.targets = checked_targets(obs.targets) if len(obs.targets) else obs.targets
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

    def _glitch(self, tally: RunTally, exc: BaseException) -> None:
        tally.glitches += 1
        tally.glitches_in_row += 1
        tally.warn(tally.steps, [f"glitch: {exc}"])
        if tally.glitches_in_row >= self.params.max_glitches:
            raise exc

    def _assign(self, positions: np.ndarray, t_obs: float = math.nan):
        """Particle i's target index: Hungarian, or i itself under "fixed" assignment;
        with a goal, the `GoalAim` of this observation."""
        if self.goal is not None:
            period = float(self.plant.period)
            return GoalAim.of(self.goal, self.controller, positions, t_obs, period)
        if self.fixed_assignment:
            if len(positions) != len(self.targets):
                raise ValueError(
                    f"fixed assignment needs one target per particle: {len(positions)} "
                    f"particles, {len(self.targets)} targets"
                )
            return np.arange(len(positions))
        if self.stuck_beads:
            contact = 2.0 * self.stuck.params.radius
            return assign_free(positions, self.targets, self.stuck_beads, contact=contact)
        return assign(positions, self.targets)

    def _targets(self, assignment) -> np.ndarray:
        """Each particle's target now [µm], (N, 2)."""
        if isinstance(assignment, GoalAim):
            return assignment.state.targets
        return self.targets[assignment]

    def _truth(self, obs: Observation, assignment) -> tuple[np.ndarray, float]:
        positions = obs.positions if obs.true_positions is None else obs.true_positions
        return positions, self.rms(positions, self._targets(assignment))

    @property
    def stuck_beads(self) -> tuple[int, ...]:
        """The beads found stuck so far (`stuck`), sorted; none without a detector."""
        return () if self.stuck is None else self.stuck.stuck

    def rms(self, positions, goal) -> float:
        """RMS distance [µm] of the free beads (all but `stuck_beads`) to their goals."""
        stuck = self.stuck_beads
        return free_rms(positions, goal, stuck) if stuck else float(rms_distance(positions, goal))

    def _hook(self, name: str, *args):
        result = None
        for hook in self.hooks:
            fn = getattr(hook, name, None)
            if fn is not None:
                out = fn(self, *args)
                result = out if out is not None else result
        return result

    def _stop_reason(self, obs, assignment, tally: RunTally, wall0: float) -> StopReason | None:
        if isinstance(assignment, GoalAim):
            converged = self.goal.done
        else:
            converged = self.rms(obs.positions, self.targets[assignment]) < self.params.stop_rms
        return stop_reason(
            self.params,
            self.plant,
            tally,
            converged=converged,
            cancelled=self.cancelled,
            wall0=wall0,
        )

    # -- one step: decide, act, record ------------------------------------------------------
    def _step(self, tally: RunTally, obs: Observation, t_obs: float, assignment):
        """Decide and act on one observation; the record (counted in the tally and handed
        to every sink, signals held meanwhile), or None after a glitch."""
        velocity = velocity_state(self.calibration, self.controller)
        s = self._setting(tally.steps, t_obs, assignment, obs.positions)
        decision, decision_ms, full = decide(
            self.controller, self.pipeline, self._proposer, tally, obs, s
        )
        replaced = self._hook("before_act", obs, decision)
        if replaced is not None:
            decision = replaced
        if s.measured:
            wait = decision_ms / 1e3
        else:
            wait = s.fixed if full else 0.0
        predicted = None
        every, ctl = self.params.record_every, self.controller
        if every is not None and hasattr(ctl, "predicted_trajectory"):
            predicted = ctl.predicted_trajectory(obs.positions, decision, record_every=every)
        out = self._act(tally, s, decision, wait)
        if out is None:
            return None
        start = out.scan_start if out.scan_start is not None else s.t_obs + wait
        self.latency.acted(decision, start=start, applied=bool(out.applied))
        timing = wait_out(self.plant, s, out, decision_ms, wait)
        with held_interrupts():  # counted and recorded whole, or not at all
            record = step_record(
                self,
                tally,
                s,
                obs,
                decision,
                out,
                timing,
                predicted_trajectory=predicted,
                velocity=velocity,
            )
            tally.records.append(record if record.frame is None else replace(record, frame=None))
            tally.steps += 1
            tally.last = record
            for sink in self.sinks:
                fn = getattr(sink, "on_step", None)
                if fn is not None:
                    fn(record)
        return record

    def _setting(self, k: int, t_obs: float, assignment, observed) -> StepSetting:
        """Step k's setting: the targets the controller steers to (a goal's plan
        targets, one per particle, in order; a stuck bead's target is where it was
        `observed`), the clock and the decision's deadline."""
        measured = self.params.decision_time == MEASURED
        aim = assignment if isinstance(assignment, GoalAim) else None
        targets = self.targets if aim is None else aim.state.plan_targets
        if aim is None and self.stuck_beads:  # a stuck bead's goal: where it is
            targets = steered_targets(targets, assignment, observed, self.stuck_beads)
        if aim is not None:
            assignment = np.arange(len(targets))
        period = float(self.plant.period)
        w0 = time.perf_counter()
        return StepSetting(
            step=k,
            t_obs=t_obs,
            targets=targets,
            assignment=assignment,
            aim=aim,
            period=period,
            wall0=w0,
            deadline=self._deadline(w0, period) if measured else None,
            measured=measured,
            fixed=0.0 if measured else float(self.params.decision_time),
        )

    def _act(self, tally: RunTally, s: StepSetting, decision, wait: float):
        """The plant acts on `decision`, charging `wait` [s] for it; with a pipeline the
        next plan is made during the scan (or after it, where the plant cannot overlap).
        The plant's `ActOutcome`, or None after a glitch."""
        during, planned = planner(self.controller, self.pipeline, tally, s, decision)
        try:
            out = self.plant.act(decision, decision_time=wait, during=during)
            if during is not None and not planned[0]:  # it did not overlap: plan after it
                during()
        except self._glitch_types as exc:
            self._glitch(tally, exc)
            return None
        return out

    def _deadline(self, now: float, period: float) -> float:
        """The loop's deadline for a decision at the frame (`loop_deadline`)."""
        from ._pipeline import PipelineParams

        pipe = self.pipeline
        reserve = (pipe.params if pipe is not None else PipelineParams()).reserve_for(period)
        return loop_deadline(
            self.controller, now, period=period, reserve=reserve, pipelined=pipe is not None
        )
