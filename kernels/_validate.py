"""Input checks at the kernel boundary: shapes, finiteness and counts, with named errors.

Thin names over `tvflow.core` (the one validator module), kept for the kernels'
call sites. Kernel inputs are not bounded in magnitude here: the physical coordinate limit
is applied where positions enter the program (scenarios, the rig, the bridge).
"""

from __future__ import annotations

import numpy as np
from tvflow.core import count, points


def as_array(value, name: str, shape_tail: tuple[int, ...], what: str) -> np.ndarray:
    """A C-contiguous float64 copy of `value`, checked to have shape (M, *shape_tail)."""
    return points(name, value, shape=(None, *shape_tail), max_abs=None, what=what)


def as_points(value, name: str) -> np.ndarray:
    """Positions [µm], shape (M, 2)."""
    return as_array(value, name, (2,), "[x, y] positions in µm")


def as_paths(value, name: str) -> np.ndarray:
    """Scan paths, shape (C, 3): [centre_x µm, centre_y µm, angle rad]."""
    return as_array(value, name, (3,), "[centre_x, centre_y, angle] rows")


def as_positive_int(value, name: str) -> int:
    """An integer >= 1."""
    return count(name, value, lo=1)


def as_map_counts(map_counts, counts: np.ndarray) -> np.ndarray:
    """A map set's scan counts (`score_candidates`' `map_counts`), distinct and
    ascending, checked to hold `counts`."""
    held = np.unique(np.asarray(map_counts))
    if not np.issubdtype(held.dtype, np.integer) or (len(held) and held.min() < 1):
        raise ValueError(f"map_counts must be integers >= 1, got {map_counts!r}")
    missing = np.setdiff1d(counts, held)
    if len(missing):
        raise ValueError(
            f"map_counts must hold every scan count of scan_counts; missing {missing.tolist()}"
        )
    return held


def as_program(particles, paths, scan_counts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`FlowModel.program`'s inputs: particles (T, N, 2) and paths (T, K, 3) as finite
    C-contiguous float64, scan counts (K,) as int64 >= 1."""
    pts = np.ascontiguousarray(particles, dtype=np.float64)
    pth = np.ascontiguousarray(paths, dtype=np.float64)
    counts = np.asarray(scan_counts)
    shaped = pts.ndim == 3 and pts.shape[2] == 2 and pth.ndim == 3 and pth.shape[2] == 3
    if not shaped or pth.shape[:2] != (len(pts), counts.size) or counts.ndim != 1:
        raise ValueError(
            "program takes particles (T, N, 2), paths (T, K, 3) and scan_counts (K,), got "
            f"{pts.shape}, {pth.shape} and {counts.shape}"
        )
    if not (np.isfinite(pts).all() and np.isfinite(pth).all()):
        raise ValueError("program: a particle position or a path is not finite")
    if not np.issubdtype(counts.dtype, np.integer) or (counts.size and counts.min() < 1):
        raise ValueError(f"program: scan_counts must be integers >= 1, got {counts.tolist()}")
    return pts, pth, counts.astype(np.int64)
