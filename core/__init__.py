"""The bottom of the house: the vocabulary that the engine and the hardware share.

numpy only; it imports nothing else of tvflow. The engine (controllers, the `Runner`,
the simulated sample, replay) and the hardware (rigs, the LabVIEW bridge) both import it
and never each other, so there are no mirror classes and no duck-typed glue:

- `Plant`, the protocol the `Runner` drives, and what it hands back: `Observation`,
  `ActOutcome`; why a run ended: `StopReason` (`NORMAL_ENDS`);
- the scan program of a step: `ScanSegment`, read with `scan_segments` and written as JSON
  with `segments_json`;
- the one validator (`count`, `finite_real`, `flag`, `indices`, `points`, `output_path`,
  `plain`, `did_you_mean`, `member`, `COORDINATE_LIMIT_UM`, `ValidationError`);
- the error roots: `TvflowError`, `TvflowValueError`, `CalibrationError`, `PlantGlitch`,
  `PlantClosed`;
- the shapes of goals beyond fixed targets, validated the same for scenario files and the
  bridge's `targets` message (`goal_from_dict`, `message_goal_keys`): `Goal`, `Stage`,
  `PairSet`, `Placement`, `TransportPath`, `Zone`, `LayoutRing` (`GoalSpecError`).
"""

from ._errors import (
    CalibrationError,
    GoalSpecError,
    PlantClosed,
    PlantGlitch,
    TvflowError,
    TvflowValueError,
)
from ._goal_types import BEAD_RADIUS_DEFAULT, Goal, PairSet, Placement, Stage
from ._goals import (
    GOAL_MESSAGE_KEYS,
    GOAL_OBJECTIVE_KEYS,
    GOAL_TARGET_KEYS,
    GOAL_TOP_KEYS,
    goal_from_dict,
    goal_from_message,
    message_goal_keys,
    ring_layout,
)
from ._plant import ActOutcome, Observation, Plant, frozen_array
from ._scan import ScanSegment, scan_segments, segments_json
from ._stop import NORMAL_ENDS, StopReason
from ._transport import LayoutRing, TransportPath, grid_positions, ring_positions
from ._validate import (
    COORDINATE_LIMIT_UM,
    ValidationError,
    count,
    did_you_mean,
    finite_real,
    flag,
    indices,
    member,
    output_path,
    plain,
    points,
)
from ._zones import Zone

__all__ = [
    "BEAD_RADIUS_DEFAULT",
    "COORDINATE_LIMIT_UM",
    "GOAL_MESSAGE_KEYS",
    "GOAL_OBJECTIVE_KEYS",
    "GOAL_TARGET_KEYS",
    "GOAL_TOP_KEYS",
    "NORMAL_ENDS",
    "ActOutcome",
    "CalibrationError",
    "Goal",
    "GoalSpecError",
    "LayoutRing",
    "Observation",
    "PairSet",
    "Placement",
    "Plant",
    "PlantClosed",
    "PlantGlitch",
    "ScanSegment",
    "Stage",
    "StopReason",
    "TransportPath",
    "TvflowError",
    "TvflowValueError",
    "ValidationError",
    "Zone",
    "count",
    "did_you_mean",
    "finite_real",
    "flag",
    "frozen_array",
    "goal_from_dict",
    "goal_from_message",
    "grid_positions",
    "indices",
    "member",
    "message_goal_keys",
    "output_path",
    "plain",
    "points",
    "ring_layout",
    "ring_positions",
    "scan_segments",
    "segments_json",
]
