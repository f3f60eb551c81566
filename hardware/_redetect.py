"""Detection again, on recorded frames (`tvflow replay --frames`): tvflow's detector or
trackpy's, compared with the positions the run recorded.

trackpy (Crocker & Grier) reports (x, y) = (column, row) in px, with pixel centres at
integers, as tvflow's detector does; its columns are converted here by name (``x`` →
column, ``y`` → row), and px go to µm through the frame's own calibration affine.
"""

from __future__ import annotations

import enum
import math
import time
import warnings
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ._calibration import Affine2D
from ._detect import DetectionSettings, Detector
from ._errors import DriverError
from ._validate import positive


class DetectorKind(str, enum.Enum):
    """Which detector finds the beads again."""

    TVFLOW = "tvflow"
    """tvflow's own detector (`Detector`), as the run used."""
    TRACKPY = "trackpy"
    """trackpy's locate (`tvflow[trackpy]`), an independent peer."""


def import_trackpy():
    """The `trackpy` module, or `DriverError` naming the extra to install."""
    try:
        import trackpy
    except ImportError as exc:
        raise DriverError(
            f"--detector trackpy needs trackpy: pip install 'tvflow[trackpy]' ({exc})"
        ) from None
    trackpy.quiet()
    return trackpy


def trackpy_pixels(image: np.ndarray, *, bead_px: float, count: int | None = None) -> np.ndarray:
    """Bead centres by `trackpy.locate`, as (column, row) px (M, 2), brightest first.

    Args:
        image: a frame (H, W).
        bead_px: the bead diameter [px]; trackpy's feature diameter is the next odd
            integer above 1.2 × it.
        count: keep at most this many features (by integrated brightness, ``mass``).
    """
    tp = import_trackpy()
    diameter = math.ceil(1.2 * bead_px) | 1
    with warnings.catch_warnings():
        # trackpy 0.7 calls pandas APIs that pandas 3 deprecates (inplace=...)
        warnings.simplefilter("ignore", DeprecationWarning)
        found = tp.locate(np.asarray(image, dtype=np.float64), diameter, separation=diameter * 0.6)
    if len(found) == 0:
        return np.zeros((0, 2))
    found = found.sort_values("mass", ascending=False)
    if count is not None:
        found = found.head(count)
    # trackpy: x = column, y = row, pixel centres at integers (as tvflow's detector)
    return found[["x", "y"]].to_numpy(dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Redetection:
    """Positions found again on recorded frames, against the recorded ones.

    Attributes:
        detector: "tvflow" or "trackpy".
        frames: frames compared (K).
        positions: the re-detected position paired with each recorded bead [µm], (K, N, 2),
            NaN where it was not found within `gate`.
        error: distance to the recorded position [µm], (K, N), NaN where not compared.
        compared: recorded beads compared (fresh in the recording), (K, N) bool.
        ms_per_frame: detection time per frame [ms].
    """

    detector: str
    frames: int
    positions: np.ndarray
    error: np.ndarray
    compared: np.ndarray
    ms_per_frame: float

    @property
    def missing(self) -> int:
        """Recorded (fresh) beads with no re-detection within the gate."""
        return int(np.count_nonzero(self.compared & ~np.isfinite(self.error)))

    @property
    def rms_um(self) -> float:
        """RMS distance re-detected → recorded over the beads found [µm] (NaN: none)."""
        e = self.error[self.compared & np.isfinite(self.error)]
        return float(np.sqrt(np.mean(e**2))) if e.size else math.nan

    def to_dict(self) -> dict:
        """``redetect_rms_um``, ``redetect_missing``, ``redetect_frames``,
        ``redetect_detector``, ``redetect_ms_per_frame`` (non-finite as None)."""
        rms = self.rms_um
        return {
            "redetect_detector": self.detector,
            "redetect_frames": int(self.frames),
            "redetect_rms_um": rms if math.isfinite(rms) else None,
            "redetect_missing": self.missing,
            "redetect_ms_per_frame": self.ms_per_frame,
        }


def _pair(reference: np.ndarray, found: np.ndarray, gate: float) -> np.ndarray:
    """For each reference point, the found point paired with it (optimal assignment,
    within `gate` µm), NaN where none: (N, 2)."""
    from scipy.optimize import linear_sum_assignment

    out = np.full(reference.shape, np.nan)
    ok = np.isfinite(reference).all(axis=1)
    if not len(found) or not ok.any():
        return out
    ref = reference[ok]
    d = np.linalg.norm(ref[:, None, :] - found[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(d)
    near = d[rows, cols] <= gate
    paired = np.full(ref.shape, np.nan)
    paired[rows[near]] = found[cols[near]]
    out[ok] = paired
    return out


def redetect(
    frames: Iterable[tuple[np.ndarray, np.ndarray]],
    reference,
    fresh=None,
    *,
    detector: DetectorKind | str = DetectorKind.TVFLOW,
    settings: DetectionSettings | None = None,
    gate: float = 1.5,
) -> Redetection:
    """Detect the beads again on recorded frames and pair them with the recorded positions.

    Args:
        frames: (image (H, W) uint16, pixel → µm affine (2, 3)) per frame, K of them.
        reference: the recorded (tracked) positions of each frame [µm], (K, N, 2).
        fresh: which recorded beads were detected in their frame (K, N) bool; stale ones
            (a last known position) are not compared. None: all.
        detector: `DetectorKind` (trackpy needs the `trackpy` extra).
        settings: tvflow's `DetectionSettings` (its bead diameter sizes trackpy's too).
        gate: a re-detection farther than this from the recorded position [µm] counts as
            missing.
    """
    kind = DetectorKind(detector)
    s = settings or DetectionSettings()
    gate = positive(gate, "gate")
    ref = np.asarray(reference, dtype=np.float64)
    k, n = ref.shape[0], ref.shape[1]
    use = np.ones((k, n), dtype=bool) if fresh is None else np.asarray(fresh, dtype=bool)
    positions = np.full((k, n, 2), np.nan)
    spent = 0.0
    done = 0
    for j, (image, affine_arr) in enumerate(frames):
        if j >= k:
            break
        affine = Affine2D(np.asarray(affine_arr, dtype=np.float64))
        t0 = time.perf_counter()
        if kind is DetectorKind.TVFLOW:
            found = Detector(affine, settings=s, expected_count=n).detect(image).positions
        else:
            px = trackpy_pixels(image, bead_px=s.bead_diameter / affine.scale, count=n)
            found = affine.apply(px) if len(px) else px
        spent += time.perf_counter() - t0
        positions[j] = _pair(ref[j], found, gate)
        done += 1
    positions, ref, use = positions[:done], ref[:done], use[:done]
    error = np.linalg.norm(positions - ref, axis=2)
    compared = use & np.isfinite(ref).all(axis=2)
    error = np.where(compared, error, np.nan)
    return Redetection(
        detector=kind.value,
        frames=done,
        positions=positions,
        error=error,
        compared=compared,
        ms_per_frame=1e3 * spent / max(done, 1),
    )
