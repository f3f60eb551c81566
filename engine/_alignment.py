"""Targets that move with the outcome: a group of beads (a contact pair) re-placed onto
each candidate's predicted positions before it is scored.

A contact pair cares about where the beads are relative to each other, not where the
pair sits. (A freely placed pattern is not aligned this way: the goal tracker holds its
placement for the step, so that a candidate drifting the whole group pays for it;
docs/objectives.md.) Scoring a candidate against
targets fixed where the group is now would charge it for moving the whole group; instead
`align_goal` places the group's targets onto each predicted outcome (the mean shift, and
for a rigid group the 2-D Kabsch rotation; an anchor pulls the centre as in `place`), so
σ measures the shape alone. `project_jacobian` is the matching Gauss–Newton Jacobian of
those residuals (the group's mean row removed: exact for the shift, the rotation left out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AlignedGroup", "align_goal", "project_jacobian"]


@dataclass(frozen=True, eq=False)
class AlignedGroup:
    """Beads whose targets are re-placed onto each candidate's outcome.

    Attributes:
        beads: the beads' indices, shape (K,), K ≥ 2.
        rigid: rotate as well as shift (a rigid pattern, a contact pair).
        anchor: the preferred centre [µm], (2,), or None.
        anchor_weight: w ≥ 0: the centre is (mean + w · anchor) / (1 + w).
    """

    beads: np.ndarray
    rigid: bool = True
    anchor: np.ndarray | None = None
    anchor_weight: float = 0.0

    def __post_init__(self) -> None:
        b = np.array(self.beads, dtype=np.int64).reshape(-1)
        b.setflags(write=False)
        object.__setattr__(self, "beads", b)


def align_goal(final, goal, groups) -> np.ndarray:
    """The targets of each outcome, every group re-placed onto it [µm].

    Args:
        final: predicted positions [µm], shape (..., N, 2).
        goal: the targets now [µm], shape (N, 2).
        groups: `AlignedGroup`s (disjoint).

    Returns:
        Targets [µm], shape (..., N, 2) (broadcast `goal` where no group applies).
    """
    f = np.asarray(final, dtype=np.float64)
    g = np.asarray(goal, dtype=np.float64)
    if not groups:
        return g
    out = np.array(np.broadcast_to(g, f.shape))
    for grp in groups:
        b = grp.beads
        fb = f[..., b, :]
        gb = g[b]
        g_c = gb - gb.mean(axis=0)
        centre = fb.mean(axis=-2)
        if grp.anchor is not None and grp.anchor_weight > 0:
            centre = (centre + grp.anchor_weight * grp.anchor) / (1.0 + grp.anchor_weight)
        placed = np.broadcast_to(g_c, fb.shape)
        if grp.rigid and len(b) >= 2:
            f_c = fb - fb.mean(axis=-2, keepdims=True)
            cross = np.sum(g_c[..., 0] * f_c[..., 1] - g_c[..., 1] * f_c[..., 0], axis=-1)
            dot = np.sum(g_c[..., 0] * f_c[..., 0] + g_c[..., 1] * f_c[..., 1], axis=-1)
            th = np.arctan2(cross, dot)[..., None]
            c, s = np.cos(th), np.sin(th)
            placed = np.stack(
                [c * g_c[..., 0] - s * g_c[..., 1], s * g_c[..., 0] + c * g_c[..., 1]], axis=-1
            )
        out[..., b, :] = placed + centre[..., None, :]
    return out


def project_jacobian(jac, groups) -> np.ndarray:
    """∂(X − aligned goal)/∂x for Jacobians ∂X/∂x, shape (M, N, 2, P): each group's mean
    row removed, over 1 + w with an anchor (the shift of the group's targets follows the
    beads)."""
    if not groups:
        return jac
    out = np.array(jac)
    for grp in groups:
        b = grp.beads
        w = grp.anchor_weight if grp.anchor is not None else 0.0
        out[:, b] -= out[:, b].mean(axis=1, keepdims=True) / (1.0 + w)
    return out
