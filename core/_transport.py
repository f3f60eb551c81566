"""Transport along paths: a bead's target moving along a polyline at a constant speed;
and the layouts of patterns (`grid_positions`, `ring_positions`, `LayoutRing`).

`TransportPath.position_at(t)` is where the target is t seconds after the path started:
at arc length s = speed · t along the polyline, held at the last point once s passes the
length, or (``loop``) wrapped around the closed polyline (the last point joins the first).
The controller's objective uses the target where it will be at the end of the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LayoutRing", "TransportPath", "grid_positions", "ring_positions"]


@dataclass(frozen=True, eq=False)
class TransportPath:
    """One bead's moving target (scenario ``[[targets.path]]``).

    Attributes:
        particle: the bead's index (0-based, in the order of ``[particles]``).
        points: the polyline's vertices [µm], shape (K, 2), K ≥ 2 (K ≥ 1 with ``loop``
            and K ≥ 3 distinct points for a closed loop to have a length).
        speed: the target's speed along the polyline [µm/s], > 0.
        loop: go round the closed polyline for ever (else stop at its last point).
    """

    particle: int
    points: np.ndarray
    speed: float
    loop: bool = False

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.isfinite(pts).all():
            raise ValueError(
                f"path.points must be at least 2 finite [x, y] points in µm, got shape {pts.shape}"
            )
        if not (isinstance(self.speed, (int, float)) and math.isfinite(self.speed)):
            raise ValueError(f"path.speed must be a finite number in µm/s, got {self.speed!r}")
        if self.speed <= 0:
            raise ValueError(f"path.speed must be > 0 µm/s, got {self.speed!r}")
        if self.loop and not np.allclose(pts[0], pts[-1]):
            pts = np.vstack([pts, pts[:1]])
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "speed", float(self.speed))

    @property
    def segment_lengths(self) -> np.ndarray:
        """Lengths of the polyline's segments [µm], shape (K − 1,) (closing one included)."""
        return np.hypot(*np.diff(self.points, axis=0).T)

    @property
    def length(self) -> float:
        """The polyline's length [µm] (one lap for a loop)."""
        return float(np.sum(self.segment_lengths))

    @property
    def duration(self) -> float:
        """[s] until the target reaches the end (one lap for a loop)."""
        return self.length / self.speed

    def finished(self, t: float) -> bool:
        """Whether the target has stopped at the end by time t [s] (never for a loop)."""
        return (not self.loop) and t >= self.duration

    def position_at(self, t: float) -> np.ndarray:
        """The target [µm], shape (2,), t [s] after the start (t < 0: the first point)."""
        seg = self.segment_lengths
        total = float(np.sum(seg))
        s = max(0.0, float(t)) * self.speed
        if total <= 0.0:
            return self.points[0].copy()
        s = math.fmod(s, total) if self.loop else min(s, total)
        ends = np.cumsum(seg)
        k = int(np.searchsorted(ends, s, side="right"))
        k = min(k, len(seg) - 1)
        start = ends[k] - seg[k]
        f = 0.0 if seg[k] == 0 else (s - start) / seg[k]
        return self.points[k] + f * (self.points[k + 1] - self.points[k])

    def crossing(self, zone) -> bool:
        """Whether any segment of the polyline enters `zone` (a `Zone`)."""
        pts = self.points
        return bool(np.any(zone.segment_distance(pts[:-1], pts[1:]) <= 0.0))


def ring_positions(count: int, radius: float, centre=(0.0, 0.0)) -> np.ndarray:
    """`count` points evenly round a circle [µm], shape (count, 2), the first on +x.

    Args:
        count: points, ≥ 1.
        radius: [µm], > 0.
        centre: [µm], (2,).
    """
    phi = 2.0 * math.pi * np.arange(count) / count
    c = np.asarray(centre, dtype=np.float64)
    return c + radius * np.column_stack([np.cos(phi), np.sin(phi)])


def grid_positions(rows: int, cols: int, spacing: float, centre=(0.0, 0.0)) -> np.ndarray:
    """A rows × cols grid [µm], `spacing` centre to centre about `centre`, row by row,
    shape (rows · cols, 2)."""
    ix = (np.arange(cols) - (cols - 1) / 2) * spacing + centre[0]
    iy = (np.arange(rows) - (rows - 1) / 2) * spacing + centre[1]
    yy, xx = np.meshgrid(iy, ix, indexing="ij")
    return np.column_stack([xx.ravel(), yy.ravel()])


@dataclass(frozen=True)
class LayoutRing:
    """`count` points evenly round a circle of `radius` [µm] about `centre` [µm], the
    first on +x (``ring = { count, radius, centre }``)."""

    count: int
    radius: float
    centre: tuple[float, float] = (0.0, 0.0)

    def positions(self) -> np.ndarray:
        """The ring's points [µm], shape (count, 2)."""
        return ring_positions(self.count, self.radius, self.centre)
