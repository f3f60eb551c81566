"""Objectives, assignment, model-predictive controllers, the simulated sample, the step
loop and scenario files: the paper's algorithm (Methods, Fig. 1c) as a library.

Nothing heavy is imported here: Taichi starts when a flow model is built, scipy and munkres
when an assignment is computed.

Typical use::

    from tvflow.engine import load_scenario, simulate_scenario

    scenario = load_scenario("grid3x3-approach")        # or a path to a .toml file
    summary = simulate_scenario(scenario, seed=3, sinks=[my_logger])
    summary.to_dict()                                  # what `tvflow simulate --json` writes

or, piece by piece: `loop_setup` (seed → layouts → models → controller) →
`simulated_sample` (or any other `Plant`) → `Runner(plant, controller, targets).run()`.
The kernels' mode defaults to `DEFAULT_MODE` (one constant, in `_models.py`).
"""

from ._assignment import (
    MUNKRES_MAX_COUNT,
    AssignmentSolver,
    TargetAssignment,
    assign,
    assignment_cost,
)
from ._constraints import Constraints, zone_peak_rise
from ._controllers import BestOfBatch, Controller, RandomSearch, make_controller
from ._decision import (
    DEFAULT_METHOD,
    ControllerMethod,
    ControllerParams,
    Decision,
)
from ._geometry import nearest_distance, segment_distances
from ._goal_spec import Goal, GoalSpecError, LayoutRing, PairSet, Placement, Stage, goal_from_dict
from ._goals import GoalState, GoalTracker
from ._loop import MEASURED, Runner, RunParams
from ._models import DEFAULT_MODE, clear_flow_models, flow_model, make_models, true_flow_params
from ._mpc import ModelPredictive, dose_ladder
from ._objective import (
    ObjectiveParams,
    min_pair_distance,
    objective,
    pair_distances,
    repulsion_energy,
    rms_distance,
)
from ._pipeline import DecisionPipeline, PipelineParams
from ._placement import PlacedTargets, place, placed_points
from ._reach import action_prefactor, path_distance_cap
from ._recording import RecordedRun, RecordError, RunRecorder, recording_header, scenario_to_dict
from ._replay import ReplayPlant, ReplayResult, ReplayStep, replay_run
from ._results import (
    GoalRecord,
    MemorySink,
    RunStart,
    RunSummary,
    Sink,
    StepRecord,
)
from ._sample import PlantParams, SimulatedSample
from ._sampling import CandidateSampler
from ._scenario import (
    LAYOUT_FIELDS,
    SCENARIO_FIELDS,
    LayoutGrid,
    LayoutRandom,
    Scenario,
    ScenarioError,
    builtin_scenarios,
    layout_positions,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)
from ._setup import LoopSetup, loop_setup, simulated_sample
from ._simulate import simulate_scenario
from ._temperature import peak_rise
from ._transport import TransportPath, ring_positions
from ._zones import Zone

__all__ = [
    "DEFAULT_METHOD",
    "DEFAULT_MODE",
    "LAYOUT_FIELDS",
    "MEASURED",
    "MUNKRES_MAX_COUNT",
    "SCENARIO_FIELDS",
    "AssignmentSolver",
    "BestOfBatch",
    "CandidateSampler",
    "Constraints",
    "Controller",
    "ControllerMethod",
    "ControllerParams",
    "Decision",
    "DecisionPipeline",
    "Goal",
    "GoalRecord",
    "GoalSpecError",
    "GoalState",
    "GoalTracker",
    "LayoutGrid",
    "LayoutRandom",
    "LayoutRing",
    "LoopSetup",
    "MemorySink",
    "ModelPredictive",
    "ObjectiveParams",
    "PairSet",
    "PipelineParams",
    "PlacedTargets",
    "Placement",
    "PlantParams",
    "RandomSearch",
    "RecordError",
    "RecordedRun",
    "ReplayPlant",
    "ReplayResult",
    "ReplayStep",
    "RunParams",
    "RunRecorder",
    "RunStart",
    "RunSummary",
    "Runner",
    "Scenario",
    "ScenarioError",
    "SimulatedSample",
    "Sink",
    "Stage",
    "StepRecord",
    "TargetAssignment",
    "TransportPath",
    "Zone",
    "action_prefactor",
    "assign",
    "assignment_cost",
    "builtin_scenarios",
    "clear_flow_models",
    "dose_ladder",
    "flow_model",
    "goal_from_dict",
    "layout_positions",
    "load_scenario",
    "loop_setup",
    "make_controller",
    "make_models",
    "min_pair_distance",
    "nearest_distance",
    "objective",
    "pair_distances",
    "parse_scenario",
    "path_distance_cap",
    "peak_rise",
    "place",
    "placed_points",
    "recording_header",
    "replay_run",
    "repulsion_energy",
    "ring_positions",
    "rms_distance",
    "scenario_from_dict",
    "scenario_to_dict",
    "segment_distances",
    "simulate_scenario",
    "simulated_sample",
    "true_flow_params",
    "zone_peak_rise",
]
