"""Flow parameters of one scanned heat spot (paper Methods, table of typical values)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields

from tvflow.core import finite_real, member


class Amplitude(str, enum.Enum):
    """Heat-spot amplitude profile A(t) along one scan."""

    COS2 = "cos2"
    """A(t) = cos²(π t / 2 t0), paper eq. (4)."""
    CONSTANT = "constant"
    """A(t) = 1, the essentially constant amplitude of paper Fig. S4."""


@dataclass(frozen=True)
class FlowParams:
    """Physical parameters of the thermoviscous flow model, in µm, s and K.

    Defaults are the paper's (Erben et al., Methods table).

    Attributes:
        heat_spot_radius: a [µm], radius of the Gaussian heat spot.
        peak_temperature_rise: ΔT0 [K].
        thermal_expansion: α [1/K].
        thermal_viscosity: β [1/K], relative viscosity change per kelvin.
        scan_length: 2l [µm], the full length of the scan path.
        scan_frequency: f [Hz], scans per second; U = 2 l f.
        velocity_factor: v, the empirical factor that scales the modelled flow.
        amplitude: "cos2" (eq. 4) or "constant" (A = 1).
    """

    heat_spot_radius: float = 4.0
    peak_temperature_rise: float = 8.0
    thermal_expansion: float = 5e-4
    thermal_viscosity: float = 0.04
    scan_length: float = 15.54
    scan_frequency: float = 2000.0
    velocity_factor: float = 1.0
    amplitude: str = "cos2"

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "amplitude":
                continue
            value = finite_real(f"FlowParams.{f.name}", getattr(self, f.name), lo=0, lo_open=True)
            object.__setattr__(self, f.name, value)
        amp = member("FlowParams.amplitude", self.amplitude, Amplitude)
        object.__setattr__(self, "amplitude", amp.value)

    @property
    def half_length(self) -> float:
        """l [µm], half the scan path length."""
        return 0.5 * self.scan_length

    @property
    def scan_speed(self) -> float:
        """U = 2 l f [µm/s], the speed of the heat spot along the path."""
        return self.scan_length * self.scan_frequency

    @property
    def half_period(self) -> float:
        """t0 = l / U [s], half the duration of one scan."""
        return 0.5 / self.scan_frequency

    @property
    def displacement_prefactor(self) -> float:
        """C = (3/2) α β ΔT0² (dimensionless), paper eq. (1)."""
        return 1.5 * self.thermal_expansion * self.thermal_viscosity * self.peak_temperature_rise**2

    def scan_count(self, duration: float) -> int:
        """Number of scans n = round(f · Δt) in a step of `duration` seconds."""
        return round(self.scan_frequency * finite_real("duration", duration, lo=0, unit="s"))

    def field_key(self) -> tuple[float, float, str]:
        """What the per-scan field's shape depends on: (l, a, amplitude).

        α, β, ΔT0 and the velocity factor only scale it.
        """
        return (self.half_length, self.heat_spot_radius, self.amplitude)
