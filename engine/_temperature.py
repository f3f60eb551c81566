"""The temperature rise a particle sees from the scanned Gaussian heat spot.

The flow model (Liao et al., paper eqs. 1–4) heats a Gaussian spot of radius a,
ΔT(r, t) = ΔT0 · A(t) · exp(−r² / 2a²), whose square gives the exp(−r²/a²) terms of u11.
The spot moves along the scan segment, centre x = τ ∈ [−l, l] in the path frame, with
amplitude A = cos²(π τ / 2l) (or 1). The peak a particle at path-frame (x, y) sees during
one scan is

    ΔT_peak(x, y) = ΔT0 · exp(−y² / 2a²) · max_τ A(τ) exp(−(x − τ)² / 2a²).

For cos² the log of the maximand is strictly concave on (−l, l), so the maximum is the one
root of its derivative, −(π / l) tan(π τ / 2l) + (x − τ) / a² = 0, found by bisection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

_BISECTIONS = 52
"""Bisection steps for the peak's τ: 2l / 2^52 is far below a nanometre."""


def peak_rise_path_frame(points: np.ndarray, flow) -> np.ndarray:
    """ΔT_peak [K] over one scan at path-frame points (..., 2) [µm], shape (...).

    Args:
        points: positions in the path frame q = R(−θ)(p − c) [µm], shape (..., 2).
        flow: the `tvflow.kernels.FlowParams` (a, ΔT0, l, amplitude).
    """
    q = np.asarray(points, dtype=np.float64)
    x, y = q[..., 0], q[..., 1]
    a2 = flow.heat_spot_radius**2
    l = flow.half_length
    if flow.amplitude == "constant":
        tau = np.clip(x, -l, l)
        amp = np.ones_like(x)
    else:
        lo = np.full_like(x, -l)
        hi = np.full_like(x, l)
        k = math.pi / (2.0 * l)
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            slope = -2.0 * k * np.tan(k * mid) + (x - mid) / a2
            up = slope > 0
            lo = np.where(up, mid, lo)
            hi = np.where(up, hi, mid)
        tau = 0.5 * (lo + hi)
        amp = np.cos(k * tau) ** 2
    return flow.peak_temperature_rise * amp * np.exp(-((x - tau) ** 2 + y * y) / (2.0 * a2))


def peak_rise(positions: np.ndarray, paths: np.ndarray, flow) -> np.ndarray:
    """ΔT_peak [K] of each particle under each path, shape (C, N).

    Args:
        positions: lab positions [µm], shape (N, 2), or one set per path, (C, N, 2).
        paths: scan paths, rows [centre_x µm, centre_y µm, angle rad], shape (C, 3).
        flow: the `tvflow.kernels.FlowParams`.
    """
    p = np.asarray(positions, dtype=np.float64)
    pth = np.asarray(paths, dtype=np.float64).reshape(-1, 3)
    if p.ndim == 2:
        p = p[None]
    c = np.cos(pth[:, 2])[:, None]
    s = np.sin(pth[:, 2])[:, None]
    dx = p[..., 0] - pth[:, 0, None]
    dy = p[..., 1] - pth[:, 1, None]
    q = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)
    return peak_rise_path_frame(q, flow)


def safe_distance(flow, limit: float) -> float:
    """Distance from the segment [µm] beyond which no particle can exceed `limit` [K].

    A ≤ 1 and the spot is never closer than the segment, so ΔT_peak ≤ ΔT0 exp(−d²/2a²).
    """
    ratio = flow.peak_temperature_rise / limit
    if ratio <= 1.0:
        return 0.0
    return flow.heat_spot_radius * math.sqrt(2.0 * math.log(ratio))


@dataclass(frozen=True)
class HotZone:
    """Where, around one scan path, a particle would heat above `limit` [K].

    In the path frame the zone is {(x, y): ΔT_peak(x, y) > limit}. ΔT_peak factors as
    g(x) · exp(−y² / 2a²) with g(x) = ΔT_peak(x, 0), so its edge is |y| = `offset(x)`
    exactly. Under the cos² amplitude the spot fades at the segment's ends, so the zone
    reaches only `axial` [µm] along the axis (10.5 µm at the paper's parameters and 1 K,
    against l + `safe_distance` = 15.9 µm): a path may end much closer to a particle
    than it may pass beside it.

    Attributes:
        flow: the `tvflow.kernels.FlowParams`.
        limit: [K] > 0, the largest allowed rise.
    """

    flow: Any
    limit: float

    def offset(self, x) -> np.ndarray:
        """[µm] The zone's half width |y| at path-frame x [µm] (array), 0 beyond `axial`."""
        x = np.asarray(x, dtype=np.float64)
        g = peak_rise_path_frame(np.stack([x, np.zeros_like(x)], axis=-1), self.flow)
        ratio = np.maximum(g / self.limit, 1.0)
        return self.flow.heat_spot_radius * np.sqrt(2.0 * np.log(ratio))

    @cached_property
    def axial(self) -> float:
        """[µm] How far from the path's centre the zone reaches along its axis."""
        lo, hi = 0.0, self.flow.half_length + safe_distance(self.flow, self.limit)
        for _ in range(_BISECTIONS):  # g(x) falls for x >= 0
            mid = 0.5 * (lo + hi)
            if float(self.offset(np.array([mid]))[0]) > 0.0:
                lo = mid
            else:
                hi = mid
        return hi
