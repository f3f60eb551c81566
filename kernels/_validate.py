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
