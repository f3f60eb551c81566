"""How "mpc" spends a deadline: the segments and refinement of one decision, and the
batch scored at every dose in one fused-kernel call; a mixin of `ModelPredictive` (it
reads the controller's work budget, schedule, params, temperature limit, constraints and
objective).

Without a deadline the effort is fixed (`segments`, default `SEGMENTS_DEFAULT`; the best
`REFINE_TOP` candidates of a segment refined by `REFINE_ITERATIONS` Levenberg–Marquardt
iterations), so a seed reproduces a run. Under one, the time goes to more segments, up to
one per bead, each refined lightly, and no more than the pipelined check can re-predict
in its reserve (measured at the checks before).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._deadline import SAFETY
from ._decision import SEGMENTS_MAX, ControllerParams
from ._mpc_refine import DEADLINE_REFINE_ITERATIONS, REFINE_ITERATIONS

SEGMENTS_DEFAULT = 4
"""Most segments per period when `segments` is left to the controller."""

REFINE_TOP = 4
"""Batch candidates refined per segment."""

DEADLINE_REFINE_TOP = 1
"""Under a deadline, batch candidates refined per segment: the time goes to more segments
(at T = 0.05 s, 9 beads, refining four candidates by eight iterations left time for about
one segment a period)."""

CHECK_SHARE = 0.8
"""Under a deadline, the pipelined check refits the plan in this share of its reserve (the
rest is the loop's), and the plan holds no more segments than it can re-predict there."""

DEADLINE_SEGMENTS_PER_BEAD = 1
"""Under a deadline, "mpc" plans up to this many segments per bead while time is left,
between `SEGMENTS_DEFAULT` and `SEGMENTS_MAX` (one path corrects about one bead's error)."""


class DeadlineEffort:
    """Effort per decision and the one-call batch of "mpc" (see the module docstring)."""

    params: ControllerParams
    work: Any  # the decision's `WorkBudget`
    schedule: list[tuple[float, int]]
    t_max: Any  # [K] the planned temperature limit, or None
    constraints: Any
    objective: Any
    segments_max: int
    refine_top: int
    refine_iterations: int
    _segments_untimed: int
    _check_window: float | None
    _predict_cost: float | None
    _evaluated: int
    _fused: Any  # `SampledController._fused(n)`: σ from the fused kernel?
    _score: Any  # `SampledController._score(p, goal, paths, counts)`: σ (C,)
    _track: Any  # `ModelPredictive._track(sigma, j)`: the best σ seen, for stall reasons
    joint_ready: Any  # `JointRefinement.joint_ready(n)`: the check refines jointly?

    def _set_effort(self, n_particles: int) -> None:
        """Segments and refinement for this decision: the fixed ones without a deadline,
        more segments with a lighter refinement each under one (see the class)."""
        if not self.work.limited:
            self.segments_max = self._segments_untimed
            self.refine_top, self.refine_iterations = REFINE_TOP, REFINE_ITERATIONS
            return
        self.segments_max = self._segments_untimed
        if self.params.segments is None and self.t_max is None:
            per_bead = DEADLINE_SEGMENTS_PER_BEAD * n_particles
            self.segments_max = min(SEGMENTS_MAX, max(SEGMENTS_DEFAULT, per_bead))
            joint = self.joint_ready(n_particles)  # the check's cost hardly grows with K
            if self._check_window is not None and self._predict_cost and not joint:
                # No more segments than the check can re-predict in its reserve.
                fit = int(self._check_window / (SAFETY * self._predict_cost))
                self.segments_max = max(1, min(self.segments_max, fit))
        self.refine_top, self.refine_iterations = DEADLINE_REFINE_TOP, DEADLINE_REFINE_ITERATIONS

    def _fused_batch(self, n_particles: int) -> bool:
        """Whether the batch is scored by the fused kernel at every rung in one call: a
        step map ("map" mode) and σ from the final positions alone (no placed patterns or
        contact pairs to re-align, no temperature limit, no constraints on the frames)."""
        groups = self.constraints.groups
        plain = not groups and self.t_max is None and not self.constraints.on_frames
        return plain and self._fused(n_particles)

    def _batch_fused(self, p, goal, paths, rungs: list[int]):
        """`_batch` in one fused-kernel call: σ of each of the C paths at each rung
        (`score_candidates`, no (C, N, 2) array), then each rung's best into the pool."""
        counts = np.array([self.schedule[j][1] for j in rungs], dtype=np.int64)
        C = len(paths)
        # The whole ladder's maps as the kernel's set, whatever the scan time left rules
        # out: one set on the device for every segment, uploaded by the first decision.
        ladder = [n for _, n in self.schedule]
        flat = self._score(p, goal, np.tile(paths, (len(rungs), 1)), np.repeat(counts, C), ladder)
        sigma = np.where(np.isnan(flat), np.inf, flat).reshape(len(rungs), C)
        self._evaluated += sigma.size
        keep = min(2 * REFINE_TOP, C)
        pool: list[tuple[float, int, int]] = []
        for r, j in enumerate(rungs):
            top = np.argpartition(sigma[r], keep - 1)[:keep]
            self._track(sigma[r, top], j)
            pool.extend((float(sigma[r, i]), int(i), j) for i in top if np.isfinite(sigma[r, i]))
        pool.sort()
        return [(s, paths[i].copy(), j) for s, i, j in pool[: 4 * REFINE_TOP]]
