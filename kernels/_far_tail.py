"""The step maps' far-field tail in closed form, for the scoring kernel: points far from
the path move by a short series instead of a table look-up.

Beyond the near field (every point of the path at least the table box's reach away) the
per-scan displacement is S G(w), w = x − i y = conj(q), with the multipole series
G(w) = Σ_j c_j w^(−2j−2) (`_quadrature.multipole_coefficients`; c_j = a² b'_j l^(2j),
S = −(C/4) v). n scans move q by the discrete flow q_{k+1} = q_k + S G(conj q_k). With
g_k = n S G^(k)(w) (G^(k) the k-th derivative in w, again a series in s = 1/w²), its
Taylor series in the scan count is

    D = g0 + c2 g1 ḡ0 + c3a |g1|² g0 + c3b g2 ḡ0²
          + c4 (g3 ḡ0³ + 3 g0 g2 ḡ0 ḡ1 + g0² g1 ḡ2 + g1² ḡ0 ḡ1)

with c2 = (1 − 1/n)/2, c3a = (1 − 1/n)(1 − 2/n)/6, c3b = (1 − 1/n)(1 − 1/(2n))/6 (the
discrete flow's own coefficients, exact at n = 1 and 2) and c4 ≈ 1/24. Each term is
about |D|/r times the one before, so the series holds far out. Per map, the radius from
which it stays within `TAIL_TOLERANCE_NM` of n steps of the discrete flow itself is
measured on rings of points (`check_rings`, `with_radius`; `StepMapCache.tail_row`
runs the check).

A map's row of the tail array (f64, `TAIL_COLUMNS`):
    [R², R4², R3², c2, c3a, c3b, c4, P0 (TAIL_TERMS), P1, P2, P3]
R² [µm²]: the tail serves |q|² >= R² (+inf: never); the fourth order is added where
|q|² < R4², the third where |q|² < R3² (beyond each, the lower orders alone are within
the tolerance); P_k are the coefficients of
g0 = s P0(s), g1 = u s P1(s), g2 = s² P2(s), g3 = u s² P3(s), u = 1/w.
"""

from __future__ import annotations

import math

import numpy as np

TAIL_TERMS = 5
"""Terms of each series in s = 1/w² (|l² s| <= 0.04 where the tail serves: 5 terms reach
1e-8 relative)."""
TAIL_FIRST = 7
"""Column of the first series coefficient in a tail row."""
ORDER_BY_RADIUS = 0
"""`_ti_field.far_tail`'s order argument: the third and fourth orders inside R3 and R4
(else 2, 3 or 4: that order everywhere)."""
TAIL_COLUMNS = TAIL_FIRST + 4 * TAIL_TERMS
TAIL_TOLERANCE_NM = 0.002
"""Largest distance [nm] between the tail and n steps of the discrete far-field flow
where the tail serves (the f32 tables' own rounding is 0.01 nm, the maps' bar 1 nm)."""
_RING_GROWTH = 1.15
"""Ratio of consecutive test radii (out to `_RING_SPAN` times the first)."""
_RING_SPAN = 3.0
_RING_POINTS = 12
"""Test points per ring, evenly spaced in angle (the error varies little with angle)."""


def tail_coefficients(multipole: np.ndarray, far: np.ndarray, scans: int) -> np.ndarray:
    """A tail row for `scans` scans, R² still +inf (`with_radius` sets it).

    Args:
        multipole: the series [n(Y), n(2Y), n(4Y), l², b'_0, …] (`_quadrature`).
        far: [a², Y, scale] of the flow model.
        scans: n >= 1.
    """
    n = float(scans)
    l2 = float(multipole[3])
    j = np.arange(TAIL_TERMS)
    b = np.zeros(TAIL_TERMS)
    have = min(TAIL_TERMS, len(multipole) - 4)
    b[:have] = multipole[4 : 4 + have]
    c = n * float(far[2]) * float(far[0]) * b * l2**j  # n S c_j
    k2 = 2 * j + 2
    row = np.empty(TAIL_COLUMNS)
    row[:TAIL_FIRST] = [
        math.inf,
        math.inf,
        math.inf,
        0.5 * (1 - 1 / n),
        (1 - 1 / n) * (1 - 2 / n) / 6,
        (1 - 1 / n) * (1 - 0.5 / n) / 6,
        max((1 - 1 / n) * (1 - 2 / n) * (1 - 3 / n), 0.0) / 24,
    ]
    polys = [c, -c * k2, c * k2 * (k2 + 1), -c * k2 * (k2 + 1) * (k2 + 2)]
    row[TAIL_FIRST:] = np.concatenate(polys)
    return row


def check_rings(constants, row: np.ndarray) -> np.ndarray:
    """Path-frame test points [µm], shape (rings, `_RING_POINTS`, 2), for the tail `row`.

    The rings start beyond the near field: the table box's half-length X (every point
    that far from the centre is the table's reach from the path) plus twice the leading
    displacement there, so that the n steps stay in the far field; they grow by
    `_RING_GROWTH` out to `_RING_SPAN` times the first.

    Args:
        constants: the model's `MapConstants` (its table box).
        row: the tail row (`tail_coefficients`).
    """
    x_half = float(constants.table_box[0])
    near_reach = x_half + 2.0 * abs(row[TAIL_FIRST]) / x_half**2 + 0.5
    count = math.ceil(math.log(_RING_SPAN) / math.log(_RING_GROWTH)) + 1
    radii = near_reach * _RING_GROWTH ** np.arange(count)
    angles = (np.arange(_RING_POINTS) + 0.5) * (2 * math.pi / _RING_POINTS)
    return np.stack([np.outer(radii, np.cos(angles)), np.outer(radii, np.sin(angles))], -1)


def with_radius(row: np.ndarray, rings: np.ndarray, errors_of) -> np.ndarray:
    """`row` with R² set to the first ring radius where the tail is within
    `TAIL_TOLERANCE_NM` (+inf when no ring is), R4² to the first one, from there out,
    where the orders up to the third alone are, and R3² where the second alone is (+inf
    when no ring is: those orders everywhere). The error falls with the radius (each term
    is about |D|/r times the one before), so the rings are measured from the inside out
    and only until all three are found.

    Args:
        row: the tail row.
        rings: `check_rings` (rings, points, 2) [µm].
        errors_of: errors_of(k) = |tail − n steps of the discrete far-field flow| [µm]
            at ring k's points, shape (points, 3): up to the fourth, third and second
            order.
    """
    out = row.copy()
    for k in range(len(rings)):
        worst_nm = np.asarray(errors_of(k)).max(axis=0) * 1e3
        r2 = float(np.sum(rings[k, 0] ** 2))
        for col in range(3):  # R², then R4² (from R out), then R3² (from R4 out)
            if math.isinf(out[col]) and (col == 0 or not math.isinf(out[col - 1])):
                if worst_nm[col] <= TAIL_TOLERANCE_NM:
                    out[col] = r2
        if not math.isinf(out[2]):
            break
    return out
