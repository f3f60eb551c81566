"""Bead detection with OpenCV: background, a matched pre-filter, peaks, centroids.

Steps, on a uint16 frame:
    1. background: morphological opening (a disk wider than a bead) on a 4× downsampled
       image, smoothed and upsampled; the residual's median is then removed;
    2. `Prefilter.MATCHED` (the default): the residual is low-passed by a Gaussian of half a
       bead radius (a stand-in for the bead's disk as a matched filter), mask = filtered >
       k σ of the filtered noise; beads are the filtered image's local maxima, each
       refined by a masked centroid of the residual, touching neighbours' model disks
       subtracted (`tvflow.hardware._localize`). Holds at a plateau of 30 e⁻/px over
       100 e⁻ of background and on touching beads;
    3. `Prefilter.NONE` (the detector before low-light work): mask = residual > k σ of the
       residual's noise; each connected component's centroid (dilated by `dilate` px),
       weighted by the residual; merged components split by k-means;
    4. components smaller than a fraction of a bead's area are noise; positions px -> µm
       by the camera calibration.

Pixel coordinates are (column, row) with pixel centres at integers.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass

import numpy as np
from tvflow.core import member

from ._calibration import Affine2D, Calibration
from ._errors import HardwareValueError
from ._localize import find_peaks, matched_filter, refine, split_overlapping
from ._validate import at_least, count, positive


class Prefilter(str, enum.Enum):
    """How the residual is filtered before it is thresholded."""

    MATCHED = "matched"
    """Gaussian low-pass matched to the bead's disk, peaks and masked centroids."""
    NONE = "none"
    """Threshold the unfiltered residual; components' weighted centroids."""


@dataclass(frozen=True)
class DetectionSettings:
    """Detector parameters.

    Attributes:
        bead_diameter: expected bead diameter [µm].
        threshold: mask threshold, in noise standard deviations above the background (of
            the filtered image with `Prefilter.MATCHED`).
        min_area_fraction: components below this fraction of one bead's disk area are noise.
        merge_area_factor: components above this multiple of one bead's area are merged beads.
        split_merged: split a merged component into round(area / bead area) centroids
            (k-means on its pixels) instead of reporting one.
        dilate: pixels added around each component before centroiding [px].
        background_factor: background disk diameter / bead diameter (> 1).
        prefilter: `Prefilter` (or its value).
        psf_sigma: the optics' blur σ [µm], for touching neighbours' model disks.
    """

    bead_diameter: float = 3.0
    threshold: float = 6.0
    min_area_fraction: float = 0.25
    merge_area_factor: float = 1.6
    split_merged: bool = True
    dilate: int = 2
    background_factor: float = 2.0
    prefilter: Prefilter = Prefilter.MATCHED
    psf_sigma: float = 0.3

    def __post_init__(self) -> None:
        prefilter = member("prefilter", self.prefilter, Prefilter, error=HardwareValueError)
        object.__setattr__(self, "prefilter", prefilter)
        object.__setattr__(self, "psf_sigma", positive(self.psf_sigma, "psf_sigma"))
        for name in ("bead_diameter", "threshold", "min_area_fraction", "merge_area_factor"):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        object.__setattr__(self, "dilate", count(self.dilate, "dilate"))
        f = at_least(self.background_factor, "background_factor", 1.0, strict=True)
        object.__setattr__(self, "background_factor", f)


@dataclass(frozen=True, eq=False)
class Detection:
    """What one frame shows.

    Attributes:
        positions: bead centres [µm], shape (M, 2), sample frame.
        pixels: the same in camera px (column, row), shape (M, 2).
        areas: mask area of the component each came from [px], shape (M,).
        merged: True where the position comes from a component holding several beads.
        clipped: True where the component touches the image edge (centroid biased).
        warnings: human-readable problems: missing, merged, clipped beads.
        expected_count: how many beads the caller expected, or None.
        noise: background noise σ [ADU].
        elapsed_ms: detection time [ms].
    """

    positions: np.ndarray
    pixels: np.ndarray
    areas: np.ndarray
    merged: np.ndarray
    clipped: np.ndarray
    warnings: tuple[str, ...]
    expected_count: int | None
    noise: float
    elapsed_ms: float

    @property
    def count(self) -> int:
        """M, the number of positions reported."""
        return len(self.positions)

    @property
    def missing(self) -> int:
        """Expected beads not found (0 when no count was expected)."""
        return 0 if self.expected_count is None else max(0, self.expected_count - self.count)

    @property
    def ok(self) -> bool:
        """No warnings."""
        return not self.warnings


def _as_affine(calibration) -> Affine2D:
    if calibration is None:
        return Affine2D.identity()
    if isinstance(calibration, Calibration):
        return calibration.camera_to_sample
    if isinstance(calibration, Affine2D):
        return calibration
    raise HardwareValueError(
        f"calibration must be a Calibration, an Affine2D or None, got {type(calibration).__name__}"
    )


def background(image: np.ndarray, disk_px: float) -> np.ndarray:
    """Smooth background under bright features narrower than `disk_px` [px], float32."""
    import cv2

    img = image.astype(np.float32)
    h, w = img.shape
    factor = 4 if min(h, w) >= 64 else 1
    small = (
        cv2.resize(img, (max(1, w // factor), max(1, h // factor)), interpolation=cv2.INTER_AREA)
        if factor > 1
        else img
    )
    k = max(3, math.ceil(disk_px / factor) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    opened = cv2.morphologyEx(small, cv2.MORPH_OPEN, kernel, borderType=cv2.BORDER_REFLECT)
    opened = cv2.GaussianBlur(opened, (0, 0), sigmaX=k / 2.0, borderType=cv2.BORDER_REFLECT)
    if factor > 1:
        opened = cv2.resize(opened, (w, h), interpolation=cv2.INTER_LINEAR)
    return opened


def detect(
    image,
    *,
    calibration: Calibration | Affine2D | None = None,
    settings: DetectionSettings | None = None,
    expected_count: int | None = None,
) -> Detection:
    """Detect bright beads in a uint16 image (H, W) (see the module docstring).

    Args:
        image: a uint16 array (H, W), or a `Frame`.
        calibration: camera px -> sample µm (`Calibration` or `Affine2D`); None: px.
        settings: `DetectionSettings`.
        expected_count: how many beads should be visible; fewer are reported as missing.
    """
    t0 = time.perf_counter()
    img = getattr(image, "image", image)
    if not isinstance(img, np.ndarray) or img.ndim != 2 or img.dtype != np.uint16:
        what = (
            f"dtype {img.dtype}, shape {img.shape}"
            if isinstance(img, np.ndarray)
            else type(img).__name__
        )
        raise HardwareValueError(f"image must be a 2-D uint16 array, got {what}")
    s = settings or DetectionSettings()
    affine = _as_affine(calibration)
    if expected_count is not None:
        expected_count = count(expected_count, "expected_count")
    px_per_unit = 1.0 / affine.scale
    bead_px = s.bead_diameter * px_per_unit

    residual = img.astype(np.float32) - background(img, s.background_factor * bead_px)
    sample = residual[:: max(1, residual.shape[0] // 256), :: max(1, residual.shape[1] // 256)]
    med = float(np.median(sample))
    residual -= med
    noise = float(1.4826 * np.median(np.abs(sample - med))) or 1.0
    if s.prefilter is Prefilter.MATCHED:
        found = _beads_matched(residual, s, bead_px, s.psf_sigma * px_per_unit)
    else:
        found = _beads_components(residual, noise, s, bead_px)
    pix, areas, merged, clipped, warnings = found
    pos = affine.apply(pix) if len(pix) else pix.copy()
    if expected_count is not None and len(pix) != expected_count:
        if len(pix) < expected_count:
            warnings.append(f"missing beads: found {len(pix)} of {expected_count}")
        else:
            warnings.append(f"extra beads: found {len(pix)}, expected {expected_count}")
    return Detection(
        positions=pos,
        pixels=pix,
        areas=np.array(areas, dtype=np.float64),
        merged=np.array(merged, dtype=bool),
        clipped=np.array(clipped, dtype=bool),
        warnings=tuple(warnings),
        expected_count=expected_count,
        noise=noise,
        elapsed_ms=(time.perf_counter() - t0) * 1e3,
    )


def _component_warnings(area, beads, box, edge, split: str) -> list[str]:
    x, y, bw, bh = box
    out = []
    if beads > 1:
        out.append(
            f"merged beads: one component of {area} px (~{beads} beads) near px "
            f"({x + bw / 2:.0f}, {y + bh / 2:.0f})" + split
        )
    if edge:
        out.append(f"bead clipped by the image edge near px ({x + bw / 2:.0f}, {y + bh / 2:.0f})")
    return out


def _beads_matched(residual: np.ndarray, s: DetectionSettings, bead_px: float, psf_px: float):
    """Matched pre-filter, peaks and centroids: (pixels (M, 2), areas, merged, clipped,
    warnings). Beads closer than 1.25 diameters are merged (touching); a bead is clipped
    when its disk reaches the image edge."""
    import cv2

    filtered, fnoise = matched_filter(residual, 0.5 * bead_px)
    level = s.threshold * fnoise
    mask = (filtered > level).astype(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    bead_area = math.pi * bead_px**2 / 4.0
    peaks = find_peaks(filtered, level, bead_px)
    comp = labels[peaks[:, 1].astype(int), peaks[:, 0].astype(int)]
    good = stats[comp, 4] >= s.min_area_fraction * bead_area
    peaks, comp = peaks[good], comp[good]
    if s.split_merged:
        peaks, origin = split_overlapping(residual, peaks, 0.5 * bead_px)
        comp = comp[origin]
    centres, mass = refine(residual, peaks, 0.5 * bead_px, psf_px)
    groups = _touching_groups(centres, 1.25 * bead_px)
    h, w = residual.shape
    out_px, areas, merged, clipped = [], [], [], []
    warnings: list[str] = []
    for sel in groups:
        pts, wts = centres[sel], np.maximum(mass[sel], 1e-12)
        if len(sel) > 1 and not s.split_merged:
            pts = (wts @ pts / wts.sum())[None, :]
        lo, hi = centres[sel].min(axis=0) - 0.5 * bead_px, centres[sel].max(axis=0) + 0.5 * bead_px
        edge = bool(lo[0] <= 0 or lo[1] <= 0 or hi[0] >= w - 1 or hi[1] >= h - 1)
        area = int(sum(stats[c, 4] / np.count_nonzero(comp == c) for c in comp[sel]))
        for c in pts:
            out_px.append(c)
            areas.append(area / len(pts))
            merged.append(len(sel) > 1)
            clipped.append(edge)
        box = (int(lo[0]), int(lo[1]), int(hi[0] - lo[0]), int(hi[1] - lo[1]))
        how = "; split at the filtered peaks" if s.split_merged else ""
        warnings += _component_warnings(area, len(sel), box, edge, how)
    pix = np.array(out_px, dtype=np.float64).reshape(-1, 2)
    return pix, areas, merged, clipped, warnings


def _touching_groups(centres: np.ndarray, distance: float) -> list[np.ndarray]:
    """Indices of centres (K, 2) joined by chains of pairs closer than `distance` [px]."""
    n = len(centres)
    group = np.arange(n)
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    for i, j in zip(*np.nonzero(np.triu(d < distance, 1)), strict=True):
        gi, gj = group[i], group[j]
        if gi != gj:
            group[group == gj] = gi
    return [np.flatnonzero(group == g) for g in np.unique(group)]


def _beads_components(residual: np.ndarray, noise: float, s: DetectionSettings, bead_px: float):
    """Threshold, components and weighted centroids (`Prefilter.NONE`): (pixels (M, 2),
    areas, merged, clipped, warnings)."""
    import cv2

    bead_area = math.pi * bead_px**2 / 4.0
    mask = (residual > s.threshold * noise).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    h, w = residual.shape
    grow = s.dilate
    keep = [i for i in range(1, n) if stats[i, 4] >= s.min_area_fraction * bead_area]
    # One bead's mask is wider than its disk (blur, threshold): take the median component
    # as the single-bead area when there are enough, else the disk grown by 2 px.
    single_area = (
        float(np.median(stats[keep, 4])) if len(keep) >= 3 else math.pi * (0.5 * bead_px + 2.0) ** 2
    )
    out_px, areas, merged, clipped = [], [], [], []
    warnings: list[str] = []
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
    for i in keep:
        x, y, bw, bh, area = (int(v) for v in stats[i])
        x0, y0 = max(0, x - grow), max(0, y - grow)
        x1, y1 = min(w, x + bw + grow), min(h, y + bh + grow)
        comp = (labels[y0:y1, x0:x1] == i).astype(np.uint8)
        if grow:
            comp = cv2.dilate(comp, kernel)
        weights = np.where(comp > 0, np.maximum(residual[y0:y1, x0:x1], 0.0), 0.0)
        edge = x == 0 or y == 0 or x + bw >= w or y + bh >= h
        beads = max(2, round(area / single_area)) if area > s.merge_area_factor * single_area else 1
        if beads > 1 and s.split_merged:
            centres = _split(comp, weights, beads) + np.array([x0, y0])
        else:
            total = float(weights.sum()) or 1.0
            centres = np.array(
                [
                    [
                        float(weights.sum(axis=0) @ np.arange(x0, x1)) / total,
                        float(weights.sum(axis=1) @ np.arange(y0, y1)) / total,
                    ]
                ]
            )
        for c in centres:
            out_px.append(c)
            areas.append(area / len(centres))
            merged.append(beads > 1)
            clipped.append(edge)
        how = "; split by k-means" if s.split_merged else ""
        warnings += _component_warnings(area, beads, (x, y, bw, bh), edge, how)
    pix = np.array(out_px, dtype=np.float64).reshape(-1, 2)
    return pix, areas, merged, clipped, warnings


def _split(comp: np.ndarray, weights: np.ndarray, k: int) -> np.ndarray:
    """k centroids of a merged component (k-means on its pixel coordinates), (k, 2) px."""
    import cv2

    rows, cols = np.nonzero(comp)
    pts = np.stack([cols, rows], axis=1).astype(np.float32)
    k = min(k, len(pts))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01)
    cv2.setRNGSeed(0)
    _, lab, _ = cv2.kmeans(pts, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    lab = lab.ravel()
    wv = weights[rows, cols]
    out = []
    for j in range(k):
        sel = lab == j
        tw = float(wv[sel].sum()) or 1.0
        out.append([float(wv[sel] @ cols[sel]) / tw, float(wv[sel] @ rows[sel]) / tw])
    return np.array(out)


class Detector:
    """`detect` with fixed calibration and settings; `detect(frame)` per frame."""

    def __init__(
        self,
        calibration: Calibration | Affine2D | None = None,
        *,
        settings: DetectionSettings | None = None,
        expected_count: int | None = None,
    ) -> None:
        self.affine = _as_affine(calibration)
        self.settings = settings or DetectionSettings()
        self.expected_count = expected_count

    def detect(self, frame) -> Detection:
        return detect(
            frame,
            calibration=self.affine,
            settings=self.settings,
            expected_count=self.expected_count,
        )
