"""How "mpc" scores and refines a segment: σ of a predicted outcome (with placed patterns
and contact pairs re-aligned), the residual Jacobians of a path, Levenberg–Marquardt on
(centre, angle) at one dose, and the neighbouring doses; a mixin of `ModelPredictive`
(it reads the controller's model, schedule, window, objective, work budget and
`constraints`)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ._alignment import align_goal, project_jacobian
from ._constraints import Constraints
from ._deadline import SAFETY
from ._decision import ControllerParams
from ._geometry import inside_window
from ._mpc_search import LM_DAMPING, SegmentPlan, lm_trial_steps, path_jacobians
from ._objective import ObjectiveParams, objective

REFINE_ITERATIONS = 8
"""Levenberg–Marquardt iterations per refined candidate."""

DEADLINE_REFINE_ITERATIONS = 3
"""The same under a deadline (most of the gain comes in the first two or three)."""


class SegmentRefinement:
    """Scoring and refinement of "mpc"'s segments (see the module docstring)."""

    model: Any
    params: ControllerParams
    objective: ObjectiveParams
    schedule: list[tuple[float, int]]
    constraints: Constraints
    work: Any  # the decision's `WorkBudget`
    refine_iterations: int  # Levenberg–Marquardt iterations per candidate, this decision
    _evaluated: int
    _allowed: Any  # `SegmentChecks._allowed(p, paths)`: (M,) bool, the paths it lets through

    def _aligned(self, final, goal):
        """The goal with each contact pair (each `AlignedGroup`) re-placed onto `final`
        (..., N, 2) (`align_goal`); `goal` itself without such groups."""
        groups = self.constraints.groups
        return align_goal(final, goal, groups) if groups else goal

    def final(self, p, path, j: int) -> np.ndarray:
        """Predicted positions (N, 2) after the scans of rung j of `path`."""
        return self.model.trajectories(p, path[None], scan_count=self.schedule[j][1])[0]

    def _sigma(self, final, goal) -> float:
        s = float(objective(final, self._aligned(final, goal), self.objective))
        return s if math.isfinite(s) else math.inf

    def residual_jacobian(self, p, path, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Final positions (N, 2) and ∂X_final/∂(cx, cy, θ), shape (N, 2, 3).

        X_f = c + R Φ(Rᵀ(p − c)); with J = ∂X_f/∂p (lab frame, from the map's spline),
        ∂X_f/∂c = I − J and ∂X_f/∂θ = S (X_f − c) − J S (p − c), S = [[0, −1], [1, 0]].
        Models without a step map ("exact", "table") get central differences instead.
        """
        final, jac = self.residual_jacobians(p, np.asarray(path, dtype=np.float64)[None], n)
        return final[0], jac[0]

    def residual_jacobians(self, p, paths, n: int, final=None) -> tuple[np.ndarray, np.ndarray]:
        """`residual_jacobian` for M paths at once: (M, N, 2) and (M, N, 2, 3); `final`
        (M, N, 2) where already predicted."""
        return path_jacobians(self.model, p, paths, n, final)

    def refine(self, p, goal, path, j: int, sigma: float | None = None) -> SegmentPlan:
        """Levenberg–Marquardt on (cx, cy, θ) at dose rung j; σ never rises."""
        return self.refine_many(p, goal, np.asarray(path, dtype=np.float64)[None], j)[0]

    def refine_many(self, p, goal, paths, j: int) -> list[SegmentPlan]:
        """`refine` for M paths at one dose, batched: every iteration is one Jacobian
        call for the M paths and one trajectory call for M × len(LM_DAMPING) trials."""
        n = self.schedule[j][1]
        x = np.array(paths, dtype=np.float64).reshape(-1, 3)
        M = len(x)
        if self.work.remaining() <= 0:  # the deadline came: the batch's paths as they are
            final = self.model.trajectories(p, x, scan_count=n)
            return [SegmentPlan(x[m], j, self._sigma(final[m], goal), final[m]) for m in range(M)]
        t0 = time.perf_counter()
        final, A = self.residual_jacobians(p, x, n)
        # An iteration costs about a Jacobian call and a trajectory call of the trials:
        # one starts only while it still fits before the deadline (the last one measured).
        iteration = 2.0 * (time.perf_counter() - t0)
        best = np.array([self._sigma(f, goal) for f in final])
        lam = np.full(M, 0.1)
        active = np.ones(M, dtype=bool)
        damp = np.asarray(LM_DAMPING)
        L = len(damp)
        for _ in range(self.refine_iterations):
            if not active.any() or self.work.remaining() <= SAFETY * iteration:
                break
            t0 = time.perf_counter()
            idx = np.flatnonzero(active)
            try:
                step = lm_trial_steps(
                    project_jacobian(A[idx], self.constraints.groups),
                    final[idx] - self._aligned(final[idx], goal),
                    lam[idx],
                    damp,
                )
            except np.linalg.LinAlgError:
                break
            trial = x[idx, None, :] + step
            trial[..., 2] = np.mod(trial[..., 2], 2.0 * math.pi)
            flat = trial.reshape(-1, 3)
            ok = inside_window(flat[:, :2], self.params.window)
            ok[ok] = self._allowed(p, flat[ok])
            sig = np.full(len(flat), np.inf)
            f_all = np.empty((len(flat), *final.shape[1:]))
            if ok.any():
                f_new = self.model.trajectories(p, flat[ok], scan_count=n)
                f_all[ok] = f_new
                self._evaluated += int(ok.sum())
                s_new = objective(f_new, self._aligned(f_new, goal), self.objective)
                if self.constraints.on_frames:
                    s_new[~self.constraints.frames_allowed(f_new[:, None], p)] = np.inf
                sig[ok] = np.where(np.isfinite(s_new), s_new, np.inf)
            grid = sig.reshape(len(idx), L)
            pick = np.argmin(grid, axis=1)
            got = grid[np.arange(len(idx)), pick]
            better = got < best[idx]
            moved = idx[better]
            x[moved] = trial[better, pick[better]]
            best[moved] = got[better]
            lam[moved] = np.maximum(lam[moved] * damp[pick[better]] / 3.0, 1e-6)
            lam[idx[~better]] *= damp[-1]
            active[idx[~better]] = lam[idx[~better]] < 1e6
            if len(moved):
                known = f_all.reshape(len(idx), L, *final.shape[1:])[better, pick[better]]
                final[moved], A[moved] = self.residual_jacobians(p, x[moved], n, known)
            iteration = time.perf_counter() - t0
        # `final` holds each path's predicted outcome at its current x throughout.
        return [SegmentPlan(x[m], j, self._sigma(final[m], goal), final[m]) for m in range(M)]

    def _dose_search(self, p, goal, plan: SegmentPlan, rungs: list[int]) -> SegmentPlan:
        """Try the neighbouring doses with the refined path; refine again where better."""
        i = rungs.index(plan.rung) if plan.rung in rungs else -1
        for k in (i - 1, i + 1):
            if i < 0 or not (0 <= k < len(rungs)) or self.work.remaining() <= 0:
                continue
            j = rungs[k]
            final = self.final(p, plan.path, j)
            self._evaluated += 1
            s = self._sigma(final, goal)
            if s < plan.sigma:
                plan = self.refine(p, goal, plan.path, j, s)
        return plan
