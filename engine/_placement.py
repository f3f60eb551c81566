"""Formations placed freely: the pattern's assignment and rigid placement found together.

A pattern Q (M, 2) [µm] is placed as ``R(θ) (q − q̄) + c``: rotated by θ about its own
centroid q̄ and moved so that its centroid sits at c. `place` minimises

    Σ_i |p_i − R(θ)(q_π(i) − q̄) − c|²  +  w · N · |c − a|²

over the assignment π (particle i → pattern point π(i)), and over c ("translate") or c
and θ ("rigid"); w is `anchor_weight` and a the anchor (the preferred centre). For a
fixed π the two parts decouple (the centred pattern sums to zero): the best θ is the
2-D Kabsch angle of the centred sets, θ = atan2(Σ q′ × p′, Σ q′ · p′), and the best c is
(p̄ + w a) / (1 + w). For fixed (θ, c) the best π is the Hungarian assignment to the
placed points. `place` alternates the two from several starting angles (restarts, plus a
warm start) and keeps the lowest cost; every alternation lowers the cost, so each start
ends in a fixed point in a few rounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import Placement, finite_real, member

from ._assignment import assign

__all__ = ["PlacedTargets", "place", "placed_points", "replace_held"]

RESTARTS = 16
"""Starting angles of the "rigid" search, evenly spaced over [0, 2π). Eight missed the
global optimum of a 3 × 3 grid for 2 of 40 random starts (cost up to 1.11×, against a
7200-angle scan, tests/test_engine_placement.py); sixteen met it for all 160 starts tried
(squares of 20 to 133 µm)."""

ROUNDS_MAX = 20
"""Most assignment ↔ placement alternations per start."""

HOLD_TOLERANCE = 0.10
"""A run keeps its placement (`replace_held`) until a new fit costs less than the held one
by more than this fraction of the new cost (hysteresis). The beads then steer to a
placement that stands still instead of chasing one re-fitted to every observation: over 20
random starts of 3 × 3 beads in a 30 µm square the median travel against fixed placement
went 0.905× (re-placed every step) → 0.893×, less than fixed in 16 seeds instead of 14, at
the same median steps, 4 (0.25: 0.904×, 4.5 steps; docs/objectives.md, "Measured")."""


@dataclass(frozen=True, eq=False)
class PlacedTargets:
    """The placement found for one observation.

    Attributes:
        targets: the target of each particle [µm], shape (N, 2), row i for particle i.
        assignment: particle i goes to pattern point ``assignment[i]``, shape (N,).
        points: the whole placed pattern [µm], shape (M, 2), in the pattern's order.
        centre: c, where the pattern's centroid sits [µm], shape (2,).
        rotation: θ [rad] about the pattern's centroid, in (−π, π].
        cost: the minimised cost [µm²] (squared distances plus the anchor term).
    """

    targets: np.ndarray
    assignment: np.ndarray
    points: np.ndarray
    centre: np.ndarray
    rotation: float
    cost: float


def placed_points(pattern: np.ndarray, centre, rotation: float) -> np.ndarray:
    """The pattern (M, 2) [µm] rotated by `rotation` [rad] about its centroid, moved so
    that the centroid sits at `centre` (2,) [µm]; shape (M, 2)."""
    q = np.asarray(pattern, dtype=np.float64)
    c, s = math.cos(rotation), math.sin(rotation)
    rot = np.array([[c, -s], [s, c]])
    return (q - q.mean(axis=0)) @ rot.T + np.asarray(centre, dtype=np.float64)


def _kabsch_angle(p_centred: np.ndarray, q_centred: np.ndarray) -> float:
    """The proper rotation angle [rad] taking q′ (N, 2) closest to p′ (N, 2)."""
    cross = np.sum(q_centred[:, 0] * p_centred[:, 1] - q_centred[:, 1] * p_centred[:, 0])
    dot = np.sum(q_centred[:, 0] * p_centred[:, 0] + q_centred[:, 1] * p_centred[:, 1])
    return math.atan2(float(cross), float(dot))


def _cost(p, targets, centre, anchor, weight) -> float:
    d = p - targets
    extra = 0.0
    if weight > 0.0 and anchor is not None:
        e = np.asarray(centre) - anchor
        extra = weight * len(p) * float(e @ e)
    return float(np.sum(d * d)) + extra


def place(
    positions,
    pattern,
    *,
    placement: str = "fixed",
    fixed_assignment: bool = False,
    anchor=None,
    anchor_weight: float = 0.0,
    start_rotation: float | None = None,
    restarts: int = RESTARTS,
) -> PlacedTargets:
    """The assignment and placement of `pattern` that best fit `positions`.

    Args:
        positions: particle positions [µm], shape (N, 2).
        pattern: the layout's points [µm], shape (N, 2) (as many as particles).
        placement: a `Placement` value.
        fixed_assignment: particle i always goes to pattern point i (labelled beads);
            only the placement is optimised.
        anchor: the preferred centre a [µm], shape (2,); None: the pattern's own centroid.
        anchor_weight: w ≥ 0 (dimensionless), how strongly the centre is pulled to a:
            the best centre is (p̄ + w a) / (1 + w) under any assignment.
        start_rotation: an extra starting angle [rad] (the previous step's placement),
            so the placement does not jump between equally good fits.
        restarts: starting angles of the "rigid" search.

    Returns:
        The `PlacedTargets`.
    """
    mode = member("placement", placement, Placement)
    p = np.asarray(positions, dtype=np.float64)
    q = np.asarray(pattern, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(
            f"positions and pattern must both have shape (N, 2), got {p.shape} and {q.shape}"
        )
    anchor_weight = finite_real("anchor_weight", anchor_weight, lo=0)
    q_bar = q.mean(axis=0)
    a = q_bar if anchor is None else np.asarray(anchor, dtype=np.float64)
    if mode is Placement.FIXED:
        centre = q_bar
    else:
        centre = (p.mean(axis=0) + anchor_weight * a) / (1.0 + anchor_weight)
    if mode is not Placement.RIGID:
        pts = placed_points(q, centre, 0.0)
        pi = np.arange(len(p)) if fixed_assignment else assign(p, pts)
        t = pts[pi]
        return PlacedTargets(
            t, pi, pts, np.array(centre), 0.0, _cost(p, t, centre, a, anchor_weight)
        )
    starts = [2.0 * math.pi * k / max(1, restarts) for k in range(max(1, restarts))]
    if start_rotation is not None:
        starts.insert(0, float(start_rotation))
    best: PlacedTargets | None = None
    p_c = p - p.mean(axis=0)
    q_c = q - q_bar
    for theta in starts:
        result = _alternate(p, q, p_c, q_c, centre, theta, fixed_assignment, a, anchor_weight)
        if best is None or result.cost < best.cost - 1e-12:
            best = result
    assert best is not None
    return best


def _alternate(p, q, p_c, q_c, centre, theta, fixed, anchor, weight) -> PlacedTargets:
    """Hungarian ↔ Kabsch from one starting angle, until the assignment repeats. The
    search's assignments are scipy's (exact, like munkres, and faster)."""
    pi = np.arange(len(p)) if fixed else assign(p, placed_points(q, centre, theta), solver="scipy")
    if fixed:
        theta = _kabsch_angle(p_c, q_c[pi])
    else:
        for _ in range(ROUNDS_MAX):
            theta = _kabsch_angle(p_c, q_c[pi])
            nxt = assign(p, placed_points(q, centre, theta), solver="scipy")
            if np.array_equal(nxt, pi):
                break
            pi = nxt
        theta = _kabsch_angle(p_c, q_c[pi])
    theta = math.atan2(math.sin(theta), math.cos(theta))
    pts = placed_points(q, centre, theta)
    t = pts[pi]
    return PlacedTargets(t, pi, pts, np.array(centre), theta, _cost(p, t, centre, anchor, weight))


def replace_held(
    positions,
    pattern,
    held: PlacedTargets,
    fresh: PlacedTargets,
    *,
    fixed_assignment: bool = False,
    anchor=None,
    anchor_weight: float = 0.0,
    tolerance: float = HOLD_TOLERANCE,
) -> PlacedTargets:
    """`fresh` (this observation's fit) or `held` (the placement steered to so far),
    re-assigned to `positions` (N, 2) [µm]: the held one while its cost is at most
    (1 + `tolerance`) × the fresh one's (the anchor term included, with the anchor and
    weight of `place`)."""
    p = np.asarray(positions, dtype=np.float64)
    q = np.asarray(pattern, dtype=np.float64)
    a = q.mean(axis=0) if anchor is None else np.asarray(anchor, dtype=np.float64)
    pts = placed_points(q, held.centre, held.rotation)
    pi = np.arange(len(p)) if fixed_assignment else assign(p, pts, solver="scipy")
    cost = _cost(p, pts[pi], held.centre, a, anchor_weight)
    if cost > (1.0 + tolerance) * fresh.cost + 1e-12:
        return fresh
    return PlacedTargets(pts[pi], pi, pts, np.array(held.centre), held.rotation, cost)
