"""Independent references for the flow kernels, written from the paper's equations.

Nothing here imports tvflow's kernels. The per-scan displacement is paper eq. (1) with
u11 of eq. (2) *as written*, integrated by scipy ``quad``; where the literal formula
cancels (r < 2a) the integrand is evaluated in mpmath with 40 digits.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
from scipy.integrate import quad
from scipy.special import exp1


def amplitude(t: float, t0: float, profile: str) -> float:
    return 1.0 if profile == "constant" else math.cos(math.pi * t / (2.0 * t0)) ** 2


def u11_literal(x: float, y: float, t: float, p) -> tuple[float, float]:
    """Paper eq. (2), term by term, in float64 or (near the spot) mpmath. [µm/s]"""
    a = p.heat_spot_radius
    U = p.scan_speed
    t0 = p.half_period
    A2 = amplitude(t, t0, p.amplitude) ** 2
    xi = x - U * t
    r2 = xi * xi + y * y
    if r2 < (2 * a) ** 2:
        with mpmath.workdps(40):
            xi_, y_, a_ = mpmath.mpf(xi), mpmath.mpf(y), mpmath.mpf(a)
            r2_ = xi_**2 + y_**2
            if r2_ == 0:
                r2_ = mpmath.mpf(10) ** -60  # the limit exists; eq. (2) is 0/0 at r = 0
            e1 = mpmath.exp(-r2_ / (2 * a_**2))
            e2 = mpmath.exp(-r2_ / a_**2)
            ux = (
                a_**2 / (4 * r2_)
                - a_**2 * xi_**2 / (2 * r2_**2)
                + (-(a_**2) / (2 * r2_) + a_**2 * xi_**2 / r2_**2) * e1
                + (a_**2 / (4 * r2_) - a_**2 * xi_**2 / (2 * r2_**2)) * e2
                - mpmath.e1(r2_ / (2 * a_**2)) / 4
                + mpmath.e1(r2_ / a_**2) / 4
            )
            uy = (
                -(a_**2) * xi_ * y_ / (2 * r2_**2)
                + a_**2 * xi_ * y_ / r2_**2 * e1
                - a_**2 * xi_ * y_ / (2 * r2_**2) * e2
            )
            return float(A2 * U * ux), float(A2 * U * uy)
    e1 = math.exp(-r2 / (2 * a * a))
    e2 = math.exp(-r2 / (a * a))
    ux = (
        a * a / (4 * r2)
        - a * a * xi * xi / (2 * r2 * r2)
        + (-a * a / (2 * r2) + a * a * xi * xi / (r2 * r2)) * e1
        + (a * a / (4 * r2) - a * a * xi * xi / (2 * r2 * r2)) * e2
        - exp1(r2 / (2 * a * a)) / 4
        + exp1(r2 / (a * a)) / 4
    )
    uy = (
        -a * a * xi * y / (2 * r2 * r2)
        + a * a * xi * y / (r2 * r2) * e1
        - a * a * xi * y / (2 * r2 * r2) * e2
    )
    return A2 * U * ux, A2 * U * uy


def scan_displacement_quad(x: float, y: float, p) -> np.ndarray:
    """ΔX of one scan times v, eq. (1), by adaptive quadrature over t. [µm]"""
    t0 = p.half_period
    U = p.scan_speed
    t_star = min(max(x / U, -t0), t0)
    C = 1.5 * p.thermal_expansion * p.thermal_viscosity * p.peak_temperature_rise**2
    out = []
    for comp in (0, 1):
        total = 0.0
        for lo, hi in ((-t0, t_star), (t_star, t0)):
            if hi > lo:
                val, _ = quad(
                    lambda t, c=comp: u11_literal(x, y, t, p)[c],
                    lo,
                    hi,
                    epsabs=0.0,
                    epsrel=1e-12,
                    limit=200,
                )
                total += val
        out.append(C * p.velocity_factor * total)
    return np.array(out)


class VectorisedField:
    """ΔX per scan for many points at once, for scan-by-scan reference loops.

    Gauss–Legendre with 40 nodes on each side of the closest-approach time (physics.md:
    round-off by about 24), on the compact form with scipy's exp1; independent of the
    kernels' composite rule and tables.
    """

    def __init__(self, p, nodes: int = 40):
        self.p = p
        self.x, self.w = np.polynomial.legendre.leggauss(nodes)
        self.C = 1.5 * p.thermal_expansion * p.thermal_viscosity * p.peak_temperature_rise**2

    def __call__(self, q: np.ndarray) -> np.ndarray:
        p = self.p
        l, a = p.half_length, p.heat_spot_radius
        x, y = q[:, 0:1], q[:, 1:2]
        star = np.clip(x, -l, l)
        total = np.zeros((len(q), 2))
        for lo, hi in ((-l, star), (star, l)):
            half = 0.5 * (hi - lo)
            tau = lo + half * (self.x[None, :] + 1.0)
            wt = half * self.w[None, :]
            A2 = 1.0 if p.amplitude == "constant" else np.cos(np.pi * tau / (2 * l)) ** 4
            xi = x - tau
            s = (xi**2 + y**2) / a**2
            with np.errstate(divide="ignore", invalid="ignore"):
                g = np.where(s > 0, (-np.expm1(-s / 2) / np.where(s > 0, s, 1)) ** 2, 0.25)
                small = s < 1e-8
                h = np.where(
                    small,
                    math.log(2.0),
                    exp1(np.where(small, 1, s / 2)) - exp1(np.where(small, 1, s)),
                )
            fr = g * (xi**2 - y**2) / a**2 + h
            fi = g * 2 * xi * y / a**2
            total[:, 0] += np.sum(wt * A2 * fr, axis=1)
            total[:, 1] += np.sum(wt * A2 * fi, axis=1)
        return -0.25 * self.C * p.velocity_factor * total


def trajectories_reference(p, particles, paths, scan_count: int) -> np.ndarray:
    """Scan-by-scan lab positions (C, N, 2), float64, the paper's iteration. [µm]"""
    field = VectorisedField(p)
    particles = np.asarray(particles, float)
    out = np.zeros((len(paths), len(particles), 2))
    qs, frames = [], []
    for cx, cy, th in paths:
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        qs.append((particles - (cx, cy)) @ R)  # R(-θ)(p - c) as row vectors
        frames.append((R, (cx, cy)))
    q = np.concatenate(qs)
    for _ in range(scan_count):
        q = q + field(q)
    n = len(particles)
    for c, (R, centre) in enumerate(frames):
        out[c] = q[c * n : (c + 1) * n] @ R.T + centre
    return out
