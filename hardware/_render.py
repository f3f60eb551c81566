"""Rendering what the simulated camera sees: blurred bead disks, a laser spot, and noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import at_least, count, positive


@dataclass(frozen=True)
class SimCameraSettings:
    """How the simulated camera images the sample.

    Signals are in photo-electrons per pixel for a 10 ms exposure and scale linearly with
    the exposure. Beads are bright disks (fluorescent or dark-field beads).

    Attributes:
        shape: (height, width) [px].
        pixel_size: sample size of one pixel [µm] (used by the default camera map).
        bead_diameter: [µm] (3 µm polystyrene beads).
        blur: PSF standard deviation [µm]; a disk of radius R renders as
            ½ erfc((r − R) / (√2 · blur)).
        background: uniform background [e⁻/px].
        bead_signal: bead plateau above background [e⁻/px].
        spot_sigma: laser spot (parked beam) standard deviation [µm].
        spot_signal: parked spot peak at power 1 [e⁻/px].
        read_noise: [e⁻ rms].
        gain: [ADU/e⁻].
        offset: dark level [ADU].
        exact_shot_noise: draw Poisson shot noise at every pixel. False (default) draws
            it exactly only where fewer than 30 e⁻ are expected, and as N(λ, λ) elsewhere
            (same mean and variance; 8× faster on a 1024² frame).
        motion_samples: positions sampled over an exposure while a scan runs: the frame
            integrates the beads' motion (motion blur); 1 renders the end positions only.
    """

    shape: tuple[int, int] = (1024, 1024)
    pixel_size: float = 0.162
    bead_diameter: float = 3.0
    blur: float = 0.3
    background: float = 100.0
    bead_signal: float = 1000.0
    spot_sigma: float = 0.6
    spot_signal: float = 40000.0
    read_noise: float = 1.5
    gain: float = 1.0
    offset: float = 100.0
    exact_shot_noise: bool = False
    motion_samples: int = 8

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "motion_samples", count(self.motion_samples, "motion_samples", minimum=1)
        )
        h, w = self.shape
        object.__setattr__(
            self, "shape", (count(h, "shape[0]", minimum=8), count(w, "shape[1]", minimum=8))
        )
        for name in ("pixel_size", "bead_diameter", "blur", "spot_sigma", "gain"):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        for name in ("background", "bead_signal", "spot_signal", "read_noise", "offset"):
            object.__setattr__(self, name, at_least(getattr(self, name), name, 0.0))


def expected_electrons(
    settings: SimCameraSettings,
    beads_px: np.ndarray,
    px_per_um: float,
    *,
    exposure: float,
    spot_px: np.ndarray | None = None,
    spot_power: float = 0.0,
) -> np.ndarray:
    """Noise-free image [e⁻/px], float64 (H, W), pixel centres at integer (col, row).

    Args:
        beads_px: bead centres (col, row) [px], shape (M, 2); or (M, K, 2), each bead at K
            times evenly spread over the exposure, each holding 1/K of it (motion blur).
        px_per_um: camera scale [px/µm].
        exposure: [s]; signals scale as exposure / 10 ms.
        spot_px: parked laser spot (col, row) [px], or None.
        spot_power: laser power fraction of the spot.
    """
    from scipy.special import erfc

    h, w = settings.shape
    k = exposure / 0.01
    img = np.full((h, w), settings.background * k)
    radius = 0.5 * settings.bead_diameter * px_per_um
    blur = settings.blur * px_per_um
    reach = radius + 5.0 * blur + 2.0
    beads = np.asarray(beads_px, dtype=np.float64)
    beads = beads.reshape(-1, 1, 2) if beads.ndim < 3 else beads
    share = settings.bead_signal * k / max(1, beads.shape[1])
    for track in beads:
        lo, hi = track.min(axis=0) - reach, track.max(axis=0) + reach
        c0, c1 = max(0, math.floor(lo[0])), min(w, math.ceil(hi[0]) + 1)
        r0, r1 = max(0, math.floor(lo[1])), min(h, math.ceil(hi[1]) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        for cx, cy in track:
            r = np.hypot(np.arange(c0, c1)[None, :] - cx, np.arange(r0, r1)[:, None] - cy)
            img[r0:r1, c0:c1] += share * 0.5 * erfc((r - radius) / (math.sqrt(2.0) * blur))
    if spot_px is not None and spot_power > 0:
        sx, sy = (float(v) for v in np.reshape(spot_px, 2))
        sig = settings.spot_sigma * px_per_um
        reach = 6.0 * sig + 2.0
        c0, c1 = max(0, math.floor(sx - reach)), min(w, math.ceil(sx + reach) + 1)
        r0, r1 = max(0, math.floor(sy - reach)), min(h, math.ceil(sy + reach) + 1)
        if c0 < c1 and r0 < r1:
            xx = np.arange(c0, c1) - sx
            yy = np.arange(r0, r1) - sy
            img[r0:r1, c0:c1] += (
                spot_power
                * settings.spot_signal
                * k
                * np.exp(-(xx[None, :] ** 2 + yy[:, None] ** 2) / (2.0 * sig * sig))
            )
    return img


def add_noise(
    settings: SimCameraSettings, electrons: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Shot noise (Poisson), read noise (Gaussian), gain and offset -> uint16 [ADU]."""
    if settings.exact_shot_noise:
        e = rng.poisson(electrons).astype(np.float64)
        e += rng.normal(0.0, settings.read_noise, size=e.shape) if settings.read_noise else 0.0
    else:
        # Shot and read noise in one Gaussian draw where λ >= 30 e⁻ ...
        e = electrons + np.sqrt(electrons + settings.read_noise**2) * rng.standard_normal(
            electrons.shape
        )
        low = electrons < 30.0
        if low.any():  # ... and exactly where Poisson's skew matters.
            e[low] = rng.poisson(electrons[low]) + (
                rng.normal(0.0, settings.read_noise, size=int(low.sum()))
                if settings.read_noise
                else 0.0
            )
    adu = np.rint(settings.offset + settings.gain * e)
    return np.clip(adu, 0, 65535).astype(np.uint16)
