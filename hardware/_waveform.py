"""Waveform compiler: a `ScanProgram` plus a `Calibration` -> hardware-timed AO samples.

One scan period (1/f) is P = sample_rate / f samples, P an integer, generated over and
over (regeneration) for the program's duration. Sample k of a period, k = 0 … P−1:

    sweep    k < S = P − F:  s_k = (k + ½)/S,  τ_k = l (2 s_k − 1)   (−l < τ_k < l)
             position c + τ_k u  (u = (cos θ, sin θ)),  amplitude = power · A(τ_k) · V_full
             A(τ) = cos²(π τ / 2l)   ("cos2", zero at both ends)   or 1 ("constant")
    fly-back k >= S (F samples): position c − l u (back at the start), amplitude 0

Each sample holds its value for 1/sample_rate, so s_k is the midpoint of its hold: the
spot moves at U = 2 l f · P/S (F/P of each period is the blanked fly-back; an AOD jumps
back in microseconds, so F = 2 of 250 samples costs < 1 %). Positions map to drive volts
through the calibration and are clamped to its safe field; the amplitude is clamped to
[0, V_full].

The default sample rate, 500 kS/s per channel (3 channels: 1.5 MS/s aggregate), gives
250 samples per scan at the paper's 2 kHz: an 0.06 µm step along a 15.54 µm path, which
is far below the 4 µm heat-spot radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.kernels import Amplitude

from ._calibration import Calibration
from ._errors import HardwareValueError
from ._program import ScanProgram
from ._validate import count, positive

DEFAULT_SAMPLE_RATE = 500_000.0
"""AO update rate per channel [samples/s]."""

DEFAULT_FLYBACK_SAMPLES = 2
"""Blanked samples at the end of every scan period."""


class Channel:
    """Row indices of `Waveform.samples`."""

    X = 0
    Y = 1
    AMPLITUDE = 2


@dataclass(frozen=True, eq=False)
class Waveform:
    """AO samples for one scan period, to be regenerated `scan_count` times.

    Attributes:
        samples: drive [V], shape (3, samples_per_scan): rows X, Y, amplitude
            (channel-major, the layout `nidaqmx` `Task.write` takes).
        sample_rate: update rate per channel [samples/s].
        scan_count: how many periods the program lasts, round(f · Δt).
        flyback_samples: F, the blanked samples at the end of each period.
        clamped_samples: how many X/Y values the safe field clamped (0 for a program the
            scanner accepted).
    """

    samples: np.ndarray
    sample_rate: float
    scan_count: int
    flyback_samples: int
    clamped_samples: int = 0

    @property
    def samples_per_scan(self) -> int:
        """P [samples]."""
        return self.samples.shape[1]

    @property
    def scan_frequency(self) -> float:
        """f = sample_rate / P [Hz]."""
        return self.sample_rate / self.samples_per_scan

    @property
    def duration(self) -> float:
        """scan_count / f [s]."""
        return self.scan_count / self.scan_frequency

    @property
    def x(self) -> np.ndarray:
        return self.samples[Channel.X]

    @property
    def y(self) -> np.ndarray:
        return self.samples[Channel.Y]

    @property
    def amplitude(self) -> np.ndarray:
        return self.samples[Channel.AMPLITUDE]

    def tiled(self, periods: int) -> np.ndarray:
        """`periods` consecutive periods, shape (3, periods · P)."""
        return np.tile(self.samples, (1, count(periods, "periods", minimum=1)))


def samples_per_scan(sample_rate: float, scan_frequency: float) -> int:
    """P = sample_rate / f, which must be an integer (within 1e-9 relative)."""
    p = sample_rate / scan_frequency
    n = round(p)
    if n < 4 or abs(p - n) > 1e-9 * p:
        raise HardwareValueError(
            f"sample_rate {sample_rate:g} S/s / scan_frequency {scan_frequency:g} Hz = {p:g} "
            "must be an integer >= 4 samples per scan"
        )
    return n


def profile(amplitude: str, tau: np.ndarray, half_length: float) -> np.ndarray:
    """A(τ) at positions τ [µm] along a path of half length l [µm]."""
    if Amplitude(amplitude) is Amplitude.COS2:
        return np.cos(0.5 * math.pi * tau / half_length) ** 2
    return np.ones_like(tau)


def sweep_positions(
    program: ScanProgram, samples: int, flyback: int
) -> tuple[np.ndarray, np.ndarray]:
    """(τ (P,) [µm], lit (P,) bool) for one period: the sweep, then the fly-back at −l."""
    s = samples - flyback
    l = 0.5 * program.length
    k = np.arange(samples)
    tau = np.where(k < s, l * (2.0 * (k + 0.5) / s - 1.0), -l)
    return tau, k < s


def compile_waveform(
    program: ScanProgram,
    calibration: Calibration,
    *,
    sample_rate: float = DEFAULT_SAMPLE_RATE,
    flyback_samples: int = DEFAULT_FLYBACK_SAMPLES,
    amplitude_full_scale: float = 1.0,
) -> Waveform:
    """Compile one scan period of `program` (see the module docstring for the samples).

    Args:
        program: the scan, in sample µm.
        calibration: µm -> V map and safe field (drive values are clamped to it).
        sample_rate: AO update rate per channel [S/s]; sample_rate / f must be an integer.
        flyback_samples: F >= 1 blanked samples per period, F <= P/4.
        amplitude_full_scale: amplitude drive at power 1 and A = 1 [V].
    """
    if not isinstance(program, ScanProgram):
        raise HardwareValueError(f"program must be a ScanProgram, got {type(program).__name__}")
    if not isinstance(calibration, Calibration):
        raise HardwareValueError(
            f"calibration must be a Calibration, got {type(calibration).__name__}"
        )
    rate = positive(sample_rate, "sample_rate")
    full = positive(amplitude_full_scale, "amplitude_full_scale")
    p = samples_per_scan(rate, program.scan_frequency)
    name = f"flyback_samples (P = {p} samples per scan, at most P/4)"
    f = count(flyback_samples, name, minimum=1, maximum=p // 4)
    tau, lit = sweep_positions(program, p, f)
    um = np.asarray(program.centre) + tau[:, None] * program.direction
    drive = calibration.to_drive(um)
    lo, hi = np.array(calibration.drive_low), np.array(calibration.drive_high)
    clamped = np.clip(drive, lo, hi)
    n_clamped = int(np.count_nonzero(clamped != drive))
    amp = np.where(
        lit, program.power * full * profile(program.amplitude, tau, 0.5 * program.length), 0.0
    )
    samples = np.ascontiguousarray(np.vstack([clamped.T, np.clip(amp, 0.0, full)[None]]))
    samples.setflags(write=False)
    return Waveform(samples, rate, program.scan_count, f, n_clamped)
