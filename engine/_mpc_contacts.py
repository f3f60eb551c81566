"""The controller knows about contacts (`[model] contacts = true`): "mpc"'s best candidates
are re-predicted with the plants' hard-sphere rule before one is accepted.

The batch and the refinement score point particles (one trajectory call for thousands of
candidates). Then, per segment, the best plans (refined ones and the batch's pool, by that
σ, at most `CONTACT_TOP`) are predicted again with `tvflow.kernels.advance_with_contacts`,
the projection the simulated plants apply (contacts resolved within every chunk of the
scans, here chunks of `CONTACT_APPROACH`; beads the controller knows to be stuck are
pinned and fixed), and σ is recomputed on those positions; the segment is the best of them
under contacts, and its predicted positions are the contact-resolved ones. The re-check
stops early at a plan that contacts leave as it was (the common case: no bead near
another). The Lennard-Jones term stays a term of σ, on the contact-resolved positions.

The frames where the temperature limit (and, with repulsion, pair clearance) is checked
are contact-resolved too (`resolved_frames`, in the plants' chunks), and a plan taken past
the re-check (by the limit, pair clearance or the hard constraints) gets contact-resolved
final positions (`contact_plan`): a program's next segment starts where contacts leave the
beads, not where point particles would be. Without it, a contact in one segment shifted a
bead that a later segment's path then heated to 1.024 K under a 1 K limit (issue 19).

A **jam**: every re-checked plan that lowers σ as point particles keeps less than
`BLOCKED_SHARE` of that gain once contacts act (beads pushed into each other, or into a
stuck bead, cannot pass). The segment then has no plan, the step stalls with a reason that
starts with "jammed" (`explain_stall(jammed=True)`), and the lookahead is not tried (it
plans with point particles).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._mpc_search import TEMPERATURE_FRAMES, SegmentPlan
from ._objective import min_pair_distance

CONTACT_TOP = 4
"""Plans of a segment re-predicted with contacts at most (best by the point-particle σ
first)."""

BLOCKED_SHARE = 0.1
"""A plan is blocked when contacts leave it less than this share of its point-particle
gain σ_now − σ."""

SAME_SHARE = 0.01
"""The re-check stops at the first plan that is not blocked and whose σ moved by less
than this share of its gain under contacts (contacts did not matter to it)."""

CONTACT_FRAMES = 64
"""Frames of a re-predicted segment (unused but for their launches: where no pair can
touch within several frames, one launch covers them)."""

PLANT_APPROACH = 0.15
"""[µm] the chunks of the contact-resolved frames where the temperature limit is checked:
the plants' (`ContactRule`'s default), so that a bead pushed towards a path is where the
plant will put it."""

CONTACT_APPROACH = 0.5
"""[µm] the controller's chunks: no bead closes on its neighbour by more than this within
one (the plants use 0.15 µm; the projection is the same)."""


class ContactChecks:
    """The contact re-check of "mpc"'s plans, as a mixin (it reads the controller's
    model, schedule and `_sigma`)."""

    model: Any
    schedule: list[tuple[float, int]]
    contact_radius: float | None = None
    stuck: tuple[int, ...]
    _jammed: bool = False
    _rules: dict
    _sigma: Any  # SegmentRefinement's: σ of final positions against the goal

    def set_contacts(self, radius: float | None) -> None:
        """Predict the best plans with hard spheres of `radius` [µm]; None: points."""
        from tvflow.core import finite_real

        self.contact_radius = (
            None if radius is None else finite_real("contacts radius", radius, lo=0, lo_open=True)
        )
        self._rules = {}

    @property
    def jammed(self) -> bool:
        """Whether contacts blocked every improving plan of a segment in the last decision."""
        return self._jammed

    def contact_rule(self, n: int, approach: float = CONTACT_APPROACH):
        """The `ContactRule` of n beads of `contact_radius`, the stuck ones (`stuck`)
        fixed, in chunks of `approach` [µm] (None without contacts)."""
        if self.contact_radius is None or n < 2:
            return None
        from tvflow.kernels import ContactRule

        fixed = tuple(i for i in self.stuck if i < n)
        if (n, fixed, approach) not in self._rules:
            self._rules[(n, fixed, approach)] = ContactRule(
                np.full(n, self.contact_radius), approach=approach, fixed=fixed
            )
        return self._rules[(n, fixed, approach)]

    def resolved_frames(self, p, path, n: int, frames: list[np.ndarray]) -> list[np.ndarray]:
        """The point-particle `frames` (start, about `TEMPERATURE_FRAMES` during, end;
        each (N, 2) [µm]) of n scans of `path` from p, contacts resolved as the plants
        resolve them (their chunks, `PLANT_APPROACH`): frames every n / `TEMPERATURE_FRAMES`
        scans and the end. Where no pair can touch (`may_touch`), contacts do not act and
        `frames` are the prediction as they are."""
        rule = self.contact_rule(len(p), PLANT_APPROACH)
        if rule is None or not may_touch(np.stack(frames), 2.0 * float(rule.radii.max())):
            return frames
        from tvflow.kernels import advance_with_contacts

        every = max(1, n // TEMPERATURE_FRAMES)
        path = np.asarray(path, dtype=np.float64)
        end, hist = advance_with_contacts(self.model, p, path, n, rule, record_every=every)
        out = [hist[:, j] for j in range(hist.shape[1])]
        return [*out, end] if n % every else out

    def contact_plan(self, p, goal, plan: SegmentPlan) -> SegmentPlan:
        """`plan` with its final positions and σ re-predicted with contacts (as it is
        without contacts)."""
        if self.contact_rule(len(p)) is None:
            return plan
        final = self.contact_final(p, plan.path, self.schedule[plan.rung][1])
        return SegmentPlan(plan.path, plan.rung, self._sigma(final, goal), final)

    def contact_final(self, p, path, n: int) -> np.ndarray:
        """Positions (N, 2) [µm] after n scans of `path` (3,) from p (N, 2), contacts
        resolved as the plants do (points without contacts)."""
        rule = self.contact_rule(len(p))
        if rule is None:
            return self.model.trajectories(p, np.asarray(path)[None], scan_count=n)[0]
        from tvflow.kernels import advance_with_contacts

        # With frames asked for, spans where no pair can touch take one launch each.
        every = max(1, n // CONTACT_FRAMES)
        path = np.asarray(path, dtype=np.float64)
        return advance_with_contacts(self.model, p, path, n, rule, record_every=every)[0]

    def contact_checked(self, p, goal, plans: list[SegmentPlan]) -> SegmentPlan | None:
        """The best of `plans` re-predicted with contacts (σ and final positions the
        contact-resolved ones), or None when contacts block every one of the first
        `CONTACT_TOP` (by their σ) that lowers σ at p (`jammed` is then set); `plans[0]`
        as it is without contacts.

        A plan is blocked when contacts leave it less than `BLOCKED_SHARE` of its gain;
        the re-check stops at a plan that contacts did not change (`SAME_SHARE`).
        """
        if self.contact_rule(len(p)) is None or not plans:
            return plans[0] if plans else None
        sigma_now = self._sigma(p, goal)
        checked: list[SegmentPlan] = []
        improving = blocked = 0
        for pl in _distinct(plans)[:CONTACT_TOP]:
            gain = sigma_now - pl.sigma
            final = self.contact_final(p, pl.path, self.schedule[pl.rung][1])
            got = SegmentPlan(pl.path, pl.rung, self._sigma(final, goal), final)
            checked.append(got)
            if gain <= 0:
                continue
            improving += 1
            if sigma_now - got.sigma < BLOCKED_SHARE * gain:
                blocked += 1
            elif abs(got.sigma - pl.sigma) < SAME_SHARE * gain:
                break
        if improving and blocked == improving:
            self._jammed = True
            return None
        return min(checked, key=lambda pl: pl.sigma)


def may_touch(frames: np.ndarray, contact: float) -> bool:
    """Whether two beads may come within `contact` [µm] (the sum of their radii) on the
    point-particle trajectory sampled at `frames` (K, N, 2) [µm]: between two frames a
    pair closes by at most the two beads' moves, each at most the largest move of any
    bead between those frames."""
    if frames.shape[1] < 2:
        return False
    closest = min_pair_distance(frames)  # (K,)
    if len(frames) < 2:
        return bool(closest[0] < contact)
    move = np.linalg.norm(np.diff(frames, axis=0), axis=2).max(axis=1)  # (K - 1,)
    reach = np.minimum(closest[:-1], closest[1:]) - 2.0 * move
    return bool(min(closest.min(), reach.min()) < contact)


def _distinct(plans: list[SegmentPlan]) -> list[SegmentPlan]:
    """`plans` by σ, each (path, rung) once."""
    seen: set[tuple] = set()
    out = []
    for pl in sorted(plans, key=lambda pl: pl.sigma):
        key = (*np.round(pl.path, 9), pl.rung)
        if key not in seen:
            seen.add(key)
            out.append(pl)
    return out
