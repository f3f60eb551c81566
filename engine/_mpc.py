"""The default controller, "mpc": greedy segments of refined best-of-batch paths.

One decision plans a program of up to K scan paths for the period, one segment at a time,
each on the predicted outcome of the ones before (the AOD switches paths between scans):

1. **Batch.** Candidate paths: part uniform in the window (the paper's), part aimed at the
   particles with the largest errors (a path through the particle along its error, which
   pushes it back along the path, or a parallel path beside it, whose return flow pushes
   it the same way), chosen with probability ∝ |error|². Each candidate is evaluated at
   every dose of a ladder (the full period down to about 1/256 of it, powers of two in
   scans), one step-map look-up per candidate × particle × dose.
2. **Refine.** The best few (path, dose) pairs are refined in continuous (centre, angle) by
   Levenberg–Marquardt on the residuals X_final − goal, with the Jacobian from the step
   map (`FlowModel.step_jacobian`, chain rule through q = R(−θ)(p − c)); a step is kept
   only if the true σ (repulsion included) drops and the constraints hold. Then the
   neighbouring doses of the ladder are tried with the refined path.
3. **Segments.** Another segment is planned while scan time is left and it lowers σ by
   at least `SEGMENT_GAIN` (under a temperature limit, up to `TEMPERATURE_SEGMENTS` of
   `TEMPERATURE_SEGMENT_GAIN`, and doses down to `TEMPERATURE_LADDER_MIN_FRACTION`: the
   paths keep away from every bead, so each gains little, and a near one few scans).
4. **Horizon.** When no single segment lowers σ (a local minimum, e.g. two groups that
   must pass each other), a beam search over H steps (`_planner.plan_horizon`) looks for
   a first step whose H-step outcome is better, and applies it.

Under a deadline the aimed program (`_mpc_aimed`: one push per bead, worst first, refined
jointly) rivals the greedy segments, and the pipelined check refits the whole program at
once (`_mpc_program`); both where the objective is plain and the model has a step map.

Constraints: path centres stay in the window; `min_path_distance`; and `max_temperature_rise`,
checked at the particles' positions at the start, at frames during, and at the end of every
segment (`_temperature`); with contacts (`set_contacts`) on contact-resolved frames, and each
segment starts where contacts left the one before (`_mpc_contacts`). The hard constraints
of `set_constraints` (`Constraints`: apart pairs and protected zones) reject a candidate
whose path touches or heats a zone, or whose predicted trajectory, sampled every
n / `CONSTRAINT_FRAMES` scans, brings an apart pair too close or a bead into a keep-out
zone.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import replace

import numpy as np
from tvflow.core import ScanSegment

from ._constraints import Constraints
from ._controllers import SampledController
from ._deadline import SAFETY
from ._decision import METHOD_OPTIONS, MPC_PATHS, Decision
from ._geometry import nearest_distance
from ._mpc_aimed import AimedProgram
from ._mpc_checks import SegmentChecks
from ._mpc_contacts import ContactChecks
from ._mpc_effort import (
    CHECK_SHARE,
    REFINE_TOP,
    SEGMENTS_DEFAULT,
    DeadlineEffort,
)
from ._mpc_program import JointRefinement
from ._mpc_refine import REFINE_ITERATIONS, SegmentRefinement
from ._mpc_search import (
    LADDER_MIN_FRACTION,
    TEMPERATURE_LADDER_MIN_FRACTION,
    TEMPERATURE_MARGIN,
    TEMPERATURE_PER_DOSE,
    TEMPERATURE_POOL,
    TEMPERATURE_SEGMENT_GAIN,
    TEMPERATURE_SEGMENTS,
    SegmentPlan,
    aimed_candidates,
    dose_ladder,
    pipelined_mpc_budget,
)
from ._objective import objective, rms_distance
from ._planner import plan_horizon
from ._stall import explain_stall
from ._temperature import HotZone, safe_distance

FIRST_GAIN = 1e-4
"""The first segment must lower σ by at least this fraction, or the step stalls."""

SEGMENT_GAIN = 0.005
"""A further segment must lower σ by at least this fraction to be added."""

DOSE_PATIENCE = 2
"""Longer doses evaluated after the best so far before the rest of the ladder is skipped."""

LATER_SEGMENT_SHARE = 0.5
"""Later segments of a period draw this share of `max_candidates`."""
REFINE_SHARE = 0.5
"""Under a deadline, a segment's candidate batch is sized to this share of the time left
(refining its best paths takes the rest)."""

REPULSION_SHORTLIST = 128
"""Per dose, how many candidates (best by the RMS term) get the full σ with repulsion."""

HORIZON_AUTO = 2
"""Steps of lookahead tried when the greedy step stalls and `horizon` is left out."""


class ModelPredictive(
    DeadlineEffort,
    AimedProgram,
    JointRefinement,
    ContactChecks,
    SegmentRefinement,
    SegmentChecks,
    SampledController,
):
    """The default controller (method "mpc"); see the module docstring.

    `durations` replaces the dose ladder; `max_candidates` is the batch of paths per
    segment; `segments` caps the paths per period (default: see the module docstring);
    `horizon` sets the lookahead (default: greedy, `HORIZON_AUTO` steps when stalled);
    under a deadline, with `segments` left out, up to one segment per bead (at least
    `SEGMENTS_DEFAULT`, at most `SEGMENTS_MAX`) while time is left, each with a lighter
    refinement (`DEADLINE_REFINE_TOP`, `DEADLINE_REFINE_ITERATIONS`);
    `required_improvement` is not used (any decrease of σ is taken).
    """

    default_max_candidates = MPC_PATHS
    options = frozenset(METHOD_OPTIONS)
    hard_constraints = True

    def __init__(self, params, *, model, objective, period: float, rng=None) -> None:
        super().__init__(params, model=model, objective=objective, period=period, rng=rng)
        flow = model.params
        cool = params.max_temperature_rise is not None  # far-field paths: small gains each
        if params.durations is None:
            shortest = [LADDER_MIN_FRACTION, TEMPERATURE_LADDER_MIN_FRACTION][cool]
            self.schedule = dose_ladder(flow, self.period, shortest)
        self.schedule.sort(key=lambda s: -s[1])
        self.period_scans = flow.scan_count(self.period)
        self._segments_untimed = params.segments or [SEGMENTS_DEFAULT, TEMPERATURE_SEGMENTS][cool]
        self.segments_max = self._segments_untimed
        self.refine_top = REFINE_TOP
        self.refine_iterations = REFINE_ITERATIONS
        self._check_window: float | None = None  # [s] the last pipelined check's reserve
        self._predict_cost: float | None = None  # [s] re-predicting one segment there
        self._refine_cost: float | None = None  # [s] refining one segment there
        self._gain = TEMPERATURE_SEGMENT_GAIN if cool else SEGMENT_GAIN
        self.horizon = params.horizon
        limit = params.max_temperature_rise  # planned to TEMPERATURE_MARGIN below it
        self.t_max = None if limit is None else limit * (1.0 - TEMPERATURE_MARGIN)
        self._hot = None if self.t_max is None else HotZone(flow, self.t_max)
        self._t_safe = math.inf if self._hot is None else safe_distance(flow, self.t_max)
        self._blocked = False
        self._evaluated = 0
        self.constraints = Constraints()

    # ------------------------------------------------------------------ public
    def propose(self, positions, targets, *, assignment=None, deadline=None) -> Decision:
        """Plan this period's scan program (see `Controller.propose`). Under a deadline
        the first segment's batch is sized to the measured cost, later segments are
        planned only while time is left, and refinement stops at the deadline."""
        start = time.perf_counter()
        self.start_work(deadline, start, first=min(self.params.max_candidates or 1, 1024))
        p, goal, sigma_now, _ = self._prepare(positions, targets, assignment)
        self._set_effort(len(p))
        self._candidate_sample = None
        self._best_seen = (math.inf, -1)
        self._blocked = self._jammed = False
        self._evaluated = 0
        # Under a deadline, the aimed program (every bead's push at once) is a rival.
        aimed = None
        if self.work.limited and self.params.segments is None and self.joint_ready(len(p)):
            aimed = self.aimed_rival(p, goal)
        plans = self._plan_segments(p, goal, sigma_now)
        if aimed and aimed[-1].sigma < min(sigma_now * (1.0 - FIRST_GAIN), _last_sigma(plans)):
            plans = aimed
        if not plans and (self.horizon is None or self.horizon > 1) and len(p) and not self.jammed:
            first = plan_horizon(self, p, goal, sigma_now, horizon=self.horizon or HORIZON_AUTO)
            if first is not None:
                plans = [first]
        ms = 1e3 * (time.perf_counter() - start)
        if not plans:
            shortest = len(self.schedule) - 1
            return Decision.idle(
                p,
                sigma_now,
                decision_ms=ms,
                evaluated=self._evaluated,
                candidate_paths=self._candidate_sample,
                stall_reason=explain_stall(
                    positions=p,
                    window=self.params.window,
                    half_length=self.model.params.half_length,
                    evaluated=self._evaluated,
                    sigma_now=sigma_now,
                    best_sigma=self._best_seen[0],
                    smallest_dose_best=len(self.schedule) > 1 and self._best_seen[1] == shortest,
                    smallest_duration=self.schedule[shortest][0],
                    temperature_blocked=self._blocked,
                    jammed=self._jammed,
                ),
            )
        segments = tuple(
            ScanSegment(pl.path, self.schedule[pl.rung][0], self.schedule[pl.rung][1])
            for pl in plans
        )
        peak = math.nan
        if self.t_max is not None:
            peak = self._program_peak(p, plans)
        first = plans[0]
        dist = float(nearest_distance(first.path[None], p, self.model.params.half_length)[0])
        return Decision(
            path=first.path,
            duration=sum(s.duration for s in segments),
            scan_count=sum(s.scan_count for s in segments),
            predicted_objective=float(plans[-1].sigma),
            current_objective=sigma_now,
            candidates_evaluated=self._evaluated,
            decision_ms=ms,
            predicted_positions=plans[-1].final,
            path_distance=dist,
            accepted_index=None,
            candidate_paths=self._candidate_sample,
            segments=segments,
            peak_temperature_rise=peak,
        )

    def refine_plan(self, positions, goal, plan, *, sigma_now, pipeline, rng, deadline=None):
        """`refine_program` by `deadline` (the check's: the pipeline's reserve after the
        frame; None = none); where the plan does not fit, re-predicted as it is."""
        start = time.perf_counter()
        self.start_work(deadline, start, first=1)
        self._set_effort(len(positions))
        if self.work.deadline is not None:
            # The check's own bookkeeping (σ now, the decision) takes the rest.
            self.work.deadline = start + CHECK_SHARE * (self.work.deadline - start)
            self._check_window = self.work.deadline - start
        refined = self.refine_program(positions, goal, plan, sigma_now)
        if refined is not None:
            return refined
        return super().refine_plan(
            positions, goal, plan, sigma_now=sigma_now, pipeline=pipeline, rng=rng
        )

    @classmethod
    def pipelined_params(cls, params, *, period: float, reserve: float):
        """With the dose ladder (no `durations`), the ladder and segments fill
        T − reserve and the default batch is sized to it (`pipelined_mpc_budget`);
        given durations are capped as for any controller."""
        if params.durations is not None:
            return super().pipelined_params(params, period=period, reserve=reserve)
        scan_time = period - reserve
        return pipelined_mpc_budget(params, scan_time), scan_time

    def refine_program(self, positions, goal, plan: Decision, sigma_now: float):
        """`plan` (made for other positions) refined segment by segment on `positions`.

        Each segment's path is refined by Levenberg–Marquardt at its own dose, on the
        predicted outcome of the refined segments before it; the constraints (window,
        path distance, pair clearance, temperature) are checked as in `propose`. Returns
        the refined Decision, or None when the plan does not fit (another dose list) or
        no longer lowers σ. Used by the pipelined loop when a frame arrives.
        """
        if plan.path is None:
            return None
        rung = {n: j for j, (_, n) in enumerate(self.schedule)}
        segments = plan.segments or (ScanSegment(plan.path, plan.duration, plan.scan_count),)
        if any(s.scan_count not in rung for s in segments):
            return None
        p = np.asarray(positions, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        rungs = [rung[s.scan_count] for s in segments]
        joint = self.joint_program(p, goal, segments, rungs, until=self.work.deadline)
        if joint is not None:
            return self._refined(plan, p, joint, segments, sigma_now)
        q = p
        plans: list[SegmentPlan] = []
        until = self.work.deadline
        for k, s in enumerate(segments):
            t0 = time.perf_counter()
            refine = True
            if until is not None:
                # Refinement stops in time for the segments after this one to be predicted.
                rest = len(segments) - 1 - k
                self.work.deadline = until - rest * SAFETY * (self._predict_cost or 0.0)
                refine = self.work.remaining() > SAFETY * (self._refine_cost or 0.0)
                if not refine:
                    self.work.deadline = -math.inf  # `refine` then predicts only
            pl = self.contact_plan(q, goal, self.refine(q, goal, s.path, rung[s.scan_count]))
            if until is not None:
                cost = time.perf_counter() - t0
                if refine:
                    self._refine_cost = _running_mean(self._refine_cost, cost)
                else:
                    self._predict_cost = _running_mean(self._predict_cost, cost)
            if self.objective.repulsion_weight > 0 and not self._clear(q, pl):
                return None
            if self.t_max is not None and not self.segment_cool(q, pl):
                return None
            if not self.feasible(q, [pl])[0]:
                return None
            plans.append(pl)
            q = pl.final
        self.work.deadline = until
        return self._refined(plan, p, plans, segments, sigma_now)

    def _refined(self, plan: Decision, p, plans, segments, sigma_now: float):
        """`plan` with its segments' refined `plans`, or None where σ does not drop."""
        if not plans[-1].sigma < sigma_now:
            return None
        new = tuple(
            ScanSegment(pl.path, s.duration, s.scan_count)
            for pl, s in zip(plans, segments, strict=True)
        )
        half = self.model.params.half_length
        return replace(
            plan,
            path=new[0].path,
            segments=new,
            predicted_positions=plans[-1].final,
            predicted_objective=float(plans[-1].sigma),
            current_objective=sigma_now,
            path_distance=float(nearest_distance(new[0].path[None], p, half)[0]),
            peak_temperature_rise=(
                self._program_peak(p, plans) if self.t_max is not None else math.nan
            ),
        )

    def _search(self, p, goal, sigma_now, cap):  # pragma: no cover - propose is overridden
        raise NotImplementedError("ModelPredictive plans in propose()")

    # ------------------------------------------------------------------ segments
    def _plan_segments(self, p, goal, sigma_now: float) -> list[SegmentPlan]:
        plans: list[SegmentPlan] = []
        q = p
        sigma = sigma_now
        left = self.period_scans
        for k in range(self.segments_max):
            rungs = [j for j, (_, n) in enumerate(self.schedule) if n <= left]
            if not rungs:
                break
            share = 1.0 if k == 0 else LATER_SEGMENT_SHARE
            # The batch gets half the time left; refining its best takes the rest.
            want = max(1, int(share * (self.params.max_candidates or 1)))
            count = self.work.next_chunk(want, share=REFINE_SHARE)
            if count == 0:  # the deadline: the segments planned so far stand
                break
            plan = self.best_segment(q, goal, rungs, count=count)
            if plan is None:
                break
            need = sigma * (1.0 - (self._gain if k else FIRST_GAIN))
            if not plan.sigma < need:
                break
            plans.append(plan)
            q, sigma = plan.final, plan.sigma
            left -= self.schedule[plan.rung][1]
        return plans

    def best_segment(self, p, goal, rungs: list[int], *, count: int | None = None):
        """The best refined (path, dose) from `rungs` for positions p, or None."""
        pool = self.batch(p, goal, rungs, count=count)
        if not pool:
            return None
        plans: list[SegmentPlan] = []
        top = pool[: self.refine_top]
        for j in sorted({j for _, _, j in top}):
            group = np.array([path for _, path, jj in top if jj == j])
            plans.extend(self.refine_many(p, goal, group, j))
        plans.sort(key=lambda pl: pl.sigma)
        best: SegmentPlan | None = plans[0] if plans else None
        if best is not None:
            best = self._dose_search(p, goal, best, rungs)
        # [model] contacts: the best few re-predicted with hard spheres (a jam is noted).
        checked = None
        if best is not None and self.contact_radius is not None:
            best = checked = self.contact_checked(
                p, goal, [best, *plans, *self.pool_plans(p, pool)]
            )
        # With repulsion on, beads must not pass through each other during the segment:
        # the best plan that keeps every pair PAIR_CLEARANCE apart at its frames.
        if best is not None and self.objective.repulsion_weight > 0 and not self._clear(p, best):
            raw = self.pool_plans(p, pool)
            best = next((pl for pl in [*plans, *raw] if self._clear(p, pl)), None)
        # The temperature limit along the segment: the best plan that keeps it, refined
        # ones first, then the rest of the batch's pool in order of σ.
        if best is not None and self.t_max is not None and not self.segment_cool(p, best):
            self._blocked = True
            raw = self.pool_plans(p, pool)
            best = next((pl for pl in [*plans, *raw] if self.segment_cool(p, pl)), None)
        # The hard constraints along the trajectory: the best plan that keeps them.
        if best is not None and self.constraints.on_frames and not self.feasible(p, [best])[0]:
            rest = [pl for pl in [*plans, *self.pool_plans(p, pool)] if pl is not best]
            ok = self.feasible(p, rest)
            best = rest[int(np.argmax(ok))] if ok.any() else None
        # A plan taken past the contact re-check: its final positions with contacts too.
        return best if best is None or best is checked else self.contact_plan(p, goal, best)

    # ------------------------------------------------------------------ batch
    def candidates(self, p, goal, count: int) -> np.ndarray:
        """`count` candidate paths (≤ count after the constraints), shape (k, 3)."""
        paths = aimed_candidates(
            self.rng,
            self.params.window,
            self.model.params.half_length,
            p,
            goal,
            count,
            hot=self._hot,
        )
        return paths[self._allowed(p, paths)]

    def batch(self, p, goal, rungs: list[int], *, count: int | None = None):
        """Evaluate candidates at every rung; [(σ, path (3,), rung)] best first (≤ 4·top)."""
        try:
            return self._batch(p, goal, rungs, count=count)
        finally:
            self.work.done(int(count or 0))  # the batch's cost per candidate, for the next

    def _batch(self, p, goal, rungs: list[int], *, count: int | None = None):
        paths = self.candidates(p, goal, int(count or self.params.max_candidates or 1))
        if self._candidate_sample is None:
            self._candidate_sample = paths[:256].copy()
        if not len(paths):
            return []
        if self._fused_batch(len(p)):
            return self._batch_fused(p, goal, paths, rungs)
        o = self.objective
        pool: list[tuple[float, int, int]] = []
        keep = 2 * REFINE_TOP if self.t_max is None else TEMPERATURE_POOL
        # Shortest dose first; stop once `DOSE_PATIENCE` longer doses in a row do worse
        # than the best so far (near the targets, long doses only overshoot).
        running = math.inf
        worse = 0
        for j in sorted(rungs, key=lambda j: self.schedule[j][1]):
            if worse >= DOSE_PATIENCE:
                break
            n = self.schedule[j][1]
            final = self.model.trajectories(p, paths, scan_count=n)
            self._evaluated += len(paths)
            aligned = self._aligned(final, goal)
            sigma = o.rms_weight * rms_distance(final, aligned)
            sigma = np.where(np.isnan(sigma), np.inf, sigma)
            if o.repulsion_weight != 0.0:
                short = np.argsort(sigma)[:REPULSION_SHORTLIST]
                full = np.full_like(sigma, np.inf)
                full[short] = objective(final[short], self._aligned(final[short], goal), o)
                sigma = np.where(np.isnan(full), np.inf, full)
            if self.t_max is not None:
                short = np.argsort(sigma)[: 4 * keep]
                cool = self._cool(final[short], paths[short])
                sigma[short[~cool]] = np.inf
                if not cool.all():
                    self._blocked = True
            if self.constraints.on_frames:
                sigma[~self.constraints.frames_allowed(final[:, None], p)] = np.inf
            top = np.argsort(sigma)[:keep]
            self._track(sigma[top], j)
            here = float(sigma[top[0]]) if len(top) else math.inf
            worse = worse + 1 if here >= running else 0
            running = min(running, here)
            pool.extend((float(sigma[i]), int(i), j) for i in top if np.isfinite(sigma[i]))
        pool.sort()
        if self.t_max is None:
            return [(s, paths[i].copy(), j) for s, i, j in pool[: 4 * REFINE_TOP]]
        # The best overall, then each dose's best: where the long doses heat a bead on the
        # way (checked along the segment), a shorter one may not.
        chosen = pool[:TEMPERATURE_POOL]
        per_dose = Counter(j for _, _, j in chosen)
        for s, i, j in pool[TEMPERATURE_POOL:]:
            if per_dose[j] < TEMPERATURE_PER_DOSE:
                chosen.append((s, i, j))
                per_dose[j] += 1
        return [(s, paths[i].copy(), j) for s, i, j in chosen]

    def _track(self, sigma, j: int) -> None:
        if len(sigma) and float(np.min(sigma)) < self._best_seen[0]:
            self._best_seen = (float(np.min(sigma)), j)


def _running_mean(old: float | None, new: float) -> float:
    """A cost estimate [s] that follows the measured ones (weight 0.2 on the newest)."""
    return new if old is None else 0.8 * old + 0.2 * new


def _last_sigma(plans) -> float:
    """σ after a program's last segment; +inf for none."""
    return plans[-1].sigma if plans else math.inf
