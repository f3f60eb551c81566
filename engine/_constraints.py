"""Hard constraints on a controller's candidates: apart pairs and protected zones.

A candidate is rejected (not merely penalised, unlike the Lennard-Jones term) when

- its scan segment touches a zone, or heats a zone's points above the zone's
  `max_temperature_rise` (`paths_allowed`: the zone is still, so this depends on the
  path alone);
- at any sampled frame of its predicted trajectory an apart pair is closer than its
  `min_distance`, or a bead's centre is closer to a keep-out zone than its radius
  (`frames_allowed`). Where the beads already break a constraint at the start, the
  candidate must not make it worse.

The frames a controller samples are a few per segment, so the checks keep `MARGIN` in
hand for the motion between them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tvflow.core import Zone

from ._alignment import AlignedGroup
from ._temperature import peak_rise, safe_distance

__all__ = ["MARGIN", "Constraints", "zone_peak_rise"]

MARGIN = 0.25
"""[µm] Kept in hand by the frame checks (apart distance, keep-out) between sampled frames."""

RISE_MARGIN = 0.005
"""Relative margin kept below a zone's `max_temperature_rise`: the rise is evaluated on
boundary points 0.25 µm apart, which can miss the peak by about 1e-3 (measured: 5e-4)."""


@dataclass(frozen=True, eq=False)
class Constraints:
    """The hard constraints of one stage.

    Attributes:
        pairs: apart pairs, shape (P, 2).
        min_distance: each pair's least centre distance [µm], shape (P,).
        zones: the protected zones.
        radii: each bead's radius [µm], shape (N,) (for keep-out).
        groups: beads whose targets are re-placed onto every candidate's outcome before
            it is scored (`AlignedGroup`: the contact pairs). Not a
            constraint, but like the others a property of the stage the controller needs.
    """

    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    min_distance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    zones: tuple[Zone, ...] = ()
    radii: np.ndarray = field(default_factory=lambda: np.zeros(0))
    groups: tuple[AlignedGroup, ...] = ()

    @property
    def active(self) -> bool:
        """Whether there is anything to check."""
        return bool(len(self.pairs) or self.zones)

    @property
    def on_frames(self) -> bool:
        """Whether trajectories must be checked frame by frame (apart pairs, keep-out)."""
        return bool(len(self.pairs) or any(z.keep_out for z in self.zones))

    def paths_allowed(self, paths, flow) -> np.ndarray:
        """Mask (C,): the scan segment touches no zone and keeps each zone cool.

        Args:
            paths: scan paths [cx µm, cy µm, θ rad], shape (C, 3).
            flow: the model's `tvflow.kernels.FlowParams`.
        """
        pth = np.asarray(paths, dtype=np.float64).reshape(-1, 3)
        ok = np.ones(len(pth), dtype=bool)
        for zone in self.zones:
            if not ok.any():
                break
            rows = np.flatnonzero(ok)
            good = zone.scan_distance(pth[rows], flow.half_length) > 0.0
            if zone.max_temperature_rise is not None and good.any():
                sub = rows[good]
                limit = zone.max_temperature_rise * (1.0 - RISE_MARGIN)
                good[good] = zone_peak_rise(zone, pth[sub], flow) <= limit
            ok[rows] = good
        return ok

    def zone_rise(self, paths, flow) -> float:
        """The largest temperature rise [K] over the zones under any of `paths` (C, 3);
        NaN without zones or paths."""
        pth = np.asarray(paths, dtype=np.float64).reshape(-1, 3)
        if not self.zones or not len(pth):
            return float("nan")
        return float(max(np.max(zone_peak_rise(z, pth, flow, exact=True)) for z in self.zones))

    def frames_allowed(self, frames, start) -> np.ndarray:
        """Mask (...): every frame of each trajectory keeps the apart pairs and keep-out.

        Args:
            frames: positions [µm], shape (..., K, N, 2): K sampled frames per trajectory.
            start: the positions at the start [µm], shape (N, 2).
        """
        f = np.asarray(frames, dtype=np.float64)
        s = np.asarray(start, dtype=np.float64)
        ok = np.ones(f.shape[:-3], dtype=bool)
        if len(self.pairs):
            i, j = self.pairs[:, 0], self.pairs[:, 1]
            d = np.hypot(*np.moveaxis(f[..., i, :] - f[..., j, :], -1, 0))  # (..., K, P)
            d0 = np.hypot(*(s[i] - s[j]).T)
            need = np.minimum(self.min_distance + MARGIN, d0)
            ok &= np.all(d >= need, axis=(-2, -1))
        for zone in self.zones:
            if not zone.keep_out:
                continue
            r = self.radii if len(self.radii) == s.shape[0] else np.zeros(s.shape[0])
            d = zone.distance(f)  # (..., K, N)
            need = np.minimum(r + MARGIN, zone.distance(s))
            ok &= np.all(d >= need, axis=(-2, -1))
        return ok

    def violations(self, positions) -> tuple[float, int]:
        """(closest apart pair distance [µm] (inf without pairs), beads inside keep-out
        zones) at positions (N, 2) — for records and tests."""
        p = np.asarray(positions, dtype=np.float64)
        close = float("inf")
        if len(self.pairs):
            close = float(np.min(np.hypot(*(p[self.pairs[:, 0]] - p[self.pairs[:, 1]]).T)))
        inside = 0
        for zone in self.zones:
            if zone.keep_out:
                inside += int(np.sum(zone.inside(p)))
        return close, inside


def zone_peak_rise(zone: Zone, paths, flow, *, exact: bool = False) -> np.ndarray:
    """The peak temperature rise [K] at the zone during one scan of each path, (C,).

    Paths farther from the zone than the limit's safe distance (`safe_distance`) are not
    evaluated: their value is an upper bound, ΔT0 exp(−d²/2a²), below the limit.

    Args:
        zone: the zone.
        paths: scan paths [cx µm, cy µm, θ rad], shape (C, 3).
        flow: the `tvflow.kernels.FlowParams` of the model.
        exact: evaluate every path (for the record), not only those within reach.
    """
    pth = np.asarray(paths, dtype=np.float64).reshape(-1, 3)
    d = zone.scan_distance(pth, flow.half_length)
    a = flow.heat_spot_radius
    out = flow.peak_temperature_rise * np.exp(-(d * d) / (2.0 * a * a))
    limit = zone.max_temperature_rise
    near = np.ones(len(pth), dtype=bool)
    if limit is not None and not exact:
        near = d < safe_distance(flow, limit)
    touch = near & (d <= 0.0)
    if touch.any():
        out[touch] = np.max(peak_rise(zone.sample_points(), pth[touch], flow), axis=1)
    near &= ~touch
    if near.any():
        out[near] = np.max(peak_rise(zone.boundary_points(), pth[near], flow), axis=1)
    return out
