"""Low-light bead localisation: a matched pre-filter, peaks, and masked centroids.

At short exposures a bead's plateau is only a few noise σ per pixel, so a per-pixel
threshold breaks its mask into fragments. Low-pass filtering with a Gaussian of σ = R/2
(R: the bead's radius in px), a close stand-in for the bead's own disk as a matched
filter, integrates the whole disk first: a bead of 30 e⁻/px over 100 e⁻ of background
stands about 40 σ of the filtered noise above it. Beads are then:

    1. the local maxima of the filtered image (a square window of ±0.55 bead diameters,
       so touching beads, 1 diameter apart, keep two maxima) above `threshold` σ of the
       filtered image's noise;
    2. each refined by an iterated centroid of the unfiltered residual inside a disk of
       radius R + 3 px around it, until it moves < 0.02 px;
    3. where beads touch, each neighbour's model disk (its plateau times the blurred disk
       ½ erfc((r − R) / (√2 b))) is subtracted before the centroid, and the refinement is
       repeated a few rounds, so a neighbour's light does not pull the centroid.

Pixel coordinates are (column, row) with pixel centres at integers; images are float32
(H, W) residuals over a zero background.
"""

from __future__ import annotations

import math

import numpy as np

_STEP_TOL = 0.02
"""Centroid iterations stop when a bead moves less than this [px]."""
_MAX_ITER = 8
_ROUNDS = 3
"""Rounds of neighbour-model subtraction for touching beads."""


def matched_filter(residual: np.ndarray, radius_px: float) -> tuple[np.ndarray, float]:
    """The residual low-passed by a Gaussian of σ = radius/2 [px], and that image's noise
    σ (median absolute deviation over a 4× subsample), float32 (H, W) and float."""
    import cv2

    filtered = cv2.GaussianBlur(
        residual, (0, 0), sigmaX=max(0.5, 0.5 * radius_px), borderType=cv2.BORDER_REFLECT
    )
    sub = filtered[::4, ::4]
    med = float(np.median(sub))
    return filtered, float(1.4826 * np.median(np.abs(sub - med))) or 1.0


def find_peaks(filtered: np.ndarray, level: float, bead_px: float) -> np.ndarray:
    """Local maxima of `filtered` above `level` in a ±0.55·bead_px window, (K, 2) px
    (column, row), float64, brightest first."""
    import cv2

    h = max(1, int(0.55 * bead_px))
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * h + 1, 2 * h + 1))
    dilated = cv2.dilate(filtered, kernel, borderType=cv2.BORDER_REFLECT)
    rows, cols = np.nonzero((filtered >= dilated) & (filtered > level))
    order = np.argsort(-filtered[rows, cols], kind="stable")
    return np.stack([cols[order], rows[order]], axis=1).astype(np.float64).reshape(-1, 2)


def split_overlapping(
    residual: np.ndarray, centres: np.ndarray, radius_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Split into two each isolated bead (K, 2) px whose light is elongated like two
    overlapping disks rather than one (two maxima merged by the filter). A disk's
    variance per axis is R²/4; two disks s apart add s²/4 along their axis, so a
    difference of the moments' eigenvalues above (R/2)² (s > R) is two beads. Motion blur
    over a length L adds only L²/12. Returns the centres (K', 2) px and, for each, the
    index of the centre it came from (K',)."""
    cent = np.array(centres, dtype=np.float64).reshape(-1, 2)
    if len(cent) == 0:
        return cent, np.zeros(0, dtype=int)
    reach = 2.0 * radius_px + 3.0
    d = np.linalg.norm(cent[:, None] - cent[None], axis=2)
    np.fill_diagonal(d, np.inf)
    h, w = residual.shape
    out, origin = [], []
    for i, (cx, cy) in enumerate(cent):
        ix, iy = round(cx), round(cy)
        m = math.ceil(reach)
        x0, x1, y0, y1 = ix - m, ix + m + 1, iy - m, iy + m + 1
        if d[i].min() < 2.0 * reach or x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            out.append(cent[i])
            origin.append(i)
            continue
        xs, ys = np.arange(x0, x1) - cx, np.arange(y0, y1) - cy
        inside = xs[None, :] ** 2 + ys[:, None] ** 2 <= reach * reach
        wts = np.where(inside, np.maximum(residual[y0:y1, x0:x1], 0.0), 0.0)
        total = float(wts.sum())
        if total <= 0:
            out.append(cent[i])
            origin.append(i)
            continue
        mx, my = float(wts.sum(0) @ xs) / total, float(wts.sum(1) @ ys) / total
        X, Y = xs[None, :] - mx, ys[:, None] - my
        cov = np.array(
            [[(wts * X * X).sum(), (wts * X * Y).sum()], [(wts * X * Y).sum(), (wts * Y * Y).sum()]]
        )
        lam, vec = np.linalg.eigh(cov / total)
        gap = lam[1] - lam[0]
        if gap <= (0.5 * radius_px) ** 2:
            out.append(cent[i])
            origin.append(i)
            continue
        half = math.sqrt(gap) * vec[:, 1]
        out += [np.array([cx + mx, cy + my]) + half, np.array([cx + mx, cy + my]) - half]
        origin += [i, i]
    return np.array(out).reshape(-1, 2), np.array(origin, dtype=int)


def disk_model(xs: np.ndarray, ys: np.ndarray, radius_px: float, blur_px: float) -> np.ndarray:
    """A unit-plateau blurred disk centred at 0 on the grid xs (W,) × ys (H,) [px], (H, W)."""
    from scipy.special import erfc

    r = np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2)
    return 0.5 * erfc((r - radius_px) / (math.sqrt(2.0) * max(blur_px, 1e-3)))


def refine(
    residual: np.ndarray, centres: np.ndarray, radius_px: float, blur_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Centroids of the beads started at `centres` (K, 2) px, with touching neighbours'
    model disks subtracted; returns the centres (K, 2) px and their masses [residual
    units · px²], (K,)."""
    cent = np.array(centres, dtype=np.float64).reshape(-1, 2)
    n = len(cent)
    if n == 0:
        return cent, np.zeros(0)
    mask_r = radius_px + 3.0
    margin = math.ceil(mask_r) + 4
    padded = np.pad(residual, margin)
    patches, corner = _patches(padded, cent + margin, margin)
    cent, mass = _centroids(patches, corner - margin, cent, mask_r)
    reach = 2.0 * mask_r + 2.0 * blur_px
    d = np.linalg.norm(cent[:, None] - cent[None], axis=2)
    np.fill_diagonal(d, np.inf)
    touching = np.flatnonzero((d < reach).any(axis=1))
    if len(touching) == 0:
        return cent, mass
    plateau_area = math.pi * radius_px**2
    for _ in range(_ROUNDS):
        amp = np.maximum(mass, 0.0) / plateau_area
        local, corner = _patches(padded, cent[touching] + margin, margin)
        corner = corner - margin
        size = local.shape[1]
        for k, i in enumerate(touching):
            px = corner[k, 0] + np.arange(size)
            py = corner[k, 1] + np.arange(size)
            for j in np.flatnonzero(d[i] < reach):
                model = disk_model(px - cent[j, 0], py - cent[j, 1], radius_px, blur_px)
                local[k] -= amp[j] * model
        cent[touching], mass[touching] = _centroids(local, corner, cent[touching], mask_r)
    return cent, mass


def _patches(padded: np.ndarray, centres: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Square patches (K, 2·half+1, 2·half+1) float64 of `padded` around the integer
    points nearest `centres` (K, 2) px, and their corners (K, 2) (column, row), int."""
    c = np.rint(centres).astype(int)
    h, w = padded.shape
    c[:, 0] = np.clip(c[:, 0], half, w - half - 1)
    c[:, 1] = np.clip(c[:, 1], half, h - half - 1)
    off = np.arange(-half, half + 1)
    rows = c[:, 1, None] + off[None, :]
    cols = c[:, 0, None] + off[None, :]
    patches = padded[rows[:, :, None], cols[:, None, :]].astype(np.float64)
    return patches, c - half


def _centroids(
    patches: np.ndarray, corner: np.ndarray, start: np.ndarray, mask_r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Iterated centroids in disks of radius mask_r [px] around `start` (K, 2), on fixed
    patches (K, P, P) whose corners are at `corner` (K, 2) px; (K, 2) px and masses (K,)."""
    size = patches.shape[1]
    xs = corner[:, 0, None] + np.arange(size)[None, :]
    ys = corner[:, 1, None] + np.arange(size)[None, :]
    cent = np.array(start, dtype=np.float64)
    total = np.zeros(len(cent))
    for _ in range(_MAX_ITER):
        dxs = xs - cent[:, 0, None]
        dys = ys - cent[:, 1, None]
        inside = dxs[:, None, :] ** 2 + dys[:, :, None] ** 2 <= mask_r * mask_r
        weights = np.where(inside, patches, 0.0)
        total = weights.sum(axis=(1, 2))
        ok = total > 0.0
        safe = np.where(ok, total, 1.0)
        step = (
            np.stack(
                [(weights.sum(axis=1) * dxs).sum(axis=1), (weights.sum(axis=2) * dys).sum(axis=1)],
                axis=1,
            )
            / safe[:, None]
        )
        step[~ok] = 0.0
        cent += step
        if np.abs(step).max() < _STEP_TOL:
            break
    return cent, total
