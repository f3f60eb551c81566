"""Goals beyond fixed targets: placement, contacts, paths, stages — turned into the per-bead
target each step that the controllers already steer to.

A `Goal` is an ordered list of `Stage`s (one for a scenario without ``[[stages]]``) and
the protected `Zone`s. `GoalTracker.observe(positions, time)` gives, for one observation,
the target of every bead now (for the record and the stop test) and at the end of the
step (for the controller: a transport path's target moves meanwhile):

- a bead on a `TransportPath` follows its target along the polyline;
- a bead in a contact pair goes to the pair's midpoint ± (r_i + r_j + gap)/2 along the
  pair's current axis (its mean over the pairs it is in);
- the other beads go to the stage's pattern, assigned and placed (`place`), or, with no
  pattern, stay where they were when the stage began. A free placement is held while it
  fits nearly as well as a fresh one (`replace_held`), so the beads steer to a pattern
  that stands still; the controller scores its candidates against it like fixed targets,
  so moving the whole group costs travel like any other move.

A stage is done once its RMS has been below its `stop_rms` (and its paths have ended) for
1 + `hold_steps` observations in a row; the last stage's end converges the run. The
apart pairs and the zones are constraints on the controller (`Constraints`), not targets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tvflow.core import Goal, Placement, Stage

from ._alignment import AlignedGroup
from ._constraints import Constraints
from ._placement import PlacedTargets, place, replace_held

__all__ = ["GoalState", "GoalTracker"]


@dataclass(frozen=True, eq=False)
class GoalState:
    """The goal at one observation.

    Attributes:
        targets: each bead's target now [µm], shape (N, 2).
        plan_targets: each bead's target at the end of the step [µm], (N, 2).
        assignment: each bead's pattern point (−1 for driven beads), shape (N,).
        placed: the placed pattern [µm], shape (M, 2) (M = 0 without a pattern).
        centre: the pattern's placed centre [µm] (2,), NaN without a pattern.
        rotation: its rotation [rad] (0 unless "rigid").
        stage: the stage index this observation was steered to.
        rms: RMS distance to `targets` [µm].
        tracking_error: per transport path, the bead's distance to its target now [µm].
        constraints: the controller's constraints for this stage.
    """

    targets: np.ndarray
    plan_targets: np.ndarray
    assignment: np.ndarray
    placed: np.ndarray
    centre: np.ndarray
    rotation: float
    stage: int
    rms: float
    tracking_error: tuple[float, ...] = ()
    constraints: Constraints = field(default_factory=Constraints)


class GoalTracker:
    """The stateful side of a `Goal`: the current stage, its start, the hold count."""

    def __init__(self, goal: Goal, *, particle_count: int) -> None:
        goal.check(particle_count)
        self.goal = goal
        self.n = particle_count
        self.radii = goal.bead_radii(particle_count)
        self.stage = 0
        self.held = 0
        self.done = False
        self._t0: float | None = None
        self._hold: np.ndarray | None = None
        self._rotation: float | None = None
        self._fit: PlacedTargets | None = None

    @property
    def current(self) -> Stage:
        return self.goal.stages[self.stage]

    def constraints(self) -> Constraints:
        """The controller's constraints for the current stage."""
        pairs = [s.pairs_for(self.n) for s in self.current.apart]
        dist = [np.full(len(p), s.distance) for p, s in zip(pairs, self.current.apart, strict=True)]
        return Constraints(
            pairs=np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64),
            min_distance=np.concatenate(dist) if dist else np.zeros(0),
            zones=self.goal.zones,
            radii=self.radii,
            groups=self._groups(),
        )

    def _groups(self) -> tuple[AlignedGroup, ...]:
        """The current stage's contact pairs (joined where they share a bead), as groups
        re-placed onto each candidate's outcome. A freely placed pattern is not one: its
        placement is chosen per observation (`_state`) and held for the step, so a
        candidate that drifts or turns the whole group is charged for it (re-placing it
        onto each outcome made group drift free, and the beads travelled 0.94× of fixed
        placement's median instead of 0.90×, 20 seeds, docs/objectives.md)."""
        parts: list[set[int]] = []
        for s in self.current.contact:
            for i, j in s.pairs.tolist():
                hit = [p for p in parts if i in p or j in p]
                merged = {i, j}.union(*hit)
                parts = [p for p in parts if p not in hit] + [merged]
        return tuple(AlignedGroup(np.array(sorted(p)), rigid=True) for p in parts)

    def observe(self, positions, time: float, *, period: float) -> GoalState:
        """The goal for an observation at `time` [s]; advances the stage once held.

        Args:
            positions: observed bead positions [µm], shape (N, 2).
            time: the plant's clock at the observation [s].
            period: the step's length [s]: paths are planned to where their target is then.
        """
        p = np.asarray(positions, dtype=np.float64)
        if self._t0 is None:
            self._begin(p, time)
        state = self._state(p, time, period)
        stage = self.current
        ended = all(path.finished(time - self._t0) for path in stage.paths)  # type: ignore[operator]
        if state.rms < stage.stop_rms and ended:
            self.held += 1
        else:
            self.held = 0
        if self.held > stage.hold_steps:
            if self.stage + 1 < len(self.goal.stages):
                self.stage += 1
                self._begin(p, time)
                state = self._state(p, time, period)
            else:
                self.done = True
        return state

    def _begin(self, p: np.ndarray, time: float) -> None:
        self._t0 = float(time)
        self._hold = p.copy()
        self.held = 0
        self._rotation = None
        self._fit = None

    def _state(self, p: np.ndarray, time: float, period: float) -> GoalState:
        stage = self.current
        t_rel = time - (self._t0 or 0.0)
        now = np.array(self._hold if self._hold is not None else p, dtype=np.float64)
        driven = stage.driven()
        free = np.array([i for i in range(self.n) if i not in driven], dtype=np.int64)
        assignment = np.full(self.n, -1, dtype=np.int64)
        placed = np.zeros((0, 2))
        centre = np.full(2, np.nan)
        rotation = 0.0
        if stage.pattern is not None and len(free):
            fit = place(
                p[free],
                stage.pattern,
                placement=stage.placement,
                fixed_assignment=self.goal.fixed_assignment,
                anchor=stage.anchor,
                anchor_weight=stage.anchor_weight,
                start_rotation=self._rotation,
            )
            if self._fit is not None and stage.placement != Placement.FIXED.value:
                fit = replace_held(
                    p[free],
                    stage.pattern,
                    self._fit,
                    fit,
                    fixed_assignment=self.goal.fixed_assignment,
                    anchor=stage.anchor,
                    anchor_weight=stage.anchor_weight,
                )
            self._fit = fit
            self._rotation = fit.rotation
            now[free] = fit.targets
            assignment[free] = fit.assignment
            placed, centre, rotation = fit.points, fit.centre, fit.rotation
        now = self._contacts(p, now, stage)
        plan = now.copy()
        errors = []
        for path in stage.paths:
            now[path.particle] = path.position_at(t_rel)
            plan[path.particle] = path.position_at(t_rel + period)
            errors.append(float(np.hypot(*(p[path.particle] - now[path.particle]))))
        d = p - now
        rms = float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) if self.n else 0.0
        return GoalState(
            targets=now,
            plan_targets=plan,
            assignment=assignment,
            placed=placed,
            centre=np.asarray(centre, dtype=np.float64),
            rotation=float(rotation),
            stage=self.stage,
            rms=rms,
            tracking_error=tuple(errors),
            constraints=self.constraints(),
        )

    def _contacts(self, p: np.ndarray, targets: np.ndarray, stage: Stage) -> np.ndarray:
        """Targets with each contact bead at its pairs' mean contact point."""
        if not stage.contact:
            return targets
        acc = np.zeros_like(targets)
        hits = np.zeros(len(targets))
        for s in stage.contact:
            for i, j in s.pairs:
                m = 0.5 * (p[i] + p[j])
                d = p[i] - p[j]
                r = float(np.hypot(*d))
                u = d / r if r > 1e-9 else np.array([1.0, 0.0])
                half = 0.5 * (self.radii[i] + self.radii[j] + s.distance)
                acc[i] += m + half * u
                acc[j] += m - half * u
                hits[i] += 1
                hits[j] += 1
        out = targets.copy()
        on = hits > 0
        out[on] = acc[on] / hits[on, None]
        return out
