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

Controllers are plug-ins: `Controller` is their base, `[controller] method` names a
registered one ("mpc", "best-of-batch", "random-search", `register_controller`) or a
class of one's own, "package.module:Class" (docs/controllers.md). Goals beyond fixed
targets (placement, pairs, transport paths, stages, zones) are `tvflow.engine.goals`,
velocity calibration is `tvflow.engine.calibration`; sweeps and tuning are
`tvflow.studies`.
"""

from ._assignment import assign
from ._controller import Controller, make_controller
from ._decision import DEFAULT_METHOD, ControllerParams, Decision
from ._latency import LatencyCompensation
from ._loop import MEASURED, Runner, RunParams
from ._map_builds import MapBuilds
from ._models import clear_flow_models, flow_model
from ._objective import ObjectiveParams, min_pair_distance, objective, pair_distances, rms_distance
from ._pipeline import PipelineParams
from ._reach import path_distance_cap
from ._recording import RecordedRun, RecordError, RunRecorder, recording_header
from ._registry import register_controller
from ._replay import replay_run
from ._results import GoalRecord, MemorySink, RunStart, RunSummary, Sink, StepRecord
from ._sample import PlantParams, SimulatedSample
from ._scenario import (
    Scenario,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)
from ._scenario_reader import (
    LAYOUT_FIELDS,
    SCENARIO_FIELDS,
    LayoutGrid,
    ScenarioError,
    layout_positions,
)
from ._setup import LoopSetup, loop_setup, simulated_sample
from ._simulate import simulate_scenario
from ._temperature import peak_rise

__all__ = [
    "DEFAULT_METHOD",
    "LAYOUT_FIELDS",
    "MEASURED",
    "SCENARIO_FIELDS",
    "Controller",
    "ControllerParams",
    "Decision",
    "GoalRecord",
    "LatencyCompensation",
    "LayoutGrid",
    "LoopSetup",
    "MapBuilds",
    "MemorySink",
    "ObjectiveParams",
    "PipelineParams",
    "PlantParams",
    "RecordError",
    "RecordedRun",
    "RunParams",
    "RunRecorder",
    "RunStart",
    "RunSummary",
    "Runner",
    "Scenario",
    "ScenarioError",
    "SimulatedSample",
    "Sink",
    "StepRecord",
    "assign",
    "builtin_scenarios",
    "clear_flow_models",
    "flow_model",
    "layout_positions",
    "load_scenario",
    "loop_setup",
    "make_controller",
    "min_pair_distance",
    "objective",
    "pair_distances",
    "parse_scenario",
    "path_distance_cap",
    "peak_rise",
    "recording_header",
    "register_controller",
    "replay_run",
    "rms_distance",
    "scenario_from_dict",
    "simulate_scenario",
    "simulated_sample",
]
