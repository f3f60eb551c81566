"""Input checks at the hardware boundary; every error names the bad field and value.

Thin names over `tvflow.core` (the one validator module) that raise
`HardwareValueError` (a `ValueError`), with the hardware layer's argument order
(value, name).
"""

from __future__ import annotations

import numpy as np
from tvflow.core import count as _count
from tvflow.core import finite_real, plain
from tvflow.core import points as _points

from ._errors import HardwareValueError


def finite(value, name: str) -> float:
    """A finite real number as float."""
    return finite_real(name, value, error=HardwareValueError)


def positive(value, name: str) -> float:
    """A finite number > 0."""
    return finite_real(name, value, lo=0.0, lo_open=True, error=HardwareValueError)


def in_range(
    value, name: str, low: float, high: float, *, low_open: bool = False, unit: str = ""
) -> float:
    """A finite number in [low, high] ((low, high] where `low_open`); `unit` names the
    bounds' unit in the message."""
    return finite_real(
        name, value, lo=low, hi=high, lo_open=low_open, unit=unit, error=HardwareValueError
    )


def at_least(value, name: str, low: float, *, strict: bool = False, unit: str = "") -> float:
    """A finite number >= low (> low where `strict`); `unit` names the bound's unit in the
    message."""
    return finite_real(name, value, lo=low, lo_open=strict, unit=unit, error=HardwareValueError)


def count(value, name: str, *, minimum: int = 0, maximum: int | None = None) -> int:
    """An integer in [minimum, maximum] (`maximum` None: no upper bound; bools refused)."""
    return _count(name, value, lo=minimum, hi=maximum, error=HardwareValueError)


def pair(value, name: str) -> tuple[float, float]:
    """Two finite numbers, e.g. a point [x, y]."""
    try:
        items = list(value)
    except TypeError:
        raise HardwareValueError(f"{name} must be a pair [x, y], got {plain(value)}") from None
    if len(items) != 2:
        raise HardwareValueError(f"{name} must be a pair [x, y], got {plain(value)}")
    return (finite(items[0], f"{name}[0]"), finite(items[1], f"{name}[1]"))


def points(value, name: str, *, max_abs: float | None = None) -> np.ndarray:
    """A float64 array of positions, shape (M, 2), all finite (|v| <= max_abs if given)."""
    return _points(name, value, max_abs=max_abs, error=HardwareValueError)


__all__ = ["at_least", "count", "finite", "in_range", "pair", "points", "positive"]
