"""Scan-path geometry: the scan segment and its distance to particles (paper Fig. S4)."""

from __future__ import annotations

import numpy as np


def segment_distances(paths: np.ndarray, points: np.ndarray, half_length: float) -> np.ndarray:
    """Distance from each scan segment to each point [µm], shape (C, N).

    Args:
        paths: scan paths, rows [centre_x µm, centre_y µm, angle rad], shape (C, 3).
        points: particle positions [µm], shape (N, 2).
        half_length: l [µm]; the segment runs from c − l·u to c + l·u, u = (cos θ, sin θ).
    """
    paths = np.asarray(paths, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    ux = np.cos(paths[:, 2])[:, None]
    uy = np.sin(paths[:, 2])[:, None]
    dx = pts[None, :, 0] - paths[:, 0, None]
    dy = pts[None, :, 1] - paths[:, 1, None]
    along = np.clip(dx * ux + dy * uy, -half_length, half_length)
    return np.hypot(dx - along * ux, dy - along * uy)


def nearest_distance(paths: np.ndarray, points: np.ndarray, half_length: float) -> np.ndarray:
    """Distance from each scan segment to its nearest point [µm], shape (C,); inf if N = 0."""
    d = segment_distances(paths, points, half_length)
    if d.shape[1] == 0:
        return np.full(d.shape[0], np.inf)
    return d.min(axis=1)


def inside_window(points, window) -> np.ndarray:
    """Whether each point [µm] (..., 2), a path's centre say, lies in the window
    (xmin, ymin, xmax, ymax) [µm], edges included; shape (...)."""
    x0, y0, x1, y1 = window
    pts = np.asarray(points)
    x, y = pts[..., 0], pts[..., 1]
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
