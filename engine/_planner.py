"""Planning over a horizon: beam search over sequences of steps, scored on composed maps.

Used by "mpc" when no single step lowers σ (a local minimum). Each state is the predicted
positions after some steps; it is expanded with the best few (path, dose) pairs of a batch
evaluated from it (each one step-map look-up per particle, so a sequence of H steps is H
composed maps), and the `BEAM_WIDTH` best states by σ are kept at every depth. The first
step of the sequence whose final σ is lowest is applied, if that σ is below today's; the
rest is replanned at the next step (receding horizon).
"""

from __future__ import annotations

from typing import Any

from ._mpc_search import SegmentPlan

BEAM_WIDTH = 6
"""States kept per depth."""

PLAN_PATHS = 512
"""Candidate paths per expansion."""


def plan_horizon(controller, p, goal, sigma_now: float, *, horizon: int):
    """The first segment (`SegmentPlan`) of the best H-step sequence, or None.

    Args:
        controller: the `ModelPredictive` controller (its batch, schedule and model).
        p: positions [µm], shape (N, 2).
        goal: each particle's target [µm], shape (N, 2).
        sigma_now: σ at p.
        horizon: H ≥ 2, steps of lookahead (one full-period segment budget each).
    """
    rungs = list(range(len(controller.schedule)))
    # A state: (σ, positions, first plan).
    beam: list[tuple[float, Any, Any]] = [(sigma_now, p, None)]
    best = None
    for depth in range(horizon):
        children = []
        for _, q, first in beam:
            pool = controller.batch(q, goal, rungs, count=PLAN_PATHS)
            for sigma, path, j in pool[:BEAM_WIDTH]:
                final = controller.final(q, path, j)
                plan = SegmentPlan(path, j, sigma, final)
                children.append((sigma, final, first or plan))
        if not children:
            break
        children.sort(key=lambda c: c[0])
        beam = children[:BEAM_WIDTH]
        if beam[0][0] < sigma_now and (best is None or beam[0][0] < best[0]):
            best = beam[0]
        if depth == 0 and best is not None:
            break  # a one-step improvement exists after all: greedy takes it
    if best is None:
        return None
    first = best[2]
    if controller.t_max is not None and not controller.segment_cool(p, first):
        return None
    if not controller.feasible(p, [first])[0]:
        return None
    return first
