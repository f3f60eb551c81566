"""Particle–target assignment: the Hungarian (Kuhn–Munkres) solution of paper Methods.

The assignment minimises the summed squared particle–target distances. The paper used the
`munkres` package (Brian Clapper); it is pure Python and O(N⁴) in practice (1.4 s for 100
particles), so above `MUNKRES_MAX_COUNT` particles `scipy.optimize.linear_sum_assignment`
(an exact solver too, 0.4 ms for 100) takes over. Both give the same optimal cost.
"""

from __future__ import annotations

import enum

import numpy as np
from tvflow.core import member, points

MUNKRES_MAX_COUNT = 12
"""Largest particle count that `AssignmentSolver.AUTO` hands to munkres (paper-faithful)."""


class TargetAssignment(str, enum.Enum):
    """How particles are matched to targets (scenario ``[targets] assign``)."""

    HUNGARIAN = "hungarian"
    """The optimal assignment, recomputed at every observation (paper Methods)."""
    FIXED = "fixed"
    """Particle i goes to target i (labelled particles: different kinds, swaps)."""


class AssignmentSolver(str, enum.Enum):
    """Which exact solver computes the assignment."""

    AUTO = "auto"
    """munkres up to `MUNKRES_MAX_COUNT` particles, scipy above."""
    MUNKRES = "munkres"
    """munkres 1.1.x, as in the paper."""
    SCIPY = "scipy"
    """scipy.optimize.linear_sum_assignment."""


def squared_distance_matrix(positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """|p_i − t_j|² [µm²], shape (N, M), from positions (N, 2) and targets (M, 2) [µm]."""
    d = np.asarray(positions, dtype=np.float64)[:, None, :] - np.asarray(targets, np.float64)
    return np.sum(d * d, axis=-1)


def assign(positions, targets, *, solver: str = "auto") -> np.ndarray:
    """The optimal assignment of particles to targets.

    Args:
        positions: particle positions [µm], shape (N, 2).
        targets: target positions [µm], shape (N, 2) (as many as particles).
        solver: an `AssignmentSolver` value.

    Returns:
        Integer index array `assignment` of shape (N,): particle i goes to
        ``targets[assignment[i]]``. It is a permutation minimising
        Σ_i |p_i − t_assignment[i]|².
    """
    which = member("solver", solver, AssignmentSolver)
    p = points("positions", positions, max_abs=None)
    t = points(
        "targets", targets, shape=(len(p), 2), max_abs=None, what="as many targets as particles"
    )
    n = len(p)
    if n == 0:
        return np.zeros(0, dtype=np.intp)
    cost = squared_distance_matrix(p, t)
    if which is AssignmentSolver.MUNKRES or (
        which is AssignmentSolver.AUTO and n <= MUNKRES_MAX_COUNT
    ):
        from munkres import Munkres

        pairs = Munkres().compute(cost.tolist())
        out = np.empty(n, dtype=np.intp)
        for row, col in pairs:
            out[row] = col
        return out
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(cost)
    out = np.empty(n, dtype=np.intp)
    out[rows] = cols
    return out


def assignment_cost(positions, targets, assignment) -> float:
    """Σ_i |p_i − t_assignment[i]|² [µm²] of one assignment."""
    d = np.asarray(positions, np.float64) - np.asarray(targets, np.float64)[assignment]
    return float(np.sum(d * d))
