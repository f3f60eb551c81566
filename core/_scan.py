"""The scan program of one step as both sides read it: `ScanSegment`s, and their JSON.

A decision (the engine's `Decision`, or anything with the same attributes) scans one or
several straight paths one after another. `scan_segments` reads them in one way for every
plant (the simulated sample, a rig, the LabVIEW bridge, a replay); `segments_json` writes
them in one way for every record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class ScanSegment:
    """One scan path of a step's program.

    Attributes:
        path: [centre_x µm, centre_y µm, angle rad], shape (3,).
        duration: how long this path is scanned [s].
        scan_count: scans of this path, round(f · duration).
    """

    path: np.ndarray
    duration: float
    scan_count: int

    def __post_init__(self) -> None:
        p = np.array(self.path, dtype=np.float64)
        p.setflags(write=False)
        object.__setattr__(self, "path", p)
        object.__setattr__(self, "duration", float(self.duration))
        object.__setattr__(self, "scan_count", int(self.scan_count))


def scan_segments(decision: Any, *, default_duration: float = 0.0) -> tuple[ScanSegment, ...]:
    """The segments a decision scans, in order; () when it is idle (`path` None).

    A decision with more than one `segments` scans those; otherwise its own `path`,
    `duration` (`default_duration` [s] where it has none) and `scan_count` (0 where it has
    none) are the one segment.
    """
    path = getattr(decision, "path", None)
    if path is None:
        return ()
    program = tuple(getattr(decision, "segments", ()) or ())
    if len(program) > 1:
        return tuple(
            s if isinstance(s, ScanSegment) else ScanSegment(s.path, s.duration, s.scan_count)
            for s in program
        )
    duration = getattr(decision, "duration", None) or default_duration
    return (ScanSegment(path, duration, getattr(decision, "scan_count", 0) or 0),)


def segments_json(decision: Any, *, length: float) -> list[dict]:
    """A decision's scan program as JSON, one dict per segment ([] when idle).

    Each is {"centre": [x, y] µm, "angle": rad, "length": 2l µm (None where unknown),
    "duration": s, "scan_count": scans}.
    """
    full = float(length) if length is not None and math.isfinite(length) else None
    out = []
    for s in scan_segments(decision):
        c = s.path.reshape(3)
        out.append(
            {
                "centre": [float(c[0]), float(c[1])],
                "angle": float(c[2]),
                "length": full,
                "duration": s.duration,
                "scan_count": s.scan_count,
            }
        )
    return out
