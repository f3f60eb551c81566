"""`ScanProgram`: what the scanner is asked to do for one step, in sample coordinates."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import member
from tvflow.kernels import Amplitude

from ._errors import HardwareValueError
from ._validate import finite, in_range, pair, positive


@dataclass(frozen=True)
class ScanProgram:
    """One step of scanning: a straight path swept repeatedly for `duration` seconds.

    Attributes:
        centre: path centre (x, y) [µm], sample coordinates.
        angle: θ [rad]; the heat spot moves along (cos θ, sin θ) during each scan.
        length: 2l [µm], the full path length.
        scan_frequency: f [Hz], scans per second (each scan lasts 1/f, then flies back).
        duration: Δt [s]; the program makes round(f · Δt) >= 1 scans, then blanks.
        amplitude: "cos2" or "constant", the heating profile along each scan.
        power: laser power fraction in [0, 1] (1 = the calibrated full power).
    """

    centre: tuple[float, float]
    angle: float
    length: float = 15.54
    scan_frequency: float = 2000.0
    duration: float = 1.67
    amplitude: str = Amplitude.COS2.value
    power: float = 1.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "centre", pair(self.centre, "ScanProgram.centre"))
        set_(self, "angle", finite(self.angle, "ScanProgram.angle"))
        set_(self, "length", positive(self.length, "ScanProgram.length"))
        set_(self, "scan_frequency", positive(self.scan_frequency, "ScanProgram.scan_frequency"))
        set_(self, "duration", positive(self.duration, "ScanProgram.duration"))
        set_(self, "power", in_range(self.power, "ScanProgram.power", 0.0, 1.0))
        amplitude = member(
            "ScanProgram.amplitude", self.amplitude, Amplitude, error=HardwareValueError
        )
        set_(self, "amplitude", amplitude.value)
        if self.scan_count < 1:
            raise HardwareValueError(
                f"ScanProgram.duration {self.duration!r} s holds no scan at "
                f"{self.scan_frequency:g} Hz (round(f·Δt) = 0)"
            )

    @property
    def scan_count(self) -> int:
        """n = round(f · Δt), the number of scans."""
        return round(self.scan_frequency * self.duration)

    @property
    def direction(self) -> np.ndarray:
        """Unit scan direction (cos θ, sin θ), shape (2,)."""
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    @property
    def endpoints(self) -> np.ndarray:
        """Start and end of the sweep [µm], shape (2, 2): rows c − l·u and c + l·u."""
        c = np.asarray(self.centre)
        half = 0.5 * self.length * self.direction
        return np.stack([c - half, c + half])

    @property
    def path(self) -> np.ndarray:
        """The kernels' path row [centre_x µm, centre_y µm, angle rad], shape (3,)."""
        return np.array([self.centre[0], self.centre[1], self.angle])

    @classmethod
    def from_path(
        cls,
        path,
        *,
        duration: float,
        params=None,
        power: float = 1.0,
    ) -> ScanProgram:
        """A program for a kernels path row [cx, cy, θ] and a duration [s].

        Length, scan frequency and amplitude come from `params` (a `FlowParams`), the
        paper's defaults when it is None.
        """
        try:
            cx, cy, th = (float(v) for v in np.asarray(path, dtype=np.float64).reshape(3))
        except (TypeError, ValueError):
            raise HardwareValueError(f"path must be [cx, cy, angle], got {path!r}") from None
        if params is None:
            return cls((cx, cy), th, duration=duration, power=power)
        return cls(
            (cx, cy),
            th,
            length=params.scan_length,
            scan_frequency=params.scan_frequency,
            duration=duration,
            amplitude=params.amplitude,
            power=power,
        )
