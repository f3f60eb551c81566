"""Input checks at the kernel boundary: shapes, finiteness and counts, with named errors."""

from __future__ import annotations

import numbers

import numpy as np


def as_array(value, name: str, shape_tail: tuple[int, ...], what: str) -> np.ndarray:
    """A C-contiguous float64 copy of `value`, checked to have shape (M, *shape_tail)."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of {what}: {exc}") from None
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape((0, *shape_tail))
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = ", ".join(["M", *map(str, shape_tail)])
        raise ValueError(f"{name} must have shape ({want}) ({what}), got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite, got {arr[idx]!r} at index {idx}")
    return np.ascontiguousarray(arr)


def as_points(value, name: str) -> np.ndarray:
    """Positions [µm], shape (M, 2)."""
    return as_array(value, name, (2,), "[x, y] positions in µm")


def as_paths(value, name: str) -> np.ndarray:
    """Scan paths, shape (C, 3): [centre_x µm, centre_y µm, angle rad]."""
    return as_array(value, name, (3,), "[centre_x, centre_y, angle] rows")


def as_positive_int(value, name: str) -> int:
    """An integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value!r}")
    return int(value)
