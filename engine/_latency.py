"""Latency compensation: a frame's positions predicted forward to the start of the scan.

A frame reaches the controller some time after it was taken: half the exposure, the
readout and the detection (`[run] latency`, or the plant's own stamp,
`Observation.positions_time`). At a short period the frame may have been taken while the
previous step's scan was still running. The controller decides on where the beads are
when its scan starts, so the positions are carried forward, with the controller's model,
through every scan the plant ran after the frame was taken:

    frame taken (t_f)            frame in (t)        scan k starts
    ──────┬──────────── scan k−1 ──────┬──── rest ───┬─────────── ...
          └─ the scans run between t_f and t ─┘ (predicted, scan by scan)

Diffusion meanwhile is not predictable and is left as it is. Nothing is predicted where
no scan ran after the frame (latency 0, or a frame taken after the scan).

The simulated sample and this module count a segment's scans the same way
(`scans_done`), so that the sample samples its positions and the prediction resumes at
the same scan.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from tvflow.core import Observation, scan_segments

from ._history import RMS_KEPT, Decimated

HISTORY_KEPT = 8
"""Applied scan programs kept for compensation (frames older than that many steps are
carried forward through these only)."""


def scans_done(elapsed: float, duration: float, scan_count: int) -> int:
    """Scans of a segment of `scan_count` scans over `duration` [s] completed `elapsed`
    [s] after it began: the nearest scan boundary, within [0, scan_count]."""
    n = int(scan_count)
    if n <= 0:
        return 0
    if not duration > 0:
        return n if elapsed >= 0 else 0
    return int(min(n, max(0, math.floor(elapsed / duration * n + 0.5))))


@dataclass(frozen=True, eq=False)
class ScanRun:
    """One applied scan program on the plant's clock.

    Attributes:
        start: when its first segment began [s].
        segments: (path (3,) [cx µm, cy µm, θ rad], scan_count, duration [s]) in order,
            scanned back to back.
    """

    start: float
    segments: tuple[tuple[np.ndarray, int, float], ...]

    def between(self, t_from: float, t_to: float) -> list[tuple[np.ndarray, int]]:
        """[(path, scans)] of this program run between times `t_from` and `t_to` [s]."""
        out = []
        t_seg = self.start
        for path, n, d in self.segments:
            ran = scans_done(t_to - t_seg, d, n) - scans_done(t_from - t_seg, d, n)
            if ran > 0:
                out.append((path, ran))
            t_seg += d
        return out


def predict_forward(model, positions, program) -> np.ndarray:
    """Positions after `program` [(path (3,), scans), ...] scan by scan under `model`
    (its per-scan table in mode "map": no step map for an odd scan count) [µm], (N, 2);
    non-finite rows stay as they are."""
    x = np.array(positions, dtype=np.float64)
    ok = np.isfinite(x).all(axis=1)
    if not ok.any():
        return x
    q = np.ascontiguousarray(x[ok])
    for path, n in program:
        if n >= 1:
            pth = np.ascontiguousarray(np.asarray(path, dtype=np.float64).reshape(1, 3))
            q = np.ascontiguousarray(model.trajectories_scan_by_scan(q, pth, int(n))[0])
    x[ok] = q
    return x


class LatencyCompensation:
    """What the `Runner` keeps to carry old frames forward (see the module docstring).

    Args:
        latency: the age [s] of a frame's positions when the plant does not stamp them
            (`Observation.positions_time` None), >= 0.
    """

    def __init__(self, latency: float = 0.0) -> None:
        self.latency = float(latency)
        self.reset()

    def reset(self) -> None:
        """Forget the scans and the counts (a new run)."""
        self.runs: deque[ScanRun] = deque(maxlen=HISTORY_KEPT)
        self.compensated = 0
        """Observations whose positions were carried forward through some scan."""
        self.ages: Decimated[float] = Decimated(RMS_KEPT)
        """Each observation's age when it reached the controller [s] (bounded)."""

    @property
    def median_age(self) -> float:
        """The median age of the frames so far [s] (the configured latency before any)."""
        ages = list(self.ages)
        return float(np.median(ages)) if ages else self.latency

    def frame_time(self, obs: Observation, t_obs: float) -> float:
        """When `obs`'s positions were taken, on the plant's clock [s]."""
        if obs.positions_time is not None:
            return float(obs.positions_time)
        return float(t_obs) - self.latency

    def acted(self, decision, *, start: float, applied: bool) -> None:
        """Note a step's scan program, begun at `start` [s] (nothing when not applied)."""
        if not applied:
            return
        segs = tuple(
            (np.asarray(s.path, dtype=np.float64), int(s.scan_count), float(s.duration))
            for s in scan_segments(decision)
            if s.path is not None and int(s.scan_count) >= 1
        )
        if segs:
            self.runs.append(ScanRun(float(start), segs))

    def program_between(self, t_from: float, t_to: float) -> list[tuple[np.ndarray, int]]:
        """[(path, scans)] the plant ran between `t_from` and `t_to` [s], oldest first."""
        out: list[tuple[np.ndarray, int]] = []
        for run in self.runs:
            out.extend(run.between(t_from, t_to))
        return out

    @staticmethod
    def warm(model) -> None:
        """Compile the kernel the compensation runs (one scan of one point), so that the
        first old frame costs no compilation (`tvflow serve` warms it)."""
        predict_forward(model, np.zeros((1, 2)), [(np.array([50.0, 50.0, 0.0]), 1)])

    def observe(self, obs: Observation, t_obs: float, model) -> Observation:
        """`obs` with its positions carried forward to `t_obs` (when it reached the
        controller) under `model`, through the scans run after its frame was taken;
        `obs` itself when none ran meanwhile, or without a model."""
        t_frame = self.frame_time(obs, t_obs)
        self.ages.append(max(0.0, float(t_obs) - t_frame))
        if model is None or not self.runs:
            return obs
        program = self.program_between(t_frame, float(t_obs))
        if not program:
            return obs
        self.compensated += 1
        return replace(obs, positions=predict_forward(model, obs.positions, program))
