"""The checks of "mpc"'s candidates and segments: the window and path distance, the
temperature limit, pair clearance and the hard constraints of a goal (`Constraints`),
as a mixin of `ModelPredictive` (it reads the controller's model, schedule, `t_max` and
`constraints`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ._constraints import Constraints
from ._decision import ControllerParams
from ._geometry import nearest_distance
from ._mpc_search import SegmentPlan, cool_mask, segment_frames
from ._objective import ObjectiveParams, min_pair_distance
from ._temperature import peak_rise

CONSTRAINT_FRAMES = 32
"""Frames per segment (besides the start) where the hard constraints are checked."""

PAIR_CLEARANCE = 3.5
"""[µm] With repulsion on, no pair may come closer than this during a segment (a bead
diameter is 3 µm), checked at the segment's frames."""


class SegmentChecks:
    """What a candidate path and a planned segment must keep (see the module docstring)."""

    model: Any
    params: ControllerParams
    objective: ObjectiveParams
    schedule: list[tuple[float, int]]
    t_max: Any  # float | None: every check that reads it runs only when it is set
    _t_safe: float
    constraints: Constraints

    def set_constraints(self, constraints: Constraints) -> None:
        """The hard constraints (apart pairs, protected zones) of the next decisions."""
        if not isinstance(constraints, Constraints):
            raise ValueError(f"constraints must be Constraints, got {type(constraints).__name__}")
        self.constraints = constraints

    def pool_plans(self, p, pool) -> list[SegmentPlan]:
        """A batch's pool [(σ, path, rung)] as `SegmentPlan`s, final positions predicted."""
        schedule = self.schedule
        return [
            SegmentPlan(
                path, j, sigma, self.model.trajectories(p, path[None], scan_count=schedule[j][1])[0]
            )
            for sigma, path, j in pool
        ]

    def feasible(self, p, plans) -> np.ndarray:
        """Mask (len(plans),): each plan's trajectory from p (N, 2), sampled every
        n / `CONSTRAINT_FRAMES` scans, keeps the frame constraints (`Constraints`)."""
        ok = np.ones(len(plans), dtype=bool)
        if not self.constraints.on_frames or not len(plans):
            return ok
        for j in {pl.rung for pl in plans}:
            idx = [k for k, pl in enumerate(plans) if pl.rung == j]
            n = self.schedule[j][1]
            paths = np.array([plans[k].path for k in idx])
            _, hist = self.model.trajectories(
                p, paths, scan_count=n, record_every=max(1, n // CONSTRAINT_FRAMES)
            )
            frames = np.concatenate(
                [np.swapaxes(hist, 1, 2), np.stack([plans[k].final for k in idx])[:, None]], axis=1
            )
            ok[idx] = self.constraints.frames_allowed(frames, p)
        return ok

    def _allowed(self, p, paths) -> np.ndarray:
        """Mask (C,): min_path_distance and the temperature limit at the start positions."""
        ok = np.ones(len(paths), dtype=bool)
        if not len(paths) or not len(p):
            return ok
        l = self.model.params.half_length
        if self.params.min_path_distance > 0.0:
            ok &= nearest_distance(paths, p, l) >= self.params.min_path_distance
        if self.t_max is not None:
            ok &= self._cool(p, paths)
        if self.constraints.zones:
            ok &= self.constraints.paths_allowed(paths, self.model.params)
        return ok

    def _cool(self, positions, paths) -> np.ndarray:
        """Mask (C,): no particle above the limit at these positions ((N, 2) or (C, N, 2))."""
        return cool_mask(self.model.params, self.t_max, self._t_safe, positions, paths)

    # ------------------------------------------------------------------ temperature
    def segment_frames(self, p, path, n: int) -> list[np.ndarray]:
        """Positions (N, 2) at the start, during and at the end of n scans of `path`
        (contacts resolved where the controller models them, `resolved_frames`)."""
        return self.resolved_frames(
            p, path, n, segment_frames(self.model, self.schedule, p, path, n)
        )

    def resolved_frames(self, p, path, n: int, frames: list[np.ndarray]) -> list[np.ndarray]:
        """The point-particle `frames` of n scans of `path` from p as the controller
        predicts them: as they are here (`ContactChecks` resolves contacts)."""
        return frames

    def _clear(self, p, plan: SegmentPlan) -> bool:
        """No pair closer than `PAIR_CLEARANCE` at the segment's frames (or than at the
        start, where the beads already are closer)."""
        frames = np.stack(self.segment_frames(p, plan.path, self.schedule[plan.rung][1]))
        closest = float(np.min(min_pair_distance(frames)))
        start = float(min_pair_distance(p))
        return closest >= min(PAIR_CLEARANCE, start)

    def _segment_peak(self, p, path, n: int) -> float:
        frames = np.stack(self.segment_frames(p, path, n))
        return float(np.max(peak_rise(frames.reshape(-1, 2), path[None], self.model.params)))

    def segment_cool(self, p, plan: SegmentPlan) -> bool:
        """Whether the temperature limit holds at the segment's frames."""
        return self._segment_peak(p, plan.path, self.schedule[plan.rung][1]) <= self.t_max

    def _program_peak(self, p, plans: list[SegmentPlan]) -> float:
        q, peak = p, 0.0
        for pl in plans:
            peak = max(peak, self._segment_peak(q, pl.path, self.schedule[pl.rung][1]))
            q = pl.final
        return peak
