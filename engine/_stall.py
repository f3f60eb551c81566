"""Why a step stalled, in one line that also says what to change."""

from __future__ import annotations

import math

import numpy as np

from ._decision import DEFAULT_METHOD

JAMMED = "jammed"
"""The first word of the stall reason when contacts block every improving path."""
JAM_LINE = (
    f"{JAMMED}: contacts block every path that lowers σ (beads pushed into each other, or "
    "into a stuck bead, cannot pass); separate them first: raise objective.repulsion_weight, "
    "or move the targets apart"
)

WINDOW_REACH = 40.0
"""[µm] A particle farther than this (plus l) outside the centre window is out of reach."""


def explain_stall(
    *,
    positions: np.ndarray,
    window: tuple[float, float, float, float],
    half_length: float,
    evaluated: int,
    sigma_now: float,
    best_sigma: float = math.nan,
    required_improvement: float | None = None,
    smallest_dose_best: bool = False,
    smallest_duration: float | None = None,
    temperature_blocked: bool = False,
    jammed: bool = False,
) -> str:
    """One line: why no candidate was applied this step, and what to change.

    Args:
        positions: the particles [µm], shape (N, 2).
        window: the centre window (xmin, ymin, xmax, ymax) [µm].
        half_length: l [µm].
        evaluated: candidate outcomes the model computed.
        sigma_now: σ at the positions.
        best_sigma: the lowest predicted σ seen (NaN where not tracked).
        required_improvement: p, where the method needs σ to drop by that fraction.
        smallest_dose_best: the best outcome came from the shortest dose.
        smallest_duration: the shortest dose [s].
        temperature_blocked: candidates were refused for the temperature limit.
        jammed: with `[model] contacts`, beads block each other on every path that
            lowers σ as points (`JAM_LINE`, starting with `JAMMED`).
    """
    p = np.asarray(positions, dtype=np.float64)
    x0, y0, x1, y1 = window
    margin = half_length + WINDOW_REACH
    outside = (
        (p[:, 0] < x0 - margin)
        | (p[:, 0] > x1 + margin)
        | (p[:, 1] < y0 - margin)
        | (p[:, 1] > y1 + margin)
    )
    if evaluated == 0:
        return (
            "no candidate path satisfied the constraints (window, min_path_distance, "
            "distance_cap, max_temperature_rise); relax them or widen controller.window"
        )
    if outside.any():
        return (
            f"the window misses the particles: {int(outside.sum())} of {len(p)} lie more than "
            f"{margin:.0f} µm outside controller.window {list(window)}; widen it"
        )
    if temperature_blocked:
        return (
            "every path that lowers σ would heat a particle above "
            "controller.max_temperature_rise; raise the limit"
        )
    if jammed:
        return JAM_LINE
    if smallest_dose_best and smallest_duration is not None:
        return (
            f"the smallest dose is too strong: even {smallest_duration:g} s scans overshoot "
            "the targets; add shorter controller.durations (or leave durations out for "
            "method 'mpc')"
        )
    gain = ""
    if math.isfinite(best_sigma) and sigma_now > 0:
        gain = f" (best candidate: {100.0 * (sigma_now - best_sigma) / sigma_now:+.1f} %)"
    if required_improvement is not None:
        advice = "lower controller.required_improvement, add shorter controller.durations"
        # Only a controller that needs σ to drop by p (random search) passes p; the
        # default controller takes any decrease.
        advice += f", or leave [controller] method out for the default {DEFAULT_METHOD!r}"
        return (
            f"no candidate among {evaluated} lowers σ by p = {100 * required_improvement:g} %"
            f"{gain}; {advice}"
        )
    return (
        f"no candidate among {evaluated} lowers σ{gain}: a local minimum; raise "
        "controller.max_candidates or controller.horizon"
    )
