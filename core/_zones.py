"""Protected zones: regions (a heat-sensitive cell) kept cool and, if asked, free of beads.

A `Zone` is a circle or a simple polygon [µm]. `max_temperature_rise` [K] bounds the
temperature rise at the zone's points during every scan: the zone does not move, so the
rise depends on the scan path alone (`zone_peak_rise`, the peak of `_temperature`'s model
over points sampled on the zone's boundary and inside it). `keep_out` keeps every bead's
centre at least its radius outside the zone. The scan segment itself never crosses a zone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import finite_real

__all__ = ["Zone"]

SAMPLE_SPACING = 0.25
"""[µm] Spacing of the boundary points where a zone's temperature rise is evaluated.

Off the scan segment the peak rise has no local maximum (its only one is the segment's
centre), so over a zone the segment does not touch it peaks on the boundary; sampled
every 0.25 µm the peak is within about 1e-3 of its true value (tested)."""


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance [µm] from points p (P, 2) to segments a→b (S, 2), shape (P, S)."""
    ab = b - a
    L2 = np.sum(ab * ab, axis=-1)
    ap = p[:, None, :] - a[None]
    t = np.where(L2 > 0, np.sum(ap * ab[None], axis=-1) / np.where(L2 > 0, L2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    d = ap - t[..., None] * ab[None]
    return np.hypot(d[..., 0], d[..., 1])


def _cross(o, a, b):
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )


def _segments_intersect(a, b, c, d) -> np.ndarray:
    """Whether segments a→b (S, 2) cross segments c→d (E, 2), shape (S, E) (proper or
    touching crossings)."""
    A, B = a[:, None], b[:, None]
    C, D = c[None], d[None]
    d1, d2 = _cross(C, D, A), _cross(C, D, B)
    d3, d4 = _cross(A, B, C), _cross(A, B, D)
    return ((d1 * d2) <= 0) & ((d3 * d4) <= 0)


@dataclass(frozen=True, eq=False)
class Zone:
    """A protected zone (scenario ``[[zones]]``).

    Attributes:
        centre: a circle's centre [µm], (2,), or None for a polygon.
        radius: a circle's radius [µm], > 0, or None.
        polygon: a polygon's vertices [µm], shape (K, 2), K ≥ 3, or None for a circle.
        max_temperature_rise: [K] > 0, the most the zone may heat during any scan; None:
            no limit.
        keep_out: no bead may enter the zone.
    """

    centre: tuple[float, float] | None = None
    radius: float | None = None
    polygon: np.ndarray | None = None
    max_temperature_rise: float | None = None
    keep_out: bool = False

    def __post_init__(self) -> None:
        circle = self.centre is not None or self.radius is not None
        if circle == (self.polygon is not None):
            raise ValueError("zone needs exactly one of circle or polygon")
        if circle:
            if self.centre is None or self.radius is None:
                raise ValueError("zone.circle needs centre and radius")
            radius = finite_real("zone.circle.radius", self.radius, lo=0, lo_open=True, unit="µm")
            object.__setattr__(self, "radius", radius)
            object.__setattr__(self, "centre", tuple(float(v) for v in self.centre))
        else:
            pts = np.array(self.polygon, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3 or not np.isfinite(pts).all():
                raise ValueError(
                    f"zone.polygon must be at least 3 finite [x, y] points, got shape {pts.shape}"
                )
            pts.setflags(write=False)
            object.__setattr__(self, "polygon", pts)
        t = self.max_temperature_rise
        if t is not None:
            t = finite_real("zone.max_temperature_rise", t, lo=0, lo_open=True, unit="K")
            object.__setattr__(self, "max_temperature_rise", t)
        if t is None and not self.keep_out:
            raise ValueError("zone needs max_temperature_rise or keep_out = true (or both)")

    # ------------------------------------------------------------------ geometry
    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        assert self.polygon is not None
        return self.polygon, np.roll(self.polygon, -1, axis=0)

    def inside(self, points) -> np.ndarray:
        """Whether points (..., 2) [µm] lie in the zone (boundary included), shape (...)."""
        p = np.asarray(points, dtype=np.float64)
        if self.polygon is None:
            assert self.centre is not None and self.radius is not None
            return np.hypot(p[..., 0] - self.centre[0], p[..., 1] - self.centre[1]) <= self.radius
        flat = p.reshape(-1, 2)
        a, b = self._edges()
        x, y = flat[:, 0, None], flat[:, 1, None]
        up = (a[None, :, 1] > y) != (b[None, :, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xs = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
                b[None, :, 1] - a[None, :, 1]
            )
        odd = np.sum(up & (x < xs), axis=1) % 2 == 1
        on_edge = np.min(_point_segment_distance(flat, a, b), axis=1) <= 1e-12
        return (odd | on_edge).reshape(p.shape[:-1])

    def distance(self, points) -> np.ndarray:
        """Distance from points (..., 2) to the zone [µm] (0 inside), shape (...)."""
        p = np.asarray(points, dtype=np.float64)
        if self.polygon is None:
            assert self.centre is not None and self.radius is not None
            r = np.hypot(p[..., 0] - self.centre[0], p[..., 1] - self.centre[1])
            return np.maximum(r - self.radius, 0.0)
        flat = p.reshape(-1, 2)
        a, b = self._edges()
        d = np.min(_point_segment_distance(flat, a, b), axis=1)
        d = np.where(self.inside(flat), 0.0, d)
        return d.reshape(p.shape[:-1])

    def segment_distance(self, a, b) -> np.ndarray:
        """Distance from segments a→b (S, 2) to the zone [µm] (0 if they touch), (S,)."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        if self.polygon is None:
            assert self.centre is not None and self.radius is not None
            c = np.asarray(self.centre)[None]
            r = _point_segment_distance(c, a, b)[0]
            return np.maximum(r - self.radius, 0.0)
        e0, e1 = self._edges()
        d = np.minimum(self.distance(a), self.distance(b))
        d = np.minimum(d, np.min(_point_segment_distance(e0, a, b), axis=0))
        crossing = np.any(_segments_intersect(a, b, e0, e1), axis=1)
        return np.where(crossing, 0.0, d)

    def scan_distance(self, paths, half_length: float) -> np.ndarray:
        """Distance from scan segments (C, 3) [cx, cy, θ] of half length l to the zone, (C,)."""
        pth = np.asarray(paths, dtype=np.float64).reshape(-1, 3)
        u = np.column_stack([np.cos(pth[:, 2]), np.sin(pth[:, 2])])
        return self.segment_distance(pth[:, :2] - half_length * u, pth[:, :2] + half_length * u)

    def boundary_points(self, spacing: float = SAMPLE_SPACING) -> np.ndarray:
        """Points on the boundary, every `spacing` µm [µm], shape (P, 2)."""
        if self.polygon is None:
            assert self.centre is not None and self.radius is not None
            k = max(8, math.ceil(2.0 * math.pi * self.radius / spacing))
            phi = 2.0 * math.pi * np.arange(k) / k
            return np.asarray(self.centre) + self.radius * np.column_stack(
                [np.cos(phi), np.sin(phi)]
            )
        a, b = self._edges()
        out = [a]
        for p0, p1 in zip(a, b, strict=True):
            k = max(1, math.ceil(float(np.hypot(*(p1 - p0))) / spacing))
            f = np.arange(1, k)[:, None] / k
            out.append(p0 + f * (p1 - p0))
        return np.concatenate(out)

    def sample_points(self, spacing: float = SAMPLE_SPACING) -> np.ndarray:
        """Points on the boundary (every `spacing` µm) and inside the zone [µm], (P, 2)."""
        if self.polygon is None:
            assert self.centre is not None and self.radius is not None
            c, r = np.asarray(self.centre), self.radius
            rings = [c[None]]
            for rr in np.arange(r, 0.0, -max(spacing, r / 8.0)):
                k = max(8, math.ceil(2.0 * math.pi * rr / spacing))
                phi = 2.0 * math.pi * np.arange(k) / k
                rings.append(c + rr * np.column_stack([np.cos(phi), np.sin(phi)]))
            return np.concatenate(rings)
        a, _ = self._edges()
        out = [self.boundary_points(spacing)]
        lo, hi = a.min(axis=0), a.max(axis=0)
        step = max(spacing, float(np.max(hi - lo)) / 16.0)
        xs, ys = np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        out.append(grid[self.inside(grid)])
        return np.concatenate(out)
