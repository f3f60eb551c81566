"""Input checks at the hardware boundary; every error names the bad field and value."""

from __future__ import annotations

import math
import numbers

import numpy as np

from ._errors import HardwareValueError


def finite(value, name: str) -> float:
    """A finite real number as float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise HardwareValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise HardwareValueError(f"{name} must be finite, got {value!r}")
    return value


def positive(value, name: str) -> float:
    """A finite number > 0."""
    value = finite(value, name)
    if value <= 0:
        raise HardwareValueError(f"{name} must be > 0, got {value!r}")
    return value


def in_range(value, name: str, low: float, high: float) -> float:
    """A finite number in [low, high]."""
    value = finite(value, name)
    if not low <= value <= high:
        raise HardwareValueError(f"{name} must be in [{low:g}, {high:g}], got {value!r}")
    return value


def count(value, name: str, *, minimum: int = 0) -> int:
    """An integer >= minimum (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise HardwareValueError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise HardwareValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def pair(value, name: str) -> tuple[float, float]:
    """Two finite numbers, e.g. a point [x, y]."""
    try:
        items = list(value)
    except TypeError:
        raise HardwareValueError(f"{name} must be a pair [x, y], got {value!r}") from None
    if len(items) != 2:
        raise HardwareValueError(f"{name} must be a pair [x, y], got {value!r}")
    return (finite(items[0], f"{name}[0]"), finite(items[1], f"{name}[1]"))


def points(value, name: str) -> np.ndarray:
    """A float64 array of positions, shape (M, 2), all finite."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise HardwareValueError(f"{name} must be an (M, 2) array of numbers: {exc}") from None
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise HardwareValueError(f"{name} must have shape (M, 2), got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        raise HardwareValueError(f"{name} must be finite, got {arr[i, j]!r} at [{i}, {j}]")
    return arr
