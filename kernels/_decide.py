"""σ for a batch of candidate paths in one fused kernel: step-map look-up, RMS to the
assigned targets and Lennard-Jones repulsion at the final positions (paper eqs. 5–7).

The kernels know no controller: the caller passes the objective's weights as numbers and
the targets already assigned (row i is particle i's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SCORE_PARTICLES_MAX = 256
"""Most particles the fused kernel scores with repulsion (their final positions stay in
a per-candidate local array); RMS-only scoring has no limit."""
_CAPACITIES = (16, 64, SCORE_PARTICLES_MAX)


@dataclass(frozen=True)
class CandidateScores:
    """What the fused decision kernel returns.

    Attributes:
        sigma: σ per candidate (dimensionless), shape (C,), in the candidates' order;
            +inf where two particles would coincide.
        best: index of the smallest σ (the first one on ties; NaN counts as +inf);
            −1 for no candidates.
    """

    sigma: np.ndarray
    best: int


def _weight(name: str, value, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {v!r}")
    return v


def score_candidates(
    cache,
    particles: np.ndarray,
    paths: np.ndarray,
    counts: np.ndarray,
    targets: np.ndarray,
    *,
    rms_weight: float,
    repulsion_weight: float,
    critical_distance: float,
    well_depth: float,
) -> CandidateScores:
    """σ of every candidate (validated inputs; see `FlowModel.score_candidates`).

    Args:
        cache: the model's `StepMapCache`.
        particles: lab positions [µm], (N, 2).
        paths: candidate paths [cx, cy, θ], (C, 3).
        counts: scan count of each candidate, int (C,).
        targets: assigned targets [µm], (N, 2).
    """
    from . import _ti_stepmap as tsm

    gamma = _weight("rms_weight", rms_weight, positive=True)
    delta = _weight("repulsion_weight", repulsion_weight, positive=False)
    cd = _weight("critical_distance", critical_distance, positive=True)
    eps = _weight("well_depth", well_depth, positive=False)
    C, N = len(paths), len(particles)
    if targets.shape != particles.shape:
        raise ValueError(
            f"targets must have the particles' shape {particles.shape}, got {targets.shape}"
        )
    if C == 0:
        return CandidateScores(np.zeros(0), -1)
    if N == 0:
        return CandidateScores(np.zeros(C), 0)
    capacity = 0
    if delta != 0.0 and N > 1:
        if N > SCORE_PARTICLES_MAX:
            raise ValueError(
                f"repulsion in the fused kernel supports up to {SCORE_PARTICLES_MAX} "
                f"particles, got {N}"
            )
        capacity = next(c for c in _CAPACITIES if c >= N)
    distinct, which = np.unique(counts, return_inverse=True)
    arrays, scans = cache.map_set(tuple(int(n) for n in distinct))
    sigma = np.empty(C)
    c = cache.constants
    tsm.make().score(
        particles,
        paths,
        np.ascontiguousarray(which, dtype=np.int32),
        targets,
        *arrays,
        scans,
        c.multipole,
        c.far,
        np.array([gamma, delta, cd, eps]),
        capacity,
        sigma,
    )
    safe = np.where(np.isnan(sigma), np.inf, sigma)
    return CandidateScores(sigma, int(np.argmin(safe)))
