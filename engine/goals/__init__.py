"""Goals beyond fixed targets, the engine's side: free placement of a pattern, the goal
tracker and the controller's hard constraints (docs/objectives.md).

The goal's shapes (`Goal`, `Stage`, `PairSet`, `Placement`, `TransportPath`, `Zone`,
`LayoutRing`, `goal_from_dict`) live in `tvflow.core`, so that scenario files and the
bridge's `targets` message are validated alike. A scenario's goal (`Scenario.goal`) is
tracked during a run by a `GoalTracker`, which gives the `Runner` each step's targets and
the controller its hard `Constraints`.

Typical use::

    from tvflow.engine import load_scenario
    from tvflow.engine.goals import GoalTracker

    scenario = load_scenario("assemble")
    tracker = GoalTracker(scenario.goal, particle_count=9)
"""

from .._constraints import Constraints, zone_peak_rise
from .._goals import GoalState, GoalTracker
from .._placement import PlacedTargets, place, placed_points, replace_held

__all__ = [
    "Constraints",
    "GoalState",
    "GoalTracker",
    "PlacedTargets",
    "place",
    "placed_points",
    "replace_held",
    "zone_peak_rise",
]
