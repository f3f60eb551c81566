"""Pipelined decisions: decide step k+1 while step k's scan runs.

Serial loop, per period T:   frame → decide (τ) → scan (d) → rest;   busy = τ + d.
Pipelined loop:              frame → check (τ_c, milliseconds) → scan (d)
                                                           └ meanwhile: plan k+1 (τ)
                             busy = τ_c + max(d, τ).

The plan for step k+1 is the controller's full decision made from the positions the model
predicts at the end of scan k. When frame k+1 arrives, the plan is checked against the
observation:

- if some particle is farther than `tolerance` from where the plan assumed it (a model
  miss, a lost or jumped bead), the controller decides afresh on the observation (serial,
  the slow path);
- otherwise, for a controller that can refine a plan (`mpc`: `refine_program`), every
  planned segment is refined in turn by Levenberg–Marquardt on the observed positions
  (the plan was made for predicted ones, so this corrects the diffusion of the last
  period at the cost of a few Jacobians); for the others, the planned path and
  `neighbours` perturbations of it (centre ± `spread` µm,
  angle ± `angle_spread` rad, at each of the controller's scan durations) are scored on the
  observed positions and the best is applied if it passes the controller's acceptance rule
  (best-of-batch: σ drops; random search: σ ≤ (1 − p) σ). If none passes, the step applies
  no scan.

Scan durations are capped at T − `reserve` (`pipeline_durations`), so that the check plus
the longest scan fit in one period.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ._deadline import accepts_deadline
from ._decision import ControllerMethod, Decision
from ._geometry import nearest_distance
from ._objective import objective


@dataclass(frozen=True)
class PipelineParams:
    """How the pipelined loop checks its plans.

    Attributes:
        tolerance: [µm] largest miss between a plan's assumed and the observed positions
            before the controller decides afresh.
        neighbours: perturbed copies of the planned path re-scored on the observation.
        spread: [µm] standard deviation of the perturbed path centres.
        angle_spread: [rad] standard deviation of the perturbed angles.
        reserve: [s] time kept free for the check: scans last at most T − reserve;
            None = min(0.1 T, 0.05 s).
    """

    tolerance: float = 1.0
    neighbours: int = 32
    spread: float = 0.5
    angle_spread: float = 0.05
    reserve: float | None = None

    def __post_init__(self) -> None:
        for name in ("tolerance", "spread", "angle_spread"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not (math.isfinite(v) and v >= 0)
            ):
                raise ValueError(f"PipelineParams.{name} must be a number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        v = self.neighbours
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"PipelineParams.neighbours must be an integer >= 0, got {v!r}")
        if self.reserve is not None:
            r = self.reserve
            if (
                isinstance(r, bool)
                or not isinstance(r, (int, float))
                or not (math.isfinite(r) and r >= 0)
            ):
                raise ValueError(f"PipelineParams.reserve must be a number >= 0 s, got {r!r}")
            object.__setattr__(self, "reserve", float(r))

    def reserve_for(self, period: float) -> float:
        """The check reserve [s] for a period T."""
        return min(0.1 * period, 0.05) if self.reserve is None else self.reserve


def pipeline_durations(durations, period: float, reserve: float) -> tuple[float, ...]:
    """Scan durations capped at T − reserve (None = the full period), in the given order."""
    top = period - reserve
    if top <= 0:
        raise ValueError(f"pipeline reserve {reserve:g} s leaves no scan time in {period:g} s")
    given = (period,) if durations is None else tuple(durations)
    return tuple(min(float(d), top) for d in given)


class DecisionPipeline:
    """Plans the next step during the scan and checks the plan when the frame arrives.

    Args:
        controller: an engine `Controller`.
        params: `PipelineParams`.
        rng: a numpy Generator for the neighbourhood.
    """

    def __init__(self, controller, params: PipelineParams | None = None, *, rng=None) -> None:
        self.controller = controller
        self.params = params or PipelineParams()
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.plan: Decision | None = None
        self.plan_from: np.ndarray | None = None
        self.redecisions = 0
        """Frames whose plan missed by more than the tolerance (decided afresh)."""
        self.checked = 0
        """Frames whose plan was checked and re-scored."""
        self.work = 0
        """Candidates (or iterations) of the full decision behind the last `decide`: the
        plan's, or the fresh decision's."""
        self.plan_work = 0
        self._takes_deadline: bool | None = None

    def reset(self) -> None:
        """Forget the plan (the next `decide` is a full decision)."""
        self.plan = None
        self.plan_from = None

    def decide(self, observed, targets, *, assignment, deadline=None) -> tuple[Decision, float]:
        """The decision for the frame just observed, and its serial wall time [s].

        Uses the plan made during the last scan when it still fits the observation;
        otherwise (no plan yet, or a miss) a full decision, by `deadline` (a
        `time.perf_counter()` instant, or None).
        """
        w0 = time.perf_counter()
        obs = np.asarray(observed, dtype=np.float64)
        plan, source = self.plan, self.plan_from
        self.reset()
        decision = None
        if plan is not None and source is not None and source.shape == obs.shape:
            miss = float(np.max(np.hypot(*(obs - source).T))) if len(obs) else 0.0
            if miss <= self.params.tolerance:
                self.checked += 1
                decision = self._rescore(obs, targets, plan, assignment=assignment)
                if decision is None:
                    decision = self._stalled(obs, targets, assignment, time.perf_counter() - w0)
            else:
                self.redecisions += 1
        if decision is None:
            decision = self.controller.propose(
                obs, targets, assignment=assignment, **self._dl(deadline)
            )
            self.work = int(getattr(decision, "candidates_evaluated", 0) or 0)
        else:
            self.work = self.plan_work
        return decision, time.perf_counter() - w0

    def plan_next(self, decision: Decision, targets, *, assignment, deadline=None) -> float:
        """Plan the next step from `decision`'s predicted end-of-scan positions, by
        `deadline` (the end of the scan that runs meanwhile; None = none).

        Returns the wall time it took [s] (it overlaps the scan).
        """
        w0 = time.perf_counter()
        start = np.asarray(decision.predicted_positions, dtype=np.float64)
        self.plan = self.controller.propose(
            start, targets, assignment=assignment, **self._dl(deadline)
        )
        self.plan_from = start
        self.plan_work = int(getattr(self.plan, "candidates_evaluated", 0) or 0)
        return time.perf_counter() - w0

    # ------------------------------------------------------------------ internals
    def _dl(self, deadline) -> dict:
        """``deadline=`` for controllers whose `propose` takes it."""
        if self._takes_deadline is None:
            self._takes_deadline = accepts_deadline(self.controller.propose)
        return {"deadline": deadline} if self._takes_deadline else {}

    def _stalled(self, p, targets, assignment, seconds: float) -> Decision:
        c = self.controller
        goal = np.asarray(targets, dtype=np.float64)[np.asarray(assignment)]
        sigma = float(objective(p, goal, c.objective))
        return Decision(
            path=None,
            duration=0.0,
            scan_count=0,
            predicted_objective=sigma,
            current_objective=sigma,
            candidates_evaluated=0,
            decision_ms=1e3 * seconds,
            predicted_positions=p,
        )

    def _rescore_as_is(self, p, goal, plan, sigma_now: float, w0: float):
        """A multi-segment plan (or a controller without a candidate evaluator): the plan
        itself, re-predicted from the observation, if it still passes the acceptance rule."""
        from .calibration import scan_program

        c = self.controller
        x = p
        for path, n in scan_program(plan):
            x = c.model.trajectories(x, path[None], scan_count=n)[0]
        sigma = float(objective(x[None], goal, c.objective)[0])
        if not _accepts(c, sigma, sigma_now):
            return None
        try:
            return replace(
                plan,
                predicted_positions=x,
                predicted_objective=sigma,
                current_objective=sigma_now,
                candidates_evaluated=1,
                decision_ms=1e3 * (time.perf_counter() - w0),
            )
        except TypeError:  # not a dataclass Decision: apply it unchanged
            return plan

    def _rescore(self, p, targets, plan: Decision, *, assignment) -> Decision | None:
        """The best of the planned path and its neighbours on `p`, if acceptable."""
        if plan.path is None:
            return None
        w0 = time.perf_counter()
        c = self.controller
        q = self.params
        goal = np.asarray(targets, dtype=np.float64)[np.asarray(assignment)]
        sigma_now = float(objective(p, goal, c.objective))
        segments = getattr(plan, "segments", ()) or ()
        if hasattr(c, "refine_program"):
            refined = c.refine_program(p, goal, plan, sigma_now)
            if refined is not None:
                return replace(refined, decision_ms=1e3 * (time.perf_counter() - w0))
            return self._rescore_as_is(p, goal, plan, sigma_now, w0)
        if len(segments) > 1 or not (hasattr(c, "_evaluate") and hasattr(c, "schedule")):
            return self._rescore_as_is(p, goal, plan, sigma_now, w0)
        k = q.neighbours
        paths = np.repeat(np.asarray(plan.path, dtype=np.float64)[None], k + 1, axis=0)
        if k:
            paths[1:, :2] += self.rng.normal(0.0, q.spread, size=(k, 2))
            paths[1:, 2] += self.rng.normal(0.0, q.angle_spread, size=k)
        if c.params.method == ControllerMethod.BEST_OF_BATCH.value:
            schedule = list(c.schedule)
            threshold = sigma_now
            strict = True
        else:
            schedule = [(plan.duration, plan.scan_count)]
            threshold = (1.0 - c.params.required_improvement) * sigma_now
            strict = False
        best = None
        evaluated = 0
        for duration, n in schedule:
            sigma, final = c._evaluate(p, goal, paths, n)
            sigma = np.where(np.isnan(sigma), np.inf, sigma)
            evaluated += len(paths)
            i = int(np.argmin(sigma))
            if best is None or sigma[i] < best[0]:
                best = (float(sigma[i]), paths[i].copy(), duration, n, final[i].copy())
        assert best is not None
        sigma, path, duration, n, predicted = best
        if not (sigma < threshold if strict else sigma <= threshold):
            return None
        return Decision(
            path=path,
            duration=duration,
            scan_count=n,
            predicted_objective=sigma,
            current_objective=sigma_now,
            candidates_evaluated=evaluated,
            decision_ms=1e3 * (time.perf_counter() - w0),
            predicted_positions=predicted,
            path_distance=float(nearest_distance(path[None], p, c.model.params.half_length)[0]),
        )


def _accepts(controller, sigma: float, sigma_now: float) -> bool:
    """The controller's acceptance rule: random search needs σ ≤ (1 − p) σ_now; every
    other method σ < σ_now."""
    params = controller.params
    if getattr(params, "method", None) == ControllerMethod.RANDOM_SEARCH.value:
        return sigma <= (1.0 - params.required_improvement) * sigma_now
    return sigma < sigma_now


def pipelined_controller_params(params, period: float, pipeline: PipelineParams):
    """`ControllerParams` with scan durations capped for the pipeline's check reserve."""
    durs = pipeline_durations(params.durations, period, pipeline.reserve_for(period))
    return replace(params, durations=durs)
