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
- otherwise the controller refines the plan on the observation (`Controller.refine_plan`):
  "mpc" refines every planned segment in turn by Levenberg–Marquardt (the plan was made
  for predicted positions, so this corrects the diffusion of the last period at the cost
  of a few Jacobians); "best-of-batch" and "random-search" score the planned path and
  `neighbours` perturbations of it (centre ± `spread` µm, angle ± `angle_spread` rad) and
  keep the best if it passes their acceptance rule; a controller of one's own by default
  re-predicts the plan as it is and keeps it if σ drops. If nothing passes, the step
  applies no scan.

Scan durations are capped at T − `reserve` (`Controller.pipelined_params`), so that the
check plus the longest scan fit in one period.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from tvflow.core import count, finite_real

from ._deadline import DeadlineProposer, accepts_deadline
from ._decision import Decision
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
        set_ = object.__setattr__
        for name, unit in (("tolerance", "µm"), ("spread", "µm"), ("angle_spread", "rad")):
            v = finite_real(f"PipelineParams.{name}", getattr(self, name), lo=0, unit=unit)
            set_(self, name, v)
        set_(self, "neighbours", count("PipelineParams.neighbours", self.neighbours, lo=0))
        if self.reserve is not None:
            set_(
                self, "reserve", finite_real("PipelineParams.reserve", self.reserve, lo=0, unit="s")
            )

    def reserve_for(self, period: float) -> float:
        """The check reserve [s] for a period T."""
        return min(0.1 * period, 0.05) if self.reserve is None else self.reserve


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
        self._proposer = DeadlineProposer()
        self._refine_takes_deadline: bool | None = None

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
                decision = self._rescore(
                    obs, targets, plan, assignment=assignment, deadline=deadline
                )
                if decision is None:
                    decision = self._stalled(obs, targets, assignment, time.perf_counter() - w0)
            else:
                self.redecisions += 1
        if decision is None:
            decision = self._proposer.propose(
                self.controller, obs, targets, assignment=assignment, deadline=deadline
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
        self.plan = self._proposer.propose(
            self.controller, start, targets, assignment=assignment, deadline=deadline
        )
        self.plan_from = start
        self.plan_work = int(getattr(self.plan, "candidates_evaluated", 0) or 0)
        return time.perf_counter() - w0

    # ------------------------------------------------------------------ internals

    def _stalled(self, p, targets, assignment, seconds: float) -> Decision:
        c = self.controller
        goal = np.asarray(targets, dtype=np.float64)[np.asarray(assignment)]
        sigma = float(objective(p, goal, c.objective))
        return Decision.idle(p, sigma, decision_ms=1e3 * seconds)

    def _rescore(self, p, targets, plan: Decision, *, assignment, deadline) -> Decision | None:
        """The controller's `refine_plan` of `plan` on the observed `p`, if acceptable;
        by `deadline` where its `refine_plan` takes ``deadline=`` (`accepts_deadline`)."""
        if plan.path is None:
            return None
        w0 = time.perf_counter()
        c = self.controller
        goal = np.asarray(targets, dtype=np.float64)[np.asarray(assignment)]
        sigma_now = float(objective(p, goal, c.objective))
        if self._refine_takes_deadline is None:
            self._refine_takes_deadline = accepts_deadline(c.refine_plan)
        extra = {"deadline": deadline} if self._refine_takes_deadline else {}
        refined = c.refine_plan(
            p, goal, plan, sigma_now=sigma_now, pipeline=self.params, rng=self.rng, **extra
        )
        if refined is None:
            return None
        return replace(refined, decision_ms=1e3 * (time.perf_counter() - w0))
