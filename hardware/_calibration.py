"""Calibration: camera px ↔ sample µm ↔ AOD drive V, as affine maps, and the safe field.

Frames:
    camera  pixel coordinates (column, row) [px], pixel centres at integers.
    sample  the lab frame the flow model and targets use [µm].
    drive   the AOD drive signals (x, y) [V].

The safe field is the rectangle [drive_low, drive_high] in drive space that the
calibration grid covered; a scan program whose sweep leaves it is refused. Because the
maps are affine, a segment lies in the field iff both its ends do.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ._errors import FieldError, HardwareValueError, ScannerCalibrationError
from ._validate import in_range, pair, positive
from ._validate import points as as_points

FORMAT = "tvflow-calibration"
VERSION = 1


def _matrix(value, name: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise HardwareValueError(f"{name} must be a 2x3 matrix of numbers, got {value!r}") from None
    if m.shape != (2, 3) or not np.isfinite(m).all():
        raise HardwareValueError(f"{name} must be a finite 2x3 matrix, got {value!r}")
    if abs(np.linalg.det(m[:, :2])) < 1e-300:
        raise HardwareValueError(f"{name} is singular: {m.tolist()}")
    return (tuple(m[0].tolist()), tuple(m[1].tolist()))  # type: ignore[return-value]


@dataclass(frozen=True)
class Affine2D:
    """y = A x + b, stored as the 2x3 matrix [A | b] (row-major tuples)."""

    matrix: Any
    """[[a, b, tx], [c, d, ty]]: any 2x3 array-like; stored as a tuple of two 3-tuples."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "matrix", _matrix(self.matrix, "Affine2D.matrix"))

    @property
    def array(self) -> np.ndarray:
        """[A | b], shape (2, 3)."""
        return np.array(self.matrix)

    def apply(self, points) -> np.ndarray:
        """Map points, shape (M, 2) -> (M, 2); a single (2,) point maps to (2,)."""
        p = np.asarray(points, dtype=np.float64)
        single = p.ndim == 1
        p = as_points(p.reshape(1, 2) if single else p, "points")
        m = self.array
        out = p @ m[:, :2].T + m[:, 2]
        return out[0] if single else out

    def inverse(self) -> Affine2D:
        m = self.array
        a_inv = np.linalg.inv(m[:, :2])
        return Affine2D(np.hstack([a_inv, -(a_inv @ m[:, 2])[:, None]]))

    def then(self, other: Affine2D) -> Affine2D:
        """The map `other ∘ self` (first self, then other)."""
        a, b = self.array, other.array
        return Affine2D(np.hstack([b[:, :2] @ a[:, :2], (b[:, :2] @ a[:, 2] + b[:, 2])[:, None]]))

    @property
    def scale(self) -> float:
        """Mean linear scale sqrt(|det A|) (e.g. µm per px)."""
        return math.sqrt(abs(np.linalg.det(self.array[:, :2])))

    @classmethod
    def identity(cls) -> Affine2D:
        return cls(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)))

    @classmethod
    def similarity(
        cls, scale: float, angle: float = 0.0, offset=(0.0, 0.0), *, flip_y: bool = False
    ) -> Affine2D:
        """y = scale · R(angle) · diag(1, ±1) · x + offset."""
        c, s = math.cos(angle), math.sin(angle)
        fy = -1.0 if flip_y else 1.0
        return cls(
            (
                (scale * c, -scale * s * fy, float(offset[0])),
                (scale * s, scale * c * fy, float(offset[1])),
            )
        )


@dataclass(frozen=True)
class AffineFit:
    """An affine fit of dst ≈ T(src) and how well it fits, in dst units."""

    transform: Affine2D
    rms_residual: float
    max_residual: float
    point_count: int
    inlier_count: int


def fit_affine(src, dst, *, outlier_threshold: float | None = None) -> AffineFit:
    """Fit dst ≈ A src + b with `cv2.estimateAffine2D`.

    Args:
        src, dst: corresponding points, shape (M, 2), M >= 3 and not all collinear.
        outlier_threshold: RANSAC reprojection threshold in dst units, to drop
            mis-detected points; None (a clean grid) keeps every point.

    cv2's estimate (LMEDS or RANSAC, refined by Levenberg–Marquardt) is polished by least
    squares over the inliers, so the result does not depend on cv2's random sampling.

    Residuals are computed over the inliers.
    """
    import cv2

    s = as_points(src, "src")
    d = as_points(dst, "dst")
    if len(s) != len(d):
        raise HardwareValueError(f"src and dst differ in length: {len(s)} vs {len(d)}")
    if len(s) < 3:
        raise ScannerCalibrationError(f"an affine fit needs >= 3 points, got {len(s)}")
    centred = s - s.mean(axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-9 * max(1.0, np.abs(centred).max())) < 2:
        raise ScannerCalibrationError("calibration points are collinear: cannot fit an affine map")
    if outlier_threshold is None:
        method, threshold = cv2.LMEDS, 3.0  # LMEDS ignores the threshold
    else:
        method, threshold = cv2.RANSAC, positive(outlier_threshold, "outlier_threshold")
    m, mask = cv2.estimateAffine2D(
        s,
        d,
        method=method,
        ransacReprojThreshold=threshold,
        maxIters=4000,
        confidence=0.999,
        refineIters=20,
    )
    if m is None:
        raise ScannerCalibrationError("cv2.estimateAffine2D found no affine map for these points")
    inliers = mask.ravel().astype(bool)
    if outlier_threshold is None:
        inliers[:] = True  # a clean grid: every point counts
    if inliers.sum() >= 3:
        # Polish by least squares on [x, y, 1] over the inliers (deterministic).
        design = np.hstack([s[inliers], np.ones((int(inliers.sum()), 1))])
        sol, *_ = np.linalg.lstsq(design, d[inliers], rcond=None)
        m = sol.T
    try:
        t = Affine2D(m)
    except HardwareValueError as exc:
        raise ScannerCalibrationError(f"the fitted map is degenerate: {exc}") from None
    r = np.linalg.norm(t.apply(s[inliers]) - d[inliers], axis=1)
    return AffineFit(t, float(np.sqrt(np.mean(r**2))), float(r.max()), len(s), int(inliers.sum()))


@dataclass(frozen=True)
class Calibration:
    """The rig's coordinate maps and safe field.

    Attributes:
        camera_to_sample: px -> µm.
        sample_to_drive: µm -> V.
        drive_low, drive_high: the safe field in drive space [V], (x, y) each.
        camera_residual_um: RMS residual of the camera fit [µm].
        drive_residual_um: RMS residual of the drive fit, in sample space [µm].
    """

    camera_to_sample: Affine2D
    sample_to_drive: Affine2D
    drive_low: tuple[float, float]
    drive_high: tuple[float, float]
    camera_residual_um: float = 0.0
    drive_residual_um: float = 0.0

    def __post_init__(self) -> None:
        for name in ("camera_to_sample", "sample_to_drive"):
            if not isinstance(getattr(self, name), Affine2D):
                raise HardwareValueError(f"Calibration.{name} must be an Affine2D")
        lo = pair(self.drive_low, "Calibration.drive_low")
        hi = pair(self.drive_high, "Calibration.drive_high")
        if not (lo[0] < hi[0] and lo[1] < hi[1]):
            raise HardwareValueError(f"Calibration safe field is empty: low {lo} V, high {hi} V")
        object.__setattr__(self, "drive_low", lo)
        object.__setattr__(self, "drive_high", hi)
        for name in ("camera_residual_um", "drive_residual_um"):
            v = in_range(getattr(self, name), f"Calibration.{name}", 0.0, math.inf)
            object.__setattr__(self, name, v)

    # -- maps ------------------------------------------------------------------------
    def pixels_to_sample(self, px) -> np.ndarray:
        """Camera px (M, 2) -> sample µm (M, 2)."""
        return self.camera_to_sample.apply(px)

    def sample_to_pixels(self, um) -> np.ndarray:
        """Sample µm (M, 2) -> camera px (M, 2)."""
        return self.camera_to_sample.inverse().apply(um)

    def to_drive(self, um) -> np.ndarray:
        """Sample µm (M, 2) -> drive V (M, 2)."""
        return self.sample_to_drive.apply(um)

    def from_drive(self, volts) -> np.ndarray:
        """Drive V (M, 2) -> sample µm (M, 2)."""
        return self.sample_to_drive.inverse().apply(volts)

    # -- safe field ------------------------------------------------------------------
    def contains(self, um, *, tolerance: float = 1e-9) -> np.ndarray:
        """Whether sample points (M, 2) [µm] lie in the safe field, shape (M,) bool."""
        v = self.to_drive(as_points(um, "points"))
        lo, hi = np.array(self.drive_low), np.array(self.drive_high)
        return np.all((v >= lo - tolerance) & (v <= hi + tolerance), axis=1)

    def check_program(self, program) -> None:
        """Raise `FieldError` if either end of the program's sweep leaves the safe field."""
        ends = program.endpoints
        inside = self.contains(ends)
        for which, ok, p in zip(("start", "end"), inside, ends, strict=True):
            if not ok:
                v = self.to_drive(p)
                raise FieldError(
                    f"scan {which} ({p[0]:.3f}, {p[1]:.3f}) µm maps to drive "
                    f"({v[0]:.4f}, {v[1]:.4f}) V, outside the safe field "
                    f"{self.drive_low}..{self.drive_high} V"
                )

    def field_corners(self) -> np.ndarray:
        """The safe field's corners in sample µm, shape (4, 2), counter-clockwise in drive."""
        (x0, y0), (x1, y1) = self.drive_low, self.drive_high
        return self.from_drive(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))

    # -- files -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self)
        d["camera_to_sample"] = [list(r) for r in self.camera_to_sample.matrix]
        d["sample_to_drive"] = [list(r) for r in self.sample_to_drive.matrix]
        d["drive_low"], d["drive_high"] = list(self.drive_low), list(self.drive_high)
        return {"format": FORMAT, "version": VERSION, **d}

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ScannerCalibrationError(
                f"not a {FORMAT} file (format = {data.get('format')!r})"
                if isinstance(data, dict)
                else f"not a {FORMAT} object"
            )
        if data.get("version") != VERSION:
            raise ScannerCalibrationError(
                f"calibration version {data.get('version')!r} is not {VERSION}"
            )
        known = {
            "camera_to_sample",
            "sample_to_drive",
            "drive_low",
            "drive_high",
            "camera_residual_um",
            "drive_residual_um",
        }
        unknown = set(data) - known - {"format", "version"}
        if unknown:
            raise ScannerCalibrationError(f"unknown calibration field(s): {sorted(unknown)}")
        missing = {"camera_to_sample", "sample_to_drive", "drive_low", "drive_high"} - set(data)
        if missing:
            raise ScannerCalibrationError(f"calibration lacks field(s): {sorted(missing)}")
        try:
            return cls(
                camera_to_sample=Affine2D(data["camera_to_sample"]),
                sample_to_drive=Affine2D(data["sample_to_drive"]),
                drive_low=tuple(data["drive_low"]),
                drive_high=tuple(data["drive_high"]),
                camera_residual_um=data.get("camera_residual_um", 0.0),
                drive_residual_um=data.get("drive_residual_um", 0.0),
            )
        except (HardwareValueError, TypeError) as exc:
            raise ScannerCalibrationError(f"bad calibration: {exc}") from None

    def save(self, path: str | os.PathLike) -> None:
        """Write JSON (floats round-trip exactly)."""
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(self.to_dict(), fh, indent=2)
            fh.write("\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        try:
            with open(path, encoding="utf-8") as fh:
                data = json.load(fh)
        except json.JSONDecodeError as exc:
            raise ScannerCalibrationError(f"{path}: not valid JSON: {exc}") from None
        return cls.from_dict(data)
