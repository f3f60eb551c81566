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
from ._controllers import BestOfBatch, Controller, RandomSearch, make_controller
from ._decision import (
    DEFAULT_METHOD,
    ControllerMethod,
    ControllerParams,
    Decision,
    ScanSegment,
)
from ._geometry import nearest_distance, segment_distances
from ._loop import MEASURED, Runner, RunParams, run_loop
from ._models import DEFAULT_MODE, flow_model, make_models, true_flow_params
from ._mpc import ModelPredictive, dose_ladder
from ._objective import (
    ObjectiveParams,
    min_pair_distance,
    objective,
    pair_distances,
    repulsion_energy,
    rms_distance,
)
from ._online_calibration import (
    CalibratedProposer,
    CalibrateMode,
    CalibrationParams,
    OnlineCalibration,
    ScanPredictor,
    model_with_velocity_factor,
)
from ._pipeline import DecisionPipeline, PipelineParams
from ._plant import ActOutcome, Observation, Plant
from ._reach import action_prefactor, path_distance_cap
from ._record import RecordedRun, RecordError, RunRecorder, recording_header, scenario_to_dict
from ._records import (
    NORMAL_ENDS,
    MemorySink,
    RunResult,
    RunStart,
    RunSummary,
    Sink,
    StepRecord,
    StopReason,
)
from ._replay import ReplayPlant, ReplayResult, ReplayStep, replay_run
from ._sampling import CandidateSampler
from ._scenario import (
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
from ._simulation import PlantParams, SimulatedSample, StepOutcome
from ._summary import run_summary
from ._sweep import (
    WALL_CLOCK_FIELDS,
    SweepError,
    SweepMetrics,
    SweepRun,
    SweepSpec,
    aggregate_rows,
    apply_overrides,
    load_sweep,
    parse_sweep,
)
from ._sweep_run import SweepProgress, SweepResult, run_one, run_sweep
from ._temperature import peak_rise
from ._tune import TuneParam, TuneResult, TuneSpec, load_tune, run_tune, scenario_snippet
from ._velocity_estimator import EstimatorUpdate, VelocityEstimator
from ._velocity_fit import (
    CalibrationError,
    CalibrationStep,
    VelocityFit,
    fit_recording,
    fit_velocity_factor,
    steps_from_recording,
    steps_from_records,
)

__all__ = [
    "DEFAULT_METHOD",
    "DEFAULT_MODE",
    "MEASURED",
    "MUNKRES_MAX_COUNT",
    "NORMAL_ENDS",
    "WALL_CLOCK_FIELDS",
    "ActOutcome",
    "AssignmentSolver",
    "BestOfBatch",
    "CalibrateMode",
    "CalibratedProposer",
    "CalibrationError",
    "CalibrationParams",
    "CalibrationStep",
    "CandidateSampler",
    "Controller",
    "ControllerMethod",
    "ControllerParams",
    "Decision",
    "DecisionPipeline",
    "EstimatorUpdate",
    "LayoutGrid",
    "LayoutRandom",
    "LoopSetup",
    "MemorySink",
    "ModelPredictive",
    "ObjectiveParams",
    "Observation",
    "OnlineCalibration",
    "PipelineParams",
    "Plant",
    "PlantParams",
    "RandomSearch",
    "RecordError",
    "RecordedRun",
    "ReplayPlant",
    "ReplayResult",
    "ReplayStep",
    "RunParams",
    "RunRecorder",
    "RunResult",
    "RunStart",
    "RunSummary",
    "Runner",
    "ScanPredictor",
    "ScanSegment",
    "Scenario",
    "ScenarioError",
    "SimulatedSample",
    "Sink",
    "StepOutcome",
    "StepRecord",
    "StopReason",
    "SweepError",
    "SweepMetrics",
    "SweepProgress",
    "SweepResult",
    "SweepRun",
    "SweepSpec",
    "TargetAssignment",
    "TuneParam",
    "TuneResult",
    "TuneSpec",
    "VelocityEstimator",
    "VelocityFit",
    "action_prefactor",
    "aggregate_rows",
    "apply_overrides",
    "assign",
    "assignment_cost",
    "builtin_scenarios",
    "dose_ladder",
    "fit_recording",
    "fit_velocity_factor",
    "flow_model",
    "layout_positions",
    "load_scenario",
    "load_sweep",
    "load_tune",
    "loop_setup",
    "make_controller",
    "make_models",
    "min_pair_distance",
    "model_with_velocity_factor",
    "nearest_distance",
    "objective",
    "pair_distances",
    "parse_scenario",
    "parse_sweep",
    "path_distance_cap",
    "peak_rise",
    "recording_header",
    "replay_run",
    "repulsion_energy",
    "rms_distance",
    "run_loop",
    "run_one",
    "run_summary",
    "run_sweep",
    "run_tune",
    "scenario_from_dict",
    "scenario_snippet",
    "scenario_to_dict",
    "segment_distances",
    "simulate_scenario",
    "simulated_sample",
    "steps_from_recording",
    "steps_from_records",
    "true_flow_params",
]
