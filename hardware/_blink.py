"""The blink test: the true optical latency, from a laser command to the first frame
that shows it, measured with the camera and scanner themselves (no software clock's word).

Each blink: the laser is blanked and a few dark frames give the baseline of a small
window round where the parked spot should appear (the calibration's pixel for the park
point); after a random wait (so that the command falls at a random phase of the frames)
the spot is parked (`Scanner.park`) and frames are taken until the window's mean rises
above the baseline by `threshold` noise standard deviations. The blink's latency is the
time from the park command to the return of that frame (`snap`), on the rig clock: the
wait for the next exposure to end (0 to one frame interval), plus readout, transfer, the
driver and the beam's response. So

- the smallest latency over the blinks approaches the fixed part (readout, transfer, AOD
  and DAQ) from above, and the fixed part is at least the largest latency less one
  frame interval;
- a latency longer than a few frame intervals means buffered frames (the camera hands
  over old frames first) or a slow beam.

Park the spot on an empty part of the field (`park_point` picks the point of the camera's
view farthest from the beads, inside the calibrated field), at low power: a parked beam
heats the sample. The camera must see the spot: the simulated microscope renders it; on a
rig with an IR-blocking filter, image a reflective or fluorescent slide, or use a bead's
jump under a short scan instead (not automated here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import count, in_range, positive

__all__ = ["BlinkResult", "BlinkSettings", "blink_test", "park_point"]


@dataclass(frozen=True)
class BlinkSettings:
    """How the blink test runs.

    Attributes:
        blinks: how many times the spot is switched on (≥ 1).
        power: the parked spot's laser power fraction, in (0, 1].
        dark_frames: frames with the laser blanked before each blink (≥ 2): the baseline.
        max_frames: frames taken after a command before the blink counts as unseen.
        window_px: radius [px] of the window round the expected spot pixel.
        threshold: the spot is seen when the window's mean exceeds the dark mean by this
            many dark noise standard deviations (of the window's mean).
        seed: the random waits before the commands (0 to one frame interval).
    """

    blinks: int = 10
    power: float = 0.05
    dark_frames: int = 3
    max_frames: int = 20
    window_px: float = 8.0
    threshold: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "blinks", count(self.blinks, "blinks", minimum=1))
        power = in_range(positive(self.power, "power"), "power", 0.0, 1.0)
        object.__setattr__(self, "power", power)
        object.__setattr__(self, "dark_frames", count(self.dark_frames, "dark_frames", minimum=2))
        object.__setattr__(self, "max_frames", count(self.max_frames, "max_frames", minimum=1))
        object.__setattr__(self, "window_px", positive(self.window_px, "window_px"))
        object.__setattr__(self, "threshold", positive(self.threshold, "threshold"))
        object.__setattr__(self, "seed", count(self.seed, "seed"))


@dataclass(frozen=True, eq=False)
class BlinkResult:
    """A blink test's measurements (module docstring).

    Attributes:
        latencies: per blink, park command → return of the first frame that shows the
            spot [s] (B,), NaN where it was not seen within `max_frames`.
        frames_to_spot: per blink, frames taken after the command up to and including
            that one (B,), 0 where unseen.
        frame_interval: the median interval between frames' returns [s].
        spot_um: where the spot was parked [µm] (2,).
        spot_px: where it should appear [px] (col, row) (2,).
        contrast: the median seen spot's window mean above the dark mean, in dark noise
            standard deviations.
    """

    latencies: np.ndarray
    frames_to_spot: np.ndarray
    frame_interval: float
    spot_um: np.ndarray
    spot_px: np.ndarray
    contrast: float

    @property
    def seen(self) -> int:
        """Blinks whose spot was seen."""
        return int(np.isfinite(self.latencies).sum())

    def to_dict(self) -> dict:
        """JSON: ``blinks``, ``seen``, ``latency_ms`` (p50, min, max, values; null where
        unseen), ``frames_to_spot``, ``frame_interval_ms``, ``spot_um``, ``spot_px``,
        ``contrast_sigma``."""
        ms = 1e3 * self.latencies
        seen = ms[np.isfinite(ms)]

        def num(x) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {
            "blinks": len(ms),
            "seen": self.seen,
            "latency_ms": {
                "p50": num(np.median(seen)) if seen.size else None,
                "min": num(seen.min()) if seen.size else None,
                "max": num(seen.max()) if seen.size else None,
                "values": [num(v) for v in ms],
            },
            "frames_to_spot": [int(v) for v in self.frames_to_spot],
            "frame_interval_ms": num(1e3 * self.frame_interval),
            "spot_um": [float(v) for v in self.spot_um],
            "spot_px": [float(v) for v in self.spot_px],
            "contrast_sigma": num(self.contrast),
        }


def park_point(calibration, shape: tuple[int, int], beads_um, *, margin: float = 0.1):
    """The point of the camera's view [µm] (2,) farthest from every bead, inside the
    calibrated field: a grid over the frame of `shape` (height, width) [px], `margin`
    (a fraction of each side) kept clear of the edges. `beads_um`: (N, 2) [µm]."""
    h, w = shape
    cols = np.linspace(margin * (w - 1), (1 - margin) * (w - 1), 25)
    rows = np.linspace(margin * (h - 1), (1 - margin) * (h - 1), 25)
    px = np.stack(np.meshgrid(cols, rows), axis=-1).reshape(-1, 2)
    um = calibration.pixels_to_sample(px)
    um = um[calibration.contains(um)]
    if not len(um):
        from ._errors import FieldError

        raise FieldError("no point of the camera's view lies inside the calibrated field")
    beads = np.asarray(beads_um, dtype=np.float64).reshape(-1, 2)
    if not len(beads):
        return calibration.pixels_to_sample(np.array([[(w - 1) / 2, (h - 1) / 2]]))[0]
    gap = np.min(np.hypot(*(um[:, None, :] - beads[None]).transpose(2, 0, 1)), axis=1)
    return um[int(np.argmax(gap))]


class _Window:
    """The mean of a frame over the disk round the expected spot pixel."""

    def __init__(self, shape: tuple[int, int], centre_px, radius: float) -> None:
        rows, cols = np.indices(shape)
        self.mask = np.hypot(cols - centre_px[0], rows - centre_px[1]) <= radius
        if not self.mask.any():
            from ._errors import FieldError

            raise FieldError(f"the spot's pixel {tuple(centre_px)} is outside the frame")

    def mean(self, frame) -> float:
        return float(np.mean(frame.image[self.mask], dtype=np.float64))


def blink_test(
    camera, scanner, *, at_um=None, beads_um=None, clock, settings: BlinkSettings | None = None
):
    """Run the blink test (module docstring); the laser is blanked at the end.

    Args:
        camera: a started `Camera`.
        scanner: its `Scanner`, with the calibration (drive and camera maps) set.
        at_um: where to park the spot [µm] (2,); None: `park_point` of the view, away
            from `beads_um` [µm] (N, 2) (None: no beads).
        clock: the rig clock: ``now()`` [s] and ``sleep_until(t)`` (a `RigPlant`, or the
            simulated microscope's clock).
        settings: `BlinkSettings`.

    Returns:
        The `BlinkResult`.
    """
    s = settings or BlinkSettings()
    cal = scanner.calibration
    rng = np.random.default_rng(s.seed)
    scanner.blank()
    returns: list[float] = []
    first = camera.snap()
    returns.append(clock.now())
    if at_um is None:
        beads = np.zeros((0, 2)) if beads_um is None else beads_um
        at_um = park_point(cal, first.shape, beads)
    spot = np.asarray(at_um, dtype=np.float64).reshape(2)
    drive = cal.to_drive(spot[None])[0]
    spot_px = cal.sample_to_pixels(spot[None])[0]
    window = _Window(first.shape, spot_px, s.window_px)
    latencies = np.full(s.blinks, math.nan)
    frames = np.zeros(s.blinks, dtype=np.int64)
    contrast: list[float] = []
    try:
        for b in range(s.blinks):
            dark = []
            for _ in range(s.dark_frames):
                dark.append(window.mean(camera.snap()))
                returns.append(clock.now())
            base = float(np.mean(dark))
            noise = max(float(np.std(dark, ddof=1)), 1.0)  # ≥ 1 ADU: rounding
            interval = float(np.median(np.diff(returns))) if len(returns) > 1 else 0.0
            clock.sleep_until(clock.now() + rng.uniform(0.0, interval))
            t_cmd = clock.now()
            scanner.park(drive, power=s.power)
            for k in range(1, s.max_frames + 1):
                level = window.mean(camera.snap())
                returns.append(clock.now())
                if level > base + s.threshold * noise:
                    latencies[b], frames[b] = returns[-1] - t_cmd, k
                    contrast.append((level - base) / noise)
                    break
            scanner.blank()
            for _ in range(s.max_frames):  # dark again (a buffered camera lags)
                level = window.mean(camera.snap())
                returns.append(clock.now())
                if level <= base + s.threshold * noise:
                    break
    finally:
        scanner.blank()
    return BlinkResult(
        latencies=latencies,
        frames_to_spot=frames,
        frame_interval=float(np.median(np.diff(returns))) if len(returns) > 1 else math.nan,
        spot_um=spot,
        spot_px=np.asarray(spot_px, dtype=np.float64),
        contrast=float(np.median(contrast)) if contrast else math.nan,
    )
