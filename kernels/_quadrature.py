"""Constant tables the flow kernels read: special functions, quadrature nodes, multipoles.

Everything here is computed once per model in NumPy, to float64 round-off, from integral
representations that have no cancellation:

* h(s) = E1(s/2) − E1(s) = ∫_{1/2}^{1} e^{−s u} / u du
* q(s) = (1 − e^{−s/2}) / s = ∫_{0}^{1/2} e^{−s w} dw,   g(s) = q(s)²

Both are entire functions of s. On [0, S_MAX) they are stored as Taylor polynomials about the
centre of unit-width intervals, whose coefficients are exact derivatives of the integrals
above; the truncation error is below 1e-16. Beyond S_MAX (= r² / a²) both exponentials are
below e^{−32}, so h = 0 and q = 1/s to 1e-14 relative.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np

from ._params import Amplitude, FlowParams

S_MAX = 64
"""s = r²/a² beyond which e^{−s/2} is dropped (relative contribution < 1.3e-14)."""
TAYLOR_DEGREE = 13
"""Degree of the per-interval Taylor polynomials for h and q."""
NODES_PER_PANEL = 16
"""Gauss–Legendre nodes per panel of the scan path."""


@functools.cache
def _legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [−1, 1] (computed once per n: every flow
    model, one per velocity factor under online calibration, asks for the same)."""
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def _gauss(n: int, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    x, w = _legendre(n)
    half = 0.5 * (hi - lo)
    return lo + half * (x + 1.0), half * w


def special_function_coefficients() -> tuple[np.ndarray, np.ndarray]:
    """Taylor coefficients of h and q on each unit interval [i, i+1), i < S_MAX.

    Returns:
        (coef_h, coef_q), each of shape (S_MAX, TAYLOR_DEGREE + 1): the polynomial in
        t = s − (i + 1/2), lowest order first.
    """
    centres = np.arange(S_MAX) + 0.5
    uh, wh = _gauss(48, 0.5, 1.0)
    uq, wq = _gauss(48, 0.0, 0.5)
    k = np.arange(TAYLOR_DEGREE + 1)
    fact = np.array([math.factorial(int(j)) for j in k], dtype=float)
    # d^k/ds^k of ∫ e^{-s u} f(u) du = ∫ (-u)^k e^{-s u} f(u) du
    eh = np.exp(-centres[:, None] * uh[None, :]) / uh[None, :] * wh[None, :]
    eq = np.exp(-centres[:, None] * uq[None, :]) * wq[None, :]
    coef_h = np.einsum("cn,kn->ck", eh, (-uh[None, :]) ** k[:, None]) / fact
    coef_q = np.einsum("cn,kn->ck", eq, (-uq[None, :]) ** k[:, None]) / fact
    return coef_h, coef_q


def amplitude_squared(params: FlowParams, tau: np.ndarray) -> np.ndarray:
    """A(τ)² along the path, τ = U t in [−l, l] [µm]; dimensionless."""
    if params.amplitude == Amplitude.CONSTANT.value:
        return np.ones_like(tau)
    return np.cos(np.pi * tau / (2.0 * params.half_length)) ** 4


def path_nodes(params: FlowParams) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss–Legendre nodes τ_j [µm] and weights w_j·A(τ_j)² [µm] on [−l, l].

    The integrand is entire in τ with features of width ~a, so panels no wider than 2a
    with 16 nodes each reach float64 round-off (checked against scipy ``quad``).
    """
    l, a = params.half_length, params.heat_spot_radius
    panels = max(2, math.ceil(2.0 * l / (2.0 * a)))
    edges = np.linspace(-l, l, panels + 1)
    taus, weights = [], []
    for lo, hi in itertools.pairwise(edges):
        t, w = _gauss(NODES_PER_PANEL, float(lo), float(hi))
        taus.append(t)
        weights.append(w)
    tau = np.concatenate(taus)
    return tau, np.concatenate(weights) * amplitude_squared(params, tau)


def amplitude_moments(params: FlowParams, count: int) -> np.ndarray:
    """Even moments m_{2j} = ∫ A(τ)² τ^{2j} dτ over [−l, l], j < count [µm^{2j+1}]."""
    l = params.half_length
    t, w = _gauss(96, -l, l)
    a2 = amplitude_squared(params, t)
    j = np.arange(count)
    return np.array([np.sum(w * a2 * t ** (2 * int(i))) for i in j])


def table_box(params: FlowParams) -> tuple[float, float]:
    """Half-widths (X, Y) [µm] of the near-field box of the per-scan field.

    Outside it every point is farther than √S_MAX · a from the whole path, so the field is
    the exponential-free far form, and |x − i y| ≥ 2.5 l keeps the multipole series short.
    """
    l, a = params.half_length, params.heat_spot_radius
    reach = math.sqrt(S_MAX) * a
    y_half = max(reach, 2.5 * l)
    return l + reach, y_half


def multipole_coefficients(params: FlowParams, tolerance: float = 1e-15) -> np.ndarray:
    """Far-field series ∫ A²/(w − τ)² dτ = Σ_j b_j w^{−2j−2}, b_j = (2j + 1) m_{2j}.

    Returns [n(Y), n(2Y), n(4Y), l², b'_0, b'_1, ...] with b'_j = b_j / l^{2j} (so that
    float32 holds them): the term counts that reach `tolerance` relative for |w| >= Y,
    2Y and 4Y (Y is the table box's half-height, where |w| is smallest outside the box),
    then the scaled coefficients.
    """
    l = params.half_length
    _, y_half = table_box(params)

    def terms(radius: float) -> int:
        ratio = l / radius
        return max(2, math.ceil(math.log(tolerance) / (2.0 * math.log(ratio))) + 1)

    counts = [terms(y_half), terms(2 * y_half), terms(4 * y_half)]
    m = amplitude_moments(params, counts[0])
    j = np.arange(counts[0])
    b = (2.0 * j + 1.0) * m / l ** (2.0 * j)
    return np.concatenate([np.array([*counts, l * l], dtype=float), b])


def bspline_prefilter(values: np.ndarray, axis: int) -> np.ndarray:
    """Cubic B-spline interpolation coefficients of samples along `axis` (Unser 1991).

    The boundary uses the mirror condition; callers pad the grid by >= 24 nodes so the
    boundary choice does not reach the region they evaluate (the filter's pole is
    √3 − 2, so its influence decays as 0.268^k).
    """
    z = math.sqrt(3.0) - 2.0
    c = np.moveaxis(np.array(values, dtype=np.float64, copy=True), axis, 0)
    n = c.shape[0]
    horizon = min(n, 40)
    c[0] = np.tensordot(z ** np.arange(horizon), c[:horizon], axes=(0, 0))
    for k in range(1, n):
        c[k] = c[k] + z * c[k - 1]
    c[n - 1] = (z / (z * z - 1.0)) * (c[n - 1] + z * c[n - 2])
    for k in range(n - 2, -1, -1):
        c[k] = z * (c[k + 1] - c[k])
    return np.moveaxis(6.0 * c, 0, axis)
