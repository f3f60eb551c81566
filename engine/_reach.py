"""The action-at-a-distance law (paper Methods, eqs. 8–9): how far a useful path can be.

Far from the scan path a particle moves about B/r² per second, so a step of duration Δt must
come within r ≈ (v B Δt / p)^{1/2} L^{−1/2} of the nearest particle to improve the RMS
distance L by a fraction p. The paper proposes that bound to limit the sampling space.
"""

from __future__ import annotations

import math

from tvflow.core import finite_real
from tvflow.kernels import Amplitude, FlowParams


def action_prefactor(params: FlowParams) -> float:
    """B = (3/2)(1/(8 t0)) α β ΔT0² U a² ∫A² dt [µm³/s] (paper eq. 8), velocity factor excluded.

    ∫_{−t0}^{t0} A² dt is (3/4) t0 for A = cos²(π t / 2 t0) and 2 t0 for A = 1. At the
    paper's parameters (cos²) B ≈ 89.5 µm³/s.
    """
    t0 = params.half_period
    amplitude_integral = 0.75 * t0 if params.amplitude == Amplitude.COS2.value else 2.0 * t0
    return (
        1.5
        / (8.0 * t0)
        * params.thermal_expansion
        * params.thermal_viscosity
        * params.peak_temperature_rise**2
        * params.scan_speed
        * params.heat_spot_radius**2
        * amplitude_integral
    )


def path_distance_cap(
    params: FlowParams, *, duration: float, improvement: float, rms: float
) -> float:
    """r = (v B Δt / p)^{1/2} L^{−1/2} [µm] (paper eq. 9 with the velocity factor v).

    Args:
        params: the controller's flow parameters (v = params.velocity_factor).
        duration: Δt [s], the scan duration of the step.
        improvement: p, the required fractional improvement, 0 < p <= 1.
        rms: L [µm], the current RMS particle–target distance; L = 0 gives +inf.
    """
    improvement = finite_real("improvement", improvement, lo=0, lo_open=True, hi=1)
    if rms <= 0.0:
        return math.inf
    b = params.velocity_factor * action_prefactor(params)
    return math.sqrt(b * duration / improvement) / math.sqrt(rms)
