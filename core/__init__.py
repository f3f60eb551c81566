"""The bottom of the house: the vocabulary that the engine and the hardware share.

numpy only; it imports nothing else of tvflow. The engine (controllers, the `Runner`,
the simulated sample, replay) and the hardware (rigs, the LabVIEW bridge) both import it
and never each other, so there are no mirror classes and no duck-typed glue:

- `Plant`, the protocol the `Runner` drives, and what it hands back: `Observation`,
  `ActOutcome`; why a run ended: `StopReason` (`NORMAL_ENDS`);
- the scan program of a step: `ScanSegment`, read with `scan_segments` and written as JSON
  with `segments_json`;
- the one validator (`count`, `finite_real`, `points`, `output_path`, `plain`,
  `did_you_mean`, `COORDINATE_LIMIT_UM`, `ValidationError`);
- the error roots: `TvflowError`, `TvflowValueError`, `CalibrationError`, `PlantGlitch`,
  `PlantClosed`.
"""

from ._errors import (
    CalibrationError,
    PlantClosed,
    PlantGlitch,
    TvflowError,
    TvflowValueError,
)
from ._plant import ActOutcome, Observation, Plant
from ._scan import ScanSegment, scan_segments, segments_json
from ._stop import NORMAL_ENDS, StopReason
from ._validate import (
    COORDINATE_LIMIT_UM,
    ValidationError,
    count,
    did_you_mean,
    finite_real,
    output_path,
    plain,
    points,
)

__all__ = [
    "COORDINATE_LIMIT_UM",
    "NORMAL_ENDS",
    "ActOutcome",
    "CalibrationError",
    "Observation",
    "Plant",
    "PlantClosed",
    "PlantGlitch",
    "ScanSegment",
    "StopReason",
    "TvflowError",
    "TvflowValueError",
    "ValidationError",
    "count",
    "did_you_mean",
    "finite_real",
    "output_path",
    "plain",
    "points",
    "scan_segments",
    "segments_json",
]
