"""The safe field in the sample frame: the rectangle no scan path may leave.

`[hardware] safe_field = [xmin, ymin, xmax, ymax]` (µm, sample frame) binds `tvflow run`
and `tvflow serve` alike. Without it, `run` uses the calibration's field (the largest
axis-aligned rectangle found inside it) and `serve` the coordinate limit. A scan path is
the segment centre ± (length / 2)·(cos θ, sin θ); it lies in the rectangle iff both ends do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import COORDINATE_LIMIT_UM

from ._errors import HardwareValueError
from ._validate import finite, in_range


@dataclass(frozen=True)
class SafeField:
    """An axis-aligned rectangle [µm] in the sample frame.

    Attributes:
        xmin, ymin, xmax, ymax: its edges [µm], each within ±`COORDINATE_LIMIT_UM`.
    """

    xmin: float
    ymin: float
    xmax: float
    ymax: float

    def __post_init__(self) -> None:
        for name in ("xmin", "ymin", "xmax", "ymax"):
            lim = COORDINATE_LIMIT_UM
            value = in_range(getattr(self, name), f"safe_field.{name}", -lim, lim, unit="µm")
            object.__setattr__(self, name, value)
        if not (self.xmin < self.xmax and self.ymin < self.ymax):
            raise HardwareValueError(
                f"safe_field must be [xmin, ymin, xmax, ymax] with xmin < xmax and "
                f"ymin < ymax, got {list(self.bounds)}"
            )

    @classmethod
    def of(cls, value, name: str = "safe_field") -> SafeField:
        """From `[xmin, ymin, xmax, ymax]` (a list, tuple or SafeField)."""
        if isinstance(value, SafeField):
            return value
        try:
            items = list(value)
        except TypeError:
            items = []
        if len(items) != 4:
            raise HardwareValueError(
                f"{name} must be [xmin, ymin, xmax, ymax] in µm, got {value!r}"
            )
        return cls(*(finite(v, f"{name}[{i}]") for i, v in enumerate(items)))

    @classmethod
    def limit(cls) -> SafeField:
        """The whole accepted coordinate range, ±`COORDINATE_LIMIT_UM`."""
        c = COORDINATE_LIMIT_UM
        return cls(-c, -c, c, c)

    @classmethod
    def inside_calibration(cls, calibration) -> SafeField:
        """A large axis-aligned rectangle inside a calibration's (parallelogram) field."""
        corners = np.asarray(calibration.field_corners(), dtype=np.float64)
        xs, ys = np.sort(corners[:, 0]), np.sort(corners[:, 1])
        cx, cy = float(corners[:, 0].mean()), float(corners[:, 1].mean())
        x0, x1, y0, y1 = float(xs[1]), float(xs[2]), float(ys[1]), float(ys[2])
        for _ in range(60):
            rect = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
            if bool(np.all(calibration.contains(rect))) and x0 < x1 and y0 < y1:
                return cls(x0, y0, x1, y1)
            x0, x1 = cx + 0.95 * (x0 - cx), cx + 0.95 * (x1 - cx)
            y0, y1 = cy + 0.95 * (y0 - cy), cy + 0.95 * (y1 - cy)
        raise HardwareValueError("the calibration's field holds no usable rectangle")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) [µm]."""
        return (self.xmin, self.ymin, self.xmax, self.ymax)

    def contains(self, points) -> np.ndarray:
        """Whether points (M, 2) [µm] lie in the rectangle (edges included), shape (M,)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return (
            (p[:, 0] >= self.xmin)
            & (p[:, 0] <= self.xmax)
            & (p[:, 1] >= self.ymin)
            & (p[:, 1] <= self.ymax)
        )

    def path_ends(self, centre, angle: float, length: float) -> np.ndarray:
        """The two ends of a scan path [µm], shape (2, 2)."""
        cx, cy = (float(v) for v in centre)
        dx, dy = 0.5 * length * math.cos(angle), 0.5 * length * math.sin(angle)
        return np.array([[cx - dx, cy - dy], [cx + dx, cy + dy]])

    def contains_path(self, centre, angle: float, length: float) -> bool:
        """Whether the whole scan path lies in the rectangle."""
        ends = self.path_ends(centre, angle, length)
        return bool(np.isfinite(ends).all() and self.contains(ends).all())

    def refusal(self, paths, *, length: float) -> str | None:
        """The one safe-field gate of the rig and the bridge: why a scan program must be
        refused, or None when every path of it lies inside.

        Args:
            paths: the program's paths, rows [centre_x µm, centre_y µm, angle rad], (K, 3).
            length: the full scan path length 2l [µm].
        """
        rows = np.asarray(paths, dtype=np.float64).reshape(-1, 3)
        for k, (cx, cy, angle) in enumerate(rows):
            if not self.contains_path((cx, cy), angle, length):
                which = "the path" if len(rows) == 1 else f"segment {k}"
                ends = self.path_ends((cx, cy), angle, length).round(3).tolist()
                return (
                    f"{which} at ({cx:.3f}, {cy:.3f}) µm, from {ends[0]} to {ends[1]} µm, "
                    f"leaves the safe field {list(self.bounds)} µm"
                )
        return None

    def centre_window(self, half_length: float) -> tuple[float, float, float, float]:
        """The window of path centres whose path stays inside at any angle [µm]:
        the rectangle shrunk by `half_length`; HardwareValueError if nothing is left."""
        x0, y0 = self.xmin + half_length, self.ymin + half_length
        x1, y1 = self.xmax - half_length, self.ymax - half_length
        if not (x0 < x1 and y0 < y1):
            raise HardwareValueError(
                f"safe_field {list(self.bounds)} µm is too small for a {2 * half_length:g} µm "
                "scan path at every angle"
            )
        return (x0, y0, x1, y1)

    def clip_window(self, window, half_length: float) -> tuple[float, float, float, float]:
        """A controller's centre window (xmin, ymin, xmax, ymax) [µm] cut to `centre_window`."""
        a = self.centre_window(half_length)
        w = tuple(float(v) for v in window)
        out = (max(w[0], a[0]), max(w[1], a[1]), min(w[2], a[2]), min(w[3], a[3]))
        if not (out[0] < out[2] and out[1] < out[3]):
            raise HardwareValueError(
                f"the controller window {list(w)} µm and the safe field {list(self.bounds)} µm "
                f"leave no room for a {2 * half_length:g} µm path"
            )
        return out
