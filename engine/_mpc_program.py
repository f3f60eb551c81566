"""The whole program refined at once: Gauss–Newton on every segment's (centre, angle)
together, the real-time iteration of a pipelined "mpc" check.

A plan made for the predicted positions meets a frame that differs by a period's
diffusion and the detection noise, about 0.05 µm a bead. Refining its K segments one at a
time (Levenberg–Marquardt on 3 parameters, two step-map launches an iteration) takes
about 8K launches, more than a 50 ms period's check has (a launch costs ≈ 0.1–0.3 ms of
Python and Taichi overhead, whatever its size). Here the final positions are
differentiated with respect to all 3K parameters by the chain rule through the segments,

    ∂X_K/∂θ_k = J_K ⋯ J_{k+1} B_k,   J_m = ∂X_m/∂X_{m−1} (per bead, 2 × 2),
    B_k = ∂X_k/∂θ_k (`path_blocks`),

and damped Gauss–Newton steps on the RMS residual X_K − goal are taken, `JOINT_DAMPING`
tried at once. `FlowModel.program` runs the K segments of every trial, with their
Jacobians, in one kernel launch, so an iteration is one launch and gives the next one's
Jacobian. A step is kept only where the true σ drops.

For step-map models and plain objectives (no placed patterns or contact pairs to
re-align, no contacts, no temperature limit, no constraints on the frames); the caller
checks the result's constraints as for any plan.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ._deadline import SAFETY
from ._geometry import inside_window
from ._mpc_search import MAX_SHIFT, MAX_TURN, SegmentPlan, path_blocks
from ._objective import objective

__all__ = [
    "JOINT_DAMPING",
    "JOINT_ITERATIONS",
    "JointRefinement",
    "joint_refine",
    "program_jacobian",
]

JOINT_DAMPING = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
"""Levenberg dampings λ tried at once in every iteration, relative to the diagonal of JᵀJ."""

JOINT_ITERATIONS = 3
"""Gauss–Newton iterations of the joint refinement (under a deadline, while they fit)."""


def joint_refine(
    model,
    p,
    goal,
    paths,
    counts,
    objective_of,
    *,
    window,
    map_counts=None,
    until=None,
    iterations: int = JOINT_ITERATIONS,
) -> tuple[np.ndarray, np.ndarray, bool] | None:
    """Up to `iterations` joint damped Gauss–Newton steps of a K-segment program.

    Args:
        model: a step-map `FlowModel` ("map" mode; with `program`, an iteration is one
            kernel launch, else 2K).
        p: positions at the program's start [µm], (N, 2).
        goal: the targets the residual is measured to [µm], (N, 2).
        paths: the segments' paths [cx µm, cy µm, θ rad], (K, 3).
        counts: the segments' scan counts, (K,).
        objective_of: σ of final positions (L, N, 2) → (L,).
        window: (xmin, ymin, xmax, ymax) [µm] the path centres stay in.
        map_counts: the maps on the device (`FlowModel.program`).
        until: a `time.perf_counter()` deadline: no iteration starts that would end past it.

    Returns:
        (paths (K, 3), positions after each segment (K, N, 2), whether σ dropped: the
        paths as given where no step lowered it); None where the program cannot be
        predicted (NaN positions).
    """
    paths = np.asarray(paths, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(p, dtype=np.float64)
    t0 = time.perf_counter()
    X, J = _forward(model, p, paths[None], counts, map_counts)
    if not np.isfinite(X).all():
        return None
    sigma = float(objective_of(X[:, -1])[0])
    improved = False
    cost = time.perf_counter() - t0
    for _ in range(iterations):
        if until is not None and time.perf_counter() + SAFETY * cost > until:
            break
        t0 = time.perf_counter()
        trials = _trials(p, goal, paths, X[0], J[0], window)
        if not len(trials):
            break
        Xt, Jt = _forward(model, p, trials, counts, map_counts)
        sig = np.asarray(objective_of(Xt[:, -1]), dtype=np.float64)
        sig = np.where(np.isfinite(sig) & np.isfinite(Xt).all(axis=(1, 2, 3)), sig, np.inf)
        b = int(np.argmin(sig))
        cost = time.perf_counter() - t0
        if not sig[b] < sigma:
            break
        paths, X, J, sigma, improved = trials[b], Xt[b : b + 1], Jt[b : b + 1], float(sig[b]), True
    return paths, X[0], improved


def _trials(p, goal, paths, X, J, window) -> np.ndarray:
    """The damped Gauss–Newton steps of the program (K, 3) at `JOINT_DAMPING`, from its
    positions after each segment X (K, N, 2) and Jacobians J (K, N, 2, 2): trials
    (L, K, 3), those whose centres leave the window dropped."""
    K, N = len(paths), len(p)
    A2 = program_jacobian(p, paths, X, J).reshape(2 * N, 3 * K)
    H = A2.T @ A2
    g = A2.T @ (X[-1] - goal).reshape(-1)
    d = np.diag(H) + 1e-12 * (np.trace(H) / (3 * K) + 1.0)
    steps = []
    for lam in JOINT_DAMPING:
        try:
            dx = -np.linalg.solve(H + lam * np.diag(d), g).reshape(K, 3)
        except np.linalg.LinAlgError:
            continue
        shift = float(np.max(np.hypot(dx[:, 0], dx[:, 1]))) / MAX_SHIFT
        steps.append(dx / max(1.0, shift, float(np.max(np.abs(dx[:, 2]))) / MAX_TURN))
    if not steps:
        return np.empty((0, K, 3))
    trials = paths[None] + np.asarray(steps)
    trials[..., 2] = np.mod(trials[..., 2], 2.0 * math.pi)
    return trials[inside_window(trials[..., :2], window).all(axis=1)]


def program_jacobian(p, paths, X, J) -> np.ndarray:
    """∂X_K/∂(θ_1, …, θ_K) of a K-segment program from p (N, 2), shape (N, 2, 3K), columns
    (cx, cy, θ) of segment 1, then 2, …: by the chain rule from the positions after each
    segment X (K, N, 2) and each segment's ∂X_k/∂X_{k−1} J (K, N, 2, 2)."""
    K, N = len(paths), len(p)
    starts = np.concatenate([np.asarray(p)[None], X[:-1]])
    A = np.empty((N, 2, 3 * K))
    G = np.broadcast_to(np.eye(2), (N, 2, 2)).copy()  # J_K ⋯ J_{k+1}, per bead
    for k in range(K - 1, -1, -1):
        B = path_blocks(starts[k], paths[k : k + 1], X[k][None], J[k][None])[0]
        A[..., 3 * k : 3 * k + 3] = G @ B
        G = G @ J[k]
    return A


def _forward(model, p, paths, counts, map_counts) -> tuple[np.ndarray, np.ndarray]:
    """Positions after each segment (T, K, N, 2) and each segment's ∂X_k/∂X_{k−1}
    (T, K, N, 2, 2) for T programs (T, K, 3) from p (N, 2): one `program` launch, or
    (a model without it) per segment one trajectory and one Jacobian launch for all T,
    the programs' particles stacked and each one's own block of N kept."""
    T, K, N = len(paths), paths.shape[1], len(p)
    starts = np.broadcast_to(p, (T, N, 2))
    if hasattr(model, "program"):
        return model.program(starts, paths, scan_counts=counts, map_counts=map_counts)
    X = np.empty((T, K, N, 2))
    J = np.empty((T, K, N, 2, 2))
    q = starts
    pick = np.arange(T)
    for k in range(K):
        n, flat = int(counts[k]), q.reshape(T * N, 2)
        J[:, k] = model.step_jacobian(flat, paths[:, k], scan_count=n).reshape(T, T, N, 2, 2)[
            pick, pick
        ]
        q = model.trajectories(flat, paths[:, k], scan_count=n).reshape(T, T, N, 2)[pick, pick]
        X[:, k] = q
    return X, J


class JointRefinement:
    """`joint_program`, a mixin of `ModelPredictive` (it reads the
    controller's model, params, objective, constraints, temperature limit, contact rule,
    work budget and segment checks)."""

    model: Any
    params: Any
    objective: Any
    constraints: Any
    t_max: Any
    schedule: list[tuple[float, int]]
    _evaluated: int
    _allowed: Any  # `SegmentChecks._allowed(p, paths)`: (M,) bool
    _sigma: Any  # `SegmentRefinement._sigma(final, goal)`: σ
    contact_rule: Any  # `ContactChecks.contact_rule(n)`: None without contacts
    work: Any  # the decision's `WorkBudget`
    _clear: Any  # `SegmentChecks._clear(p, plan)`: beads kept apart along the segment
    feasible: Any  # `SegmentChecks.feasible(p, plans)`: the frame constraints hold

    def joint_ready(self, n_particles: int) -> bool:
        """Whether `refine_jointly` applies: a step-map model, no placed patterns or
        contact pairs, no contacts, no temperature limit, no constraints on the frames."""
        plain = not self.constraints.groups and not self.constraints.on_frames
        return (
            plain
            and self.t_max is None
            and getattr(self.model, "mode", None) == "map"
            and self.contact_rule(n_particles) is None
        )

    def joint_program(
        self, p, goal, segments, rungs, *, until, iterations=JOINT_ITERATIONS, keep_raw=False
    ) -> list[SegmentPlan] | None:
        """The program's K `segments` (`ScanSegment`s at schedule `rungs`) after
        `joint_refine` from p (N, 2) by `until` (a perf_counter deadline, or None), where
        it applies (`joint_ready`); None where it does not, where σ drops by nothing
        (unless `keep_raw`: the program as it is), or where a refined segment breaks
        `refine_program`'s checks (path distance, pair clearance, frame constraints)."""
        if not self.joint_ready(len(p)):
            return None
        o = self.objective
        scored = 0

        def sigma_of(final):
            nonlocal scored
            scored += len(final)
            return objective(final, goal, o)

        got = joint_refine(
            self.model,
            p,
            goal,
            np.array([s.path for s in segments]),
            np.array([s.scan_count for s in segments], dtype=np.int64),
            sigma_of,
            window=self.params.window,
            map_counts=[n for _, n in self.schedule],
            until=until,
            iterations=iterations,
        )
        self._evaluated += scored * len(segments)
        if got is None or not (got[2] or keep_raw):
            return None
        plans, q = [], p
        for path, final, j in zip(got[0], got[1], rungs, strict=True):
            plan = SegmentPlan(path.copy(), j, self._sigma(final, goal), final.copy())
            if not self._allowed(q, path[None])[0] or not self.feasible(q, [plan])[0]:
                return None
            if self.objective.repulsion_weight > 0 and not self._clear(q, plan):
                return None
            plans.append(plan)
            q = final
        return plans
