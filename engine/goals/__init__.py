"""Goals beyond fixed targets: free placement of a pattern, contact and apart pairs,
transport paths, stages and protected zones (docs/objectives.md).

A scenario's goal (`Scenario.goal`, from its `[objective]`, `[[stages]]` and `[[zones]]`
tables, or `goal_from_dict`) is tracked during a run by a `GoalTracker`, which gives the
`Runner` each step's targets and the controller its hard `Constraints`.

Typical use::

    from tvflow.engine import load_scenario
    from tvflow.engine.goals import GoalTracker

    scenario = load_scenario("assemble")
    tracker = GoalTracker(scenario.goal, particle_count=9)
"""

from .._constraints import Constraints, zone_peak_rise
from .._goal_spec import Goal, GoalSpecError, LayoutRing, PairSet, Placement, Stage, goal_from_dict
from .._goals import GoalState, GoalTracker
from .._placement import PlacedTargets, place, placed_points
from .._transport import TransportPath, ring_positions
from .._zones import Zone

__all__ = [
    "Constraints",
    "Goal",
    "GoalSpecError",
    "GoalState",
    "GoalTracker",
    "LayoutRing",
    "PairSet",
    "PlacedTargets",
    "Placement",
    "Stage",
    "TransportPath",
    "Zone",
    "goal_from_dict",
    "place",
    "placed_points",
    "ring_positions",
    "zone_peak_rise",
]
