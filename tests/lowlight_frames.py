"""Rendered frames with exact ground truth for detection in low light (tests and
benchmarks/detection.py).

Frames come from the simulated camera's own renderer (`expected_electrons`, `add_noise`):
3 µm beads, 0.162 µm pixels, the default optics, noise and background (100 e⁻/px per
10 ms), at a chosen exposure and bead signal. A case is isolated beads (≥ 10 µm apart),
touching pairs (a partner `pair` µm from each bead), and/or motion blur (each bead swept
over `blur` µm in a random direction during the exposure; its truth is the midpoint, the
exposure-averaged position). Found positions are matched to the truth by the Hungarian
method (independent of order) within 1.5 µm.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np
from scipy.optimize import linear_sum_assignment
from tvflow.hardware import Affine2D, SimCameraSettings, detect
from tvflow.hardware._render import add_noise, expected_electrons

PIXEL = 0.162
"""Sample size of a pixel [µm]."""
TRACKPY_DIAMETER = 21
"""trackpy's feature diameter [px] (odd, > the 18.5 px bead)."""
TRACKPY_SEPARATION = 15
"""trackpy's minimum separation [px]: below the 19 px of touching beads."""


@dataclasses.dataclass(frozen=True)
class Case:
    """One rendering condition: bead plateau `signal` [e⁻/px] at `exposure` [s] (the
    camera's `bead_signal` is per 10 ms), `pair` [µm] (0: isolated), `blur` [µm]."""

    signal: float
    exposure: float = 0.001
    pair: float = 0.0
    blur: float = 0.0
    beads: int = 12
    shape: tuple[int, int] = (320, 320)

    @property
    def name(self) -> str:
        parts = [f"{self.signal:g}e@{self.exposure * 1e3:g}ms"]
        if self.pair:
            parts.append(f"pair{self.pair:g}")
        if self.blur:
            parts.append(f"blur{self.blur:g}")
        return "-".join(parts)


def calibration(shape) -> Affine2D:
    """Camera px -> sample µm, image centre at 0."""
    h, w = shape
    return Affine2D(((PIXEL, 0.0, -PIXEL * (w - 1) / 2), (0.0, PIXEL, -PIXEL * (h - 1) / 2)))


def _layout(rng, case: Case) -> np.ndarray:
    h, w = case.shape
    half = np.array([w, h]) * PIXEL / 2 - 4.0 - case.pair
    primaries = 0 if case.pair == 0 else case.beads // 2
    want = primaries or case.beads
    out: list[np.ndarray] = []
    for _ in range(100_000):
        p = rng.uniform(-half, half)
        if all(np.hypot(*(p - q)) >= 10.0 + case.pair for q in out):
            out.append(p)
        if len(out) == want:
            break
    else:
        raise ValueError(f"{want} beads do not fit in a {case.shape} frame")
    pos = np.array(out)
    if case.pair:
        a = rng.uniform(0, 2 * math.pi, len(pos))
        pos = np.concatenate([pos, pos + case.pair * np.stack([np.cos(a), np.sin(a)], 1)])
    return pos


def frame(case: Case, rng) -> tuple[np.ndarray, np.ndarray]:
    """One uint16 frame (H, W) and its truth [µm] (M, 2)."""
    settings = SimCameraSettings(shape=case.shape, bead_signal=case.signal * 0.01 / case.exposure)
    truth = _layout(rng, case)
    to_px = calibration(case.shape).inverse()
    px = to_px.apply(truth)
    if case.blur:
        a = rng.uniform(0, 2 * math.pi, len(px))
        sweep = np.stack([np.cos(a), np.sin(a)], 1) * case.blur / PIXEL
        f = (np.arange(16) + 0.5) / 16 - 0.5
        px = px[:, None, :] + f[None, :, None] * sweep[:, None, :]
    e = expected_electrons(settings, px, 1 / PIXEL, exposure=case.exposure)
    return add_noise(settings, e, rng), truth


def match(truth: np.ndarray, found: np.ndarray, tol: float = 1.5) -> tuple[int, np.ndarray]:
    """Matched count and the matched errors [µm] (Hungarian, within `tol` µm)."""
    if len(found) == 0 or len(truth) == 0:
        return 0, np.zeros(0)
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    r, c = linear_sum_assignment(d)
    err = d[r, c]
    return int((err < tol).sum()), err[err < tol]


def tvflow_locate(image: np.ndarray, shape) -> np.ndarray:
    """tvflow's positions [µm] (M, 2)."""
    return detect(image, calibration=calibration(shape)).positions


def trackpy_locate(image: np.ndarray, shape, count: int) -> np.ndarray:
    """trackpy's (Crocker–Grier, bandpass) `count` brightest features [µm] (M, 2)."""
    import trackpy

    logging.getLogger("trackpy").setLevel(logging.WARNING)
    f = trackpy.locate(
        image,
        TRACKPY_DIAMETER,
        separation=TRACKPY_SEPARATION,
        preprocess=True,
        topn=count,
    )
    return calibration(shape).apply(f[["x", "y"]].to_numpy(dtype=np.float64).reshape(-1, 2))


def compare(case: Case, frames: int, seed: int = 0, *, peer: bool = True) -> dict:
    """Recall, RMSE [nm], false positives and median ms/frame of tvflow (and trackpy)."""
    rng = np.random.default_rng(seed)
    stats: dict[str, dict] = {k: {"found": 0, "err": [], "fp": 0, "ms": []} for k in ("tvflow",)}
    if peer:
        stats["trackpy"] = {"found": 0, "err": [], "fp": 0, "ms": []}
    total = 0
    for _ in range(frames):
        image, truth = frame(case, rng)
        total += len(truth)
        for name, s in stats.items():
            t0 = time.perf_counter()
            if name == "tvflow":
                pos = tvflow_locate(image, case.shape)
            else:
                pos = trackpy_locate(image, case.shape, len(truth))
            s["ms"].append((time.perf_counter() - t0) * 1e3)
            m, err = match(truth, pos)
            s["found"] += m
            s["fp"] += len(pos) - m
            s["err"] += list(err)
    out = {}
    for name, s in stats.items():
        err = np.array(s["err"])
        out[name] = {
            "recall": s["found"] / total,
            "rmse_nm": float(np.sqrt(np.mean(err**2)) * 1e3) if len(err) else None,
            "false_positives": s["fp"],
            "ms_per_frame": float(np.median(s["ms"])),
        }
    return out
