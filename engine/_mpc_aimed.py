"""A whole program from the errors at once: one on-path push per bead, worst first, then
refined jointly; a rival to "mpc"'s greedy segments under a deadline.

The greedy planner adds the segment that lowers σ most, one at a time, and a long dose
that moves one bead all the way wins over two shorter ones that move two beads most of
the way. With many beads and a short period (25 beads at 0.1 s) the period's scans are
what is short, and the greedy program lowers σ by about 29 % a period where this one,
from the same positions, lowers it by about 36 % (captured decisions of that run).

The program: beads by their error |e| = |p − goal|, largest first; for each, a path
centred on the bead and scanned along its error (on the path a bead moves against the
scan), at the dose of the ladder nearest to the scans that move a bead at a path's
centre by |e|, while the period's scans last and up to `SEGMENTS_MAX` segments; then
`joint_refine` adjusts every centre and angle together. It costs a few kernel launches
(5–15 ms for 25 beads), against the greedy's batches of thousands of candidates.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from tvflow.core import ScanSegment

from ._deadline import SAFETY
from ._decision import SEGMENTS_MAX
from ._geometry import inside_window
from ._mpc_search import SegmentPlan

__all__ = ["AIMED_ITERATIONS", "AIMED_MIN_WINDOW", "AIMED_SHARE", "AimedProgram"]

AIMED_ITERATIONS = 8
"""Joint Gauss–Newton iterations of the aimed program (while they fit its share)."""

AIMED_SHARE = 0.3
"""Share of the decision's time left that the aimed program may take; the greedy
segments get the rest."""

AIMED_MIN_WINDOW = 0.03
"""[s] Least time left for the aimed program to be tried: in shorter windows (a 20 ms
period, 18 ms of scan) the greedy segments alone keep the period (with the rival, 9 beads
at 0.02 s overran 62–138 of 200 steps, without it 11–26)."""


class AimedProgram:
    """`aimed_program`, a mixin of `ModelPredictive` (it reads the controller's model,
    schedule, period's scans, window, work budget, and its joint refinement)."""

    model: Any
    params: Any
    schedule: list[tuple[float, int]]
    period_scans: int
    work: Any
    _allowed: Any  # `SegmentChecks._allowed(p, paths)`: (M,) bool
    joint_program: Any  # `JointRefinement.joint_program(p, goal, segments, rungs, ...)`
    _centre_push: tuple[tuple, float, float] | None = None
    _aimed_cost: float | None = None  # [s] an aimed program, running mean

    def aimed_rival(self, p, goal) -> list[SegmentPlan] | None:
        """`aimed_program` where it fits: at least `AIMED_MIN_WINDOW` left, and its cost,
        measured at the decisions before, no more than `AIMED_SHARE` of it; else None."""
        if self.work.remaining() < AIMED_MIN_WINDOW:
            return None
        cost = self._aimed_cost
        if cost is not None and SAFETY * cost > AIMED_SHARE * self.work.remaining():
            self._aimed_cost = 0.8 * cost  # tried again later (a first call compiles)
            return None
        start = time.perf_counter()
        try:
            return self.aimed_program(p, goal)
        finally:
            took = time.perf_counter() - start
            self._aimed_cost = took if cost is None else 0.8 * cost + 0.2 * took

    def aimed_program(self, p, goal) -> list[SegmentPlan] | None:
        """The aimed program from p (N, 2) to `goal` (N, 2), refined jointly (see the
        module docstring); None where no bead has an error or no path is allowed."""
        start = time.perf_counter()
        e = np.asarray(p) - np.asarray(goal)
        mag = np.hypot(e[:, 0], e[:, 1])
        push, base = self._push()
        ladder = [(j, n) for j, (_, n) in enumerate(self.schedule)]
        segments: list[ScanSegment] = []
        rungs: list[int] = []
        left = self.period_scans
        for i in np.argsort(-mag):
            fit = [(j, n) for j, n in ladder if n <= left]
            if not fit or len(segments) >= SEGMENTS_MAX or mag[i] == 0.0:
                break
            if not inside_window(p[i], self.params.window):
                continue
            need = mag[i] / push
            j, n = min(fit, key=lambda jn: abs(jn[1] - need))
            angle = (math.atan2(-e[i, 1], -e[i, 0]) - base) % (2.0 * math.pi)
            path = np.array([p[i, 0], p[i, 1], angle])
            if not self._allowed(p, path[None])[0]:
                continue
            segments.append(ScanSegment(path, self.schedule[j][0], n))
            rungs.append(j)
            left -= n
        if not segments:
            return None
        until = None
        if self.work.deadline is not None:
            until = start + AIMED_SHARE * (self.work.deadline - start)
        return self.joint_program(
            p, goal, segments, rungs, until=until, iterations=AIMED_ITERATIONS, keep_raw=True
        )

    def _push(self) -> tuple[float, float]:
        """(|ΔX| [µm] of one scan at a path's centre, the angle [rad] it points at for a
        path at angle 0), measured once per model and velocity factor."""
        key = (id(self.model), float(self.model.params.velocity_factor))
        held = self._centre_push
        if held is None or held[0] != key:
            d = self.model.trajectories(np.zeros((1, 2)), np.zeros((1, 3)), scan_count=1)[0, 0]
            held = self._centre_push = (key, float(np.hypot(*d)), math.atan2(d[1], d[0]))
        return held[1], held[2]
