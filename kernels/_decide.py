"""σ for a batch of candidate paths in one fused kernel: step-map look-up, RMS to the
assigned targets and Lennard-Jones repulsion at the final positions (paper eqs. 5–7).

The kernels know no controller: the caller passes the objective's weights as numbers and
the targets already assigned (row i is particle i's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import finite_real

from ._far_tail import TAIL_COLUMNS
from ._runtime import to_device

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


LOCALITY_MIN_CANDIDATES = 4096
"""Fewest candidates whose look-ups are reordered by `locality_order` (below it the
tables' working set stays in cache anyway)."""
LOCALITY_TAIL_FACTOR = 1.25
"""The look-ups are reordered only where a map's far-field tail starts beyond this
many table-box half-lengths (or it has none): with the tail from about one box length
out (v = 9, n = 3340: 42 µm, 83 % of the benchmark's pairs) the order no longer paid
for its sort (measured: 9 × 10⁵ the same or slower sorted, 25 × 10⁵ 4 % faster, about
the sort's own cost)."""
_CELLS = 32
"""Cells per axis of the candidates' centre box, and angle sectors, of the ordering key
(32³ keys fit a uint16, which numpy sorts by radix in linear time)."""


def locality_order(paths: np.ndarray) -> np.ndarray | None:
    """An order of the candidates with similar centres and angles next to each other, or
    None for small batches.

    A particle lands at R(θ)(p − c) in a candidate's frame, so candidates close in (c, θ)
    read the same table cells: consecutive look-ups then hit the cache. The kernel takes
    the candidates in this order and writes each score at its own index, so nothing else
    changes.

    Args:
        paths: candidate paths [cx µm, cy µm, θ rad], shape (C, 3).

    Returns:
        A permutation of range(C), int32, or None.
    """
    if len(paths) < LOCALITY_MIN_CANDIDATES:
        return None
    # One strided pass per column (a 2-column reduction along axis 0 is ten times slower).
    x, y = paths[:, 0], paths[:, 1]
    key = _cells(x, x.min(), x.max()) * np.uint16(_CELLS)
    key += _cells(y, y.min(), y.max())
    key *= np.uint16(_CELLS)
    sector = (np.mod(paths[:, 2], 2 * math.pi) * (_CELLS / (2 * math.pi))).astype(np.uint16)
    key += np.minimum(sector, np.uint16(_CELLS - 1))
    return np.argsort(key, kind="stable").astype(np.int32)


def _cells(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Which of `_CELLS` equal cells over [lo, hi] each value falls in, uint16."""
    scale = (_CELLS - 1e-6) / max(hi - lo, 1e-9)
    return ((values - lo) * scale).astype(np.uint16)


def _distinct_counts(counts: np.ndarray, held=None) -> tuple[np.ndarray, np.ndarray]:
    """(the distinct scan counts, ascending, or `held` (ascending, holding them); each
    candidate's index into them, int32)."""
    if held is not None:
        return held, np.searchsorted(held, counts).astype(np.int32)
    first = counts[0]
    if (counts == first).all():  # one duration: no sort
        return counts[:1], np.zeros(len(counts), dtype=np.int32)
    distinct, which = np.unique(counts, return_inverse=True)
    return distinct, which.astype(np.int32)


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
    far_tail: bool = True,
    map_counts: np.ndarray | None = None,
) -> CandidateScores:
    """σ of every candidate (validated inputs; see `FlowModel.score_candidates`).

    Args:
        cache: the model's `StepMapCache`.
        particles: lab positions [µm], (N, 2).
        paths: candidate paths [cx, cy, θ], (C, 3).
        counts: scan count of each candidate, int (C,).
        targets: assigned targets [µm], (N, 2).
        map_counts: the set's scan counts, distinct and ascending, a superset of
            `counts` (None: `counts`' own).
    """
    from . import _ti_stepmap_eval

    gamma = finite_real("rms_weight", rms_weight, lo=0, lo_open=True)
    delta = finite_real("repulsion_weight", repulsion_weight, lo=0)
    cd = finite_real("critical_distance", critical_distance, lo=0, lo_open=True, unit="µm")
    eps = finite_real("well_depth", well_depth, lo=0)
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
    distinct, which = _distinct_counts(counts, map_counts)
    arrays, scans, tail = cache.map_set(tuple(int(n) for n in distinct))
    radius2 = max(cache.tail_row(int(n))[0] for n in distinct)
    if not far_tail:  # every pair from the tables
        tail = to_device(np.full((len(distinct), TAIL_COLUMNS), math.inf))
        radius2 = math.inf
    order = None
    if radius2 > (LOCALITY_TAIL_FACTOR * cache.constants.table_box[0]) ** 2:
        order = locality_order(paths)
    if order is None:
        order = np.arange(C, dtype=np.int32)
    sigma = np.empty(C)
    c = cache.constants
    _ti_stepmap_eval.score(
        np.ascontiguousarray(particles),
        np.ascontiguousarray(paths),
        order,
        which,
        targets,
        *arrays,
        scans,
        c.multipole,
        c.far,
        tail,
        np.array([gamma, delta, cd, eps]),
        capacity,
        sigma,
    )
    best = int(np.argmin(sigma))  # numpy's argmin stops at the first NaN
    if math.isnan(sigma[best]):
        best = int(np.argmin(np.where(np.isnan(sigma), np.inf, sigma)))
    return CandidateScores(sigma, best)
