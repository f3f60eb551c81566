"""Model-predictive controllers: random search (paper) and best-of-batch (greedy MPC).

Both implement `propose(positions, targets) -> Decision`: they sample candidate scan paths,
predict where every particle goes under each with the flow model's full trajectories, score
the outcomes with σ, and pick one. The assignment is fixed for the whole step.

In "map" mode one fused kernel per batch (`FlowModel.score_candidates`) does the look-up
and σ for every candidate and scan count, and only the chosen path's positions are
predicted; elsewhere (and with trajectory frames) one `FlowModel.trajectories` call per
batch and scan count feeds numpy's σ.
"""

from __future__ import annotations

import abc
import math
import time
from dataclasses import asdict
from functools import reduce

import numpy as np
from tvflow.core import points

from ._assignment import assign
from ._controller import Controller
from ._deadline import WorkBudget, effective_deadline
from ._decision import CANDIDATE_SAMPLE, Decision
from ._geometry import nearest_distance
from ._objective import objective, repulsion_energy, rms_distance
from ._reach import path_distance_cap
from ._sampling import DRAW_LIMIT_FACTOR, CandidateSampler
from ._stall import explain_stall

FIRST_CHUNK = 1024
"""Candidates in a decision's first chunk under a deadline (before its cost is known)."""
HISTORY_FRAMES_MAX = 64
"""Most recorded frames per trajectory for evaluating several durations in one pass."""


class SampledController(Controller):
    """The built-ins' common machinery: validation, assignment, sampling, timing, and the
    pipelined re-scoring of a plan's neighbourhood (see `Controller` for the arguments)."""

    def __init__(self, params, *, model, objective, period: float, rng=None) -> None:
        super().__init__(params, model=model, objective=objective, period=period, rng=rng)
        flow = model.params
        durations = params.durations if params.durations is not None else (self.period,)
        # One entry per distinct scan count, in the order given.
        self.schedule: list[tuple[float, int]] = []
        for i, d in enumerate(durations):
            if d > self.period * (1 + 1e-12):
                raise ValueError(
                    f"ControllerParams.durations[{i}] = {d:g} s exceeds the period "
                    f"{self.period:g} s"
                )
            n = flow.scan_count(d)
            if n < 1:
                raise ValueError(
                    f"ControllerParams.durations[{i}] = {d:g} s holds no scan at "
                    f"f = {flow.scan_frequency:g} Hz"
                )
            if n not in (m for _, m in self.schedule):
                self.schedule.append((float(d), n))
        self.sampler = CandidateSampler(
            params.window, flow.half_length, self.rng, min_distance=params.min_path_distance
        )
        self.work = WorkBudget(None, first=1)
        """The last decision's `WorkBudget` (its cost estimate seeds the next one)."""

    def _prepare(self, positions, targets, assignment):
        """Validate; return (positions (N, 2), assigned goals (N, 2), σ now, distance cap)."""
        p = points("positions", positions, max_abs=None)
        t = points(
            "targets", targets, shape=p.shape, max_abs=None, what="as many targets as particles"
        )
        if assignment is None:
            assignment = assign(p, t)
        assignment = np.asarray(assignment)
        if assignment.shape != (len(p),) or sorted(assignment.tolist()) != list(range(len(p))):
            raise ValueError(f"assignment must be a permutation of range({len(p)})")
        goal = t[assignment]
        sigma_now = float(objective(p, goal, self.objective))
        cap = math.inf
        if self.params.distance_cap:
            cap = self.params.distance_cap_factor * path_distance_cap(
                self.model.params,
                duration=max(d for d, _ in self.schedule),
                improvement=self.params.required_improvement,
                rms=float(rms_distance(p, goal)),
            )
        return p, goal, sigma_now, cap

    def start_work(self, deadline: float | None, start: float, *, first: int) -> WorkBudget:
        """A decision's `WorkBudget`: `deadline` as `ControllerParams.deadline` makes it,
        with the cost per unit measured in the decisions before."""
        self.work = WorkBudget(
            effective_deadline(self.params.deadline, deadline, start=start),
            first=first,
            seconds_per_unit=self.work.cost,
        )
        return self.work

    def propose(self, positions, targets, *, assignment=None, deadline=None) -> Decision:
        """Choose the scan path for one step.

        Args:
            positions: observed particle positions [µm], shape (N, 2).
            targets: target positions [µm], shape (N, 2).
            assignment: particle i goes to ``targets[assignment[i]]``; None computes the
                optimal (Hungarian) assignment here.
            deadline: a `time.perf_counter()` instant [s] by which to return (the loop's;
                `ControllerParams.deadline` may override it); None = no deadline. The
                work stops at the chunk that would pass it, with the best plan so far.

        Returns:
            The `Decision`; its predicted positions are in the order of `positions`.
        """
        start = time.perf_counter()
        self.start_work(deadline, start, first=min(self.params.batch, FIRST_CHUNK))
        p, goal, sigma_now, cap = self._prepare(positions, targets, assignment)
        self._candidate_sample = None
        self._best_seen = (math.inf, -1)  # (σ, schedule index) of the best outcome seen
        found, evaluated = self._search(p, goal, sigma_now, cap)
        self.work.settle(evaluated)  # random search may stop inside a chunk
        ms = 1e3 * (time.perf_counter() - start)
        if found is None:
            why = self._stall_reason(p, sigma_now, evaluated) + self._deadline_note(evaluated)
            return Decision.idle(
                p,
                sigma_now,
                decision_ms=ms,
                evaluated=evaluated,
                candidate_paths=self._candidate_sample,
                stall_reason=why,
            )
        path, duration, n, sigma, predicted, index = found
        dist = float(nearest_distance(path[None], p, self.model.params.half_length)[0])
        return Decision(
            path=path,
            duration=duration,
            scan_count=n,
            predicted_objective=float(sigma),
            current_objective=sigma_now,
            candidates_evaluated=evaluated,
            decision_ms=ms,
            predicted_positions=predicted,
            path_distance=dist,
            accepted_index=index,
            candidate_paths=self._candidate_sample,
        )

    def _stall_reason(self, p, sigma_now: float, evaluated: int) -> str:
        """One line on why this step found nothing (see `explain_stall`)."""
        best, j = self._best_seen
        shortest = min(range(len(self.schedule)), key=lambda i: self.schedule[i][1])
        return explain_stall(
            positions=p,
            window=self.params.window,
            half_length=self.model.params.half_length,
            evaluated=evaluated,
            sigma_now=sigma_now,
            best_sigma=best,
            required_improvement=self._required_improvement(),
            smallest_dose_best=len(self.schedule) > 1 and j == shortest,
            smallest_duration=self.schedule[shortest][0],
        )

    def _deadline_note(self, evaluated: int) -> str:
        """Said after a stall reason when the deadline, not the budget, ended the search."""
        cap = int(self.params.max_candidates or 0)
        if self.work.limited and evaluated < cap * len(self.schedule):
            return f" (the deadline stopped the search after {evaluated} outcomes)"
        return ""

    def _required_improvement(self) -> float | None:
        """p where this controller needs σ to drop by a fraction p (for the stall line)."""
        return None

    def _seen(self, sigma: np.ndarray, j: int) -> None:
        """Track the lowest σ seen this decision and its schedule index."""
        if len(sigma):
            m = float(np.min(sigma))
            if m < self._best_seen[0]:
                self._best_seen = (m, j)

    def _evaluate(self, p, goal, paths, n: int) -> tuple[np.ndarray, np.ndarray]:
        """σ (C,) and predicted final positions (C, N, 2) [µm] after `n` scans of each path.

        With `repulsion_frames` > 0 and repulsion in σ, V_LJ is the largest over the final
        positions and that many evenly spaced frames of each trajectory.
        """
        frames = self.params.repulsion_frames
        if frames == 0 or self.objective.repulsion_weight == 0.0:
            final = self.model.trajectories(p, paths, scan_count=n)
            return objective(final, goal, self.objective), final
        k = max(1, n // frames)
        if getattr(self.model, "mode", None) == "map":
            # Frames as separate look-ups of Φ_{jk} from the same start: "map" mode would
            # otherwise fall back to scan-by-scan for `record_every`.
            final = self.model.trajectories(p, paths, scan_count=n)
            at = [self.model.trajectories(p, paths, scan_count=j * k) for j in range(1, n // k + 1)]
            hist = np.stack(at, axis=2)
        else:
            final, hist = self.model.trajectories(p, paths, scan_count=n, record_every=k)
            hist = hist[:, :, 1:]
        o = self.objective
        v = np.max(repulsion_energy(np.swapaxes(hist, 1, 2), o), axis=1)
        v = np.maximum(v, repulsion_energy(final, o))
        return o.rms_weight * rms_distance(final, goal) + o.repulsion_weight * v, final

    def _evaluate_all(self, p, goal, paths) -> list[tuple[np.ndarray, np.ndarray]]:
        """`_evaluate` for each entry of `self.schedule`.

        Without trajectory frames, scan-by-scan modes get every duration from one pass,
        recording every gcd(scan counts) scans, when that history is small; otherwise (and
        in "map" mode, whose look-ups are per scan count) one call per scan count.
        """
        counts = [n for _, n in self.schedule]
        plain = self.params.repulsion_frames == 0 or self.objective.repulsion_weight == 0.0
        if plain and len(counts) > 1 and getattr(self.model, "mode", None) != "map":
            k = reduce(math.gcd, counts)
            frames = max(counts) // k + 1
            if frames <= HISTORY_FRAMES_MAX and len(paths) * len(p) * frames * 16 <= 1 << 28:
                _, hist = self.model.trajectories(p, paths, scan_count=max(counts), record_every=k)
                finals = [np.ascontiguousarray(hist[:, :, n // k]) for n in counts]
                return [(objective(f, goal, self.objective), f) for f in finals]
        return [self._evaluate(p, goal, paths, n) for n in counts]

    def _fused(self, n_particles: int) -> bool:
        """Whether σ comes from the model's fused decision kernel (`score_candidates`):
        in "map" mode, without trajectory frames, for as many particles as it takes."""
        model = self.model
        o = self.objective
        if getattr(model, "mode", None) != "map" or not hasattr(model, "score_candidates"):
            return False
        if o.repulsion_weight != 0.0:
            from tvflow.kernels import SCORE_PARTICLES_MAX

            if self.params.repulsion_frames > 0 or n_particles > SCORE_PARTICLES_MAX:
                return False
        return True

    def _score(self, p, goal, paths, counts, map_counts=None) -> np.ndarray:
        """σ (C,) of each path after its own scan count, from the fused kernel
        (`map_counts`: the kernel's set of maps, see `FlowModel.score_candidates`)."""
        # ObjectiveParams' fields are the kernel's weights: γ, δ, 2d and ε.
        weights = asdict(self.objective)
        return self.model.score_candidates(
            p, paths, scan_counts=counts, targets=goal, map_counts=map_counts, **weights
        ).sigma

    def _predict(self, p, path, n: int) -> np.ndarray:
        """Predicted positions (N, 2) after `n` scans of one path."""
        return self.model.trajectories(p, path[None], scan_count=n)[0]

    def _batches(self, particles: np.ndarray, cap: float):
        """Yield (candidates (k, 4), offset) batches until `max_candidates` are drawn.

        Candidate rows are [centre_x, centre_y, angle, u] (see `CandidateSampler.raw`).
        """
        budget = int(self.params.max_candidates or 0)  # always set by ControllerParams
        draw_budget = DRAW_LIMIT_FACTOR * budget
        done = 0
        while done < budget and draw_budget > 0:
            want = self.work.next_chunk(min(self.params.batch, budget - done))
            if want == 0:  # the deadline: the best found so far stands
                return
            paths, used = self.sampler.draw(
                want, particles, max_distance=cap, draw_budget=draw_budget
            )
            draw_budget -= used
            if len(paths) == 0:
                return
            if done == 0:
                self._candidate_sample = paths[:CANDIDATE_SAMPLE, :3].copy()
            yield paths, done
            self.work.done(len(paths))
            done += len(paths)

    @abc.abstractmethod
    def _search(self, p, goal, sigma_now: float, cap: float):
        """Return ((path, duration, n, σ, predicted (N,2), index) or None, evaluated)."""

    def _refine_schedule(self, plan: Decision) -> list[tuple[float, int]]:
        """The (duration s, scan count) pairs a plan's neighbours are scored at."""
        return list(self.schedule)

    def refine_plan(self, positions, goal, plan, *, sigma_now, pipeline, rng):
        """The best of the planned path and `pipeline.neighbours` perturbations of it
        (centre ± `spread` µm, angle ± `angle_spread` rad), scored on `positions`, if
        `accepts` it; a multi-segment plan is re-predicted as it is (`Controller`)."""
        if len(plan.segments) > 1:
            return super().refine_plan(
                positions, goal, plan, sigma_now=sigma_now, pipeline=pipeline, rng=rng
            )
        p = np.asarray(positions, dtype=np.float64)
        k = pipeline.neighbours
        paths = np.repeat(np.asarray(plan.path, dtype=np.float64)[None], k + 1, axis=0)
        if k:
            paths[1:, :2] += rng.normal(0.0, pipeline.spread, size=(k, 2))
            paths[1:, 2] += rng.normal(0.0, pipeline.angle_spread, size=k)
        best = None
        evaluated = 0
        for duration, n in self._refine_schedule(plan):
            sigma, final = self._evaluate(p, goal, paths, n)
            sigma = np.where(np.isnan(sigma), np.inf, sigma)
            evaluated += len(paths)
            i = int(np.argmin(sigma))
            if best is None or sigma[i] < best[0]:
                best = (float(sigma[i]), paths[i].copy(), duration, n, final[i].copy())
        assert best is not None
        sigma, path, duration, n, predicted = best
        if not self.accepts(sigma, sigma_now):
            return None
        return Decision(
            path=path,
            duration=duration,
            scan_count=n,
            predicted_objective=sigma,
            current_objective=sigma_now,
            candidates_evaluated=evaluated,
            decision_ms=0.0,
            predicted_positions=predicted,
            path_distance=float(nearest_distance(path[None], p, self.model.params.half_length)[0]),
        )


class RandomSearch(SampledController):
    """The paper's random search (Methods, Fig. 1c).

    Candidates are drawn in batches of `batch` and evaluated together; the first in sampling
    order with σ_pred <= (1 − p)·σ_now is applied. When `max_candidates` pass without one,
    the step is stalled and applies no scan.

    With several `durations` (an extension; the paper scans the full period), the duration
    is one more random parameter of a candidate, drawn uniformly from the list.
    """

    def accepts(self, sigma: float, sigma_now: float) -> bool:
        """σ ≤ (1 − p) σ_now."""
        return sigma <= (1.0 - self.params.required_improvement) * sigma_now

    def _required_improvement(self) -> float | None:
        return self.params.required_improvement

    def _refine_schedule(self, plan: Decision) -> list[tuple[float, int]]:
        return [(plan.duration, plan.scan_count)]

    def _search(self, p, goal, sigma_now, cap):
        threshold = (1.0 - self.params.required_improvement) * sigma_now
        J = len(self.schedule)
        evaluated = 0
        for cands, offset in self._batches(p, cap):
            paths = cands[:, :3]
            choice = np.minimum((cands[:, 3] * J).astype(np.intp), J - 1)
            pred = None
            if self._fused(len(p)):
                counts = np.array([n for _, n in self.schedule])[choice]
                sigma = self._score(p, goal, paths, counts)
            else:
                pred = np.empty((len(paths), len(p), 2))
                sigma = np.empty(len(paths))
                for j, (_, n) in enumerate(self.schedule):
                    sel = np.flatnonzero(choice == j)
                    if len(sel):
                        sigma[sel], pred[sel] = self._evaluate(p, goal, paths[sel], n)
            for j in range(J):
                sel = choice == j
                if sel.any():
                    self._seen(np.where(np.isnan(sigma[sel]), np.inf, sigma[sel]), j)
            evaluated += len(paths)
            ok = np.flatnonzero(sigma <= threshold)
            if len(ok):
                i = int(ok[0])
                self.sampler.unread(i + 1)
                duration, n = self.schedule[choice[i]]
                chosen = pred[i].copy() if pred is not None else self._predict(p, paths[i], n)
                return (
                    paths[i].copy(),
                    duration,
                    n,
                    sigma[i],
                    chosen,
                    offset + i,
                ), evaluated
        return None, evaluated


class BestOfBatch(SampledController):
    """Greedy MPC: the best of `max_candidates` paths × every duration, if it lowers σ.

    Each candidate path is evaluated at each scan duration (one trajectories call per batch
    and distinct scan count); the laser scans for the chosen duration and then waits for the
    rest of the period.
    """

    def _search(self, p, goal, sigma_now, cap):
        best = None
        best_sigma = sigma_now
        evaluated = 0
        fused = self._fused(len(p))
        for cands, offset in self._batches(p, cap):
            paths = cands[:, :3]
            if fused and len(self.schedule) == 1:  # one duration: no tiled copy
                outcomes = [(self._score(p, goal, paths, self.schedule[0][1]), None)]
            elif fused:
                # Every path at every duration in one kernel call, duration-major.
                C, J = len(paths), len(self.schedule)
                counts = np.repeat([n for _, n in self.schedule], C)
                sigmas = self._score(p, goal, np.tile(paths, (J, 1)), counts).reshape(J, C)
                outcomes = [(sigmas[j], None) for j in range(J)]
            else:
                outcomes = self._evaluate_all(p, goal, paths)
            for j, ((duration, n), (sigma, pred)) in enumerate(
                zip(self.schedule, outcomes, strict=True)
            ):
                sigma = np.where(np.isnan(sigma), np.inf, sigma)
                self._seen(sigma, j)
                evaluated += len(paths)
                i = int(np.argmin(sigma))
                if sigma[i] < best_sigma:
                    best_sigma = float(sigma[i])
                    chosen = pred[i].copy() if pred is not None else None
                    best = (paths[i].copy(), duration, n, best_sigma, chosen, offset + i)
        if best is not None and best[4] is None:
            path, duration, n, sigma, _, index = best
            best = (path, duration, n, sigma, self._predict(p, path, n), index)
        return best, evaluated
