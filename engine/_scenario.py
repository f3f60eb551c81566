"""Scenario files: TOML in, a validated `Scenario` out (schema of issue 3, extended).

Every key is checked: unknown keys, wrong types and out-of-range values raise
`ScenarioError` naming the field (``controller.max_candidates``), syntax errors give the
line. Built-in scenarios live beside this module in ``scenarios/*.toml`` and load by name.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from tvflow.core import (
    GOAL_OBJECTIVE_KEYS,
    GOAL_TARGET_KEYS,
    GOAL_TOP_KEYS,
    Goal,
    goal_from_dict,
)
from tvflow.kernels import FlowParams, Mode

from ._assignment import TargetAssignment
from ._controller import controller_class
from ._decision import DEFAULT_METHOD, ControllerParams
from ._loop import MEASURED, RunParams
from ._models import DEFAULT_MODE, true_flow_params
from ._objective import ObjectiveParams
from ._pipeline import PipelineParams
from ._sample import PlantParams
from ._scenario_reader import (
    SCENARIO_FIELDS,
    TOP_FIELDS,
    LayoutRandom,
    ScenarioError,
    ScenarioReader,
    layout_count,
    layout_positions,
)
from .calibration import CalibrateMode, CalibrationParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything a simulation run needs, validated.

    Attributes:
        name: a label (the file stem, or the built-in's name).
        description: free text.
        seed: the default seed (`simulate_scenario(seed=...)` overrides it).
        flow: the controller model's flow parameters.
        true_flow: the plant's flow parameters.
        period: the feedback period Δt [s] ([step] duration).
        objective: the objective weights.
        controller: the controller parameters.
        particles: initial layout (positions array, `LayoutRandom` or `LayoutGrid`).
        targets: target layout.
        run: stopping and recording.
        plant: diffusion and detection noise.
        mode: the kernels' mode ("exact", "table" or "map").
        calibration: online calibration of v (`[model] calibrate`, ...).
        pipeline: how a pipelined loop checks its plans (`[run] pipeline_*`).
        assign: how particles are matched to targets, a `TargetAssignment` value:
            "hungarian" (optimal, recomputed every step) or "fixed" (particle i goes to
            target i, for labelled particles).
        goal: placement, pair objectives, paths, stages and zones (`Goal`), or None for
            plain fixed targets; `targets` is then None when the goal needs no layout.
        goal_keys: the goal's keys as given (for recordings), {} without a goal.
        detect_stuck: the loop looks for stuck beads (`[run] detect_stuck`, default
            true; `StuckDetector`).
        model_contacts: the controller re-predicts its best candidates with hard spheres
            of `plant.radius` (`[model] contacts`; method "mpc"), and checks its
            temperature limit on contact-resolved frames. Default false; true where
            `controller.max_temperature_rise` is set and `plant.excluded_volume` is on.
    """

    name: str
    description: str
    seed: int
    flow: FlowParams
    true_flow: FlowParams
    period: float
    objective: ObjectiveParams
    controller: ControllerParams
    particles: object
    targets: object
    run: RunParams
    plant: PlantParams
    mode: str
    calibration: CalibrationParams = field(default_factory=CalibrationParams)
    pipeline: PipelineParams = field(default_factory=PipelineParams)
    assign: str = TargetAssignment.HUNGARIAN.value
    goal: Goal | None = None
    goal_keys: dict = field(default_factory=dict)
    detect_stuck: bool = True
    model_contacts: bool = False


def scenario_from_dict(
    data: dict, *, source: str = "<scenario>", name: str | None = None
) -> Scenario:
    """Validate a parsed scenario mapping (the TOML document as a dict)."""
    r = ScenarioReader(source)
    if not isinstance(data, dict):
        raise r.fail("a scenario must be a table")
    r.keys(data, TOP_FIELDS, "")
    seed = r.integer(data.get("seed", 0), "seed", lo=0)
    label = r.string(data.get("name", name or Path(source).stem), "name")
    description = r.string(data.get("description", ""), "description")
    flow, period = _flow_and_period(r, data)
    obj_t = r.table(data, "objective")
    r.keys(obj_t, SCENARIO_FIELDS["objective"], "objective")
    obj_t = {k: v for k, v in obj_t.items() if k not in GOAL_OBJECTIVE_KEYS}
    for key, value in obj_t.items():
        r.number(value, f"objective.{key}")
    objective = r.build(ObjectiveParams, obj_t, "objective")
    controller = _controller(r, data, flow, period)
    particles, targets, assign_mode = _layouts(r, data)
    run_t = r.table(data, "run")
    r.keys(run_t, SCENARIO_FIELDS["run"], "run")
    run, plant, pipeline = _run(r, run_t, r.table(data, "particles"), period)
    r.indices(plant.stuck, "run.stuck", size=layout_count(particles))
    detect_stuck = r.boolean(run_t.get("detect_stuck", True), "run.detect_stuck")
    goal, goal_keys = _goal(
        r, data, targets, layout_count(particles), run.stop_rms, assign_mode, plant.radius
    )
    if goal is not None and not controller_class(controller.method).hard_constraints:
        if goal.zones or any(st.apart for st in goal.stages):
            raise r.fail(
                f"objective.apart and [[zones]] need controller.method = 'mpc' (a "
                f"controller that keeps hard constraints), got {controller.method!r}"
            )
    mode, calibration = _model(r, data)
    # Under a temperature limit on hard spheres a program's later segments start where
    # contacts put the beads, and the limit is checked where contacts push them.
    knows = hasattr(controller_class(controller.method), "set_contacts")
    cool = knows and controller.max_temperature_rise is not None and plant.excluded_volume
    contacts = r.boolean(r.table(data, "model").get("contacts", cool), "model.contacts")
    if contacts and not knows:
        raise r.fail(f"model.contacts needs controller.method = 'mpc', got {controller.method!r}")
    return Scenario(
        name=label,
        description=description,
        seed=seed,
        flow=flow,
        true_flow=_true_flow(r, run_t, flow),
        period=period,
        objective=objective,
        controller=controller,
        particles=particles,
        targets=targets,
        run=run,
        plant=plant,
        mode=mode,
        calibration=calibration,
        pipeline=pipeline,
        assign=assign_mode,
        goal=goal,
        goal_keys=goal_keys,
        detect_stuck=detect_stuck,
        model_contacts=contacts,
    )


def _flow_and_period(r: ScenarioReader, data: dict) -> tuple[FlowParams, float]:
    """[flow] and [step] duration [s], which must hold at least one scan."""
    flow_t = r.table(data, "flow")
    r.keys(flow_t, SCENARIO_FIELDS["flow"], "flow")
    for key, value in flow_t.items():
        if key != "amplitude":
            r.number(value, f"flow.{key}")
    flow = r.build(FlowParams, flow_t, "flow")
    step_t = r.table(data, "step")
    r.keys(step_t, SCENARIO_FIELDS["step"], "step")
    period = r.number(step_t.get("duration", 3.35), "step.duration", lo=0.0, lo_open=True)
    if flow.scan_count(period) < 1:
        raise r.fail(
            f"step.duration = {period:g} s holds no scan at f = {flow.scan_frequency:g} Hz"
        )
    return flow, period


def _controller(r: ScenarioReader, data: dict, flow: FlowParams, period: float):
    """[controller] as `ControllerParams`; its durations [s] in (0, period], each a scan."""
    ctl_t = dict(r.table(data, "controller"))
    r.keys(ctl_t, SCENARIO_FIELDS["controller"], "controller")
    if "method" in ctl_t:
        r.string(ctl_t["method"], "controller.method")
    else:
        ctl_t["method"] = DEFAULT_METHOD
    for key, lo in (("segments", 1), ("horizon", 1), ("max_candidates", 1), ("batch", 1)):
        if key in ctl_t:
            r.integer(ctl_t[key], f"controller.{key}", lo=lo)
    if "max_temperature_rise" in ctl_t:
        r.number(
            ctl_t["max_temperature_rise"], "controller.max_temperature_rise", lo=0.0, lo_open=True
        )
    for key in ("required_improvement", "min_path_distance", "distance_cap_factor"):
        if key in ctl_t:
            r.number(ctl_t[key], f"controller.{key}")
    if "repulsion_frames" in ctl_t:
        r.integer(ctl_t["repulsion_frames"], "controller.repulsion_frames", lo=0)
    if "window" in ctl_t:
        ctl_t["window"] = r.window(ctl_t["window"], "controller.window")
    if "durations" in ctl_t:
        durs = ctl_t["durations"]
        if not isinstance(durs, list) or not durs:
            raise r.fail(f"controller.durations must be a non-empty list of seconds, got {durs!r}")
        ctl_t["durations"] = tuple(
            r.number(d, f"controller.durations[{i}]", lo=0.0, hi=period, lo_open=True)
            for i, d in enumerate(durs)
        )
        for i, d in enumerate(ctl_t["durations"]):
            if flow.scan_count(d) < 1:
                raise r.fail(f"controller.durations[{i}] = {d:g} s holds no scan")
    if "distance_cap" in ctl_t:
        r.boolean(ctl_t["distance_cap"], "controller.distance_cap")
    controller = r.build(ControllerParams, ctl_t, "controller")
    try:
        controller_class(controller.method)  # a plug-in must be a Controller subclass
    except ValueError as exc:
        raise r.fail(str(exc)) from None
    return controller


def _layouts(r: ScenarioReader, data: dict):
    """(particles, targets or None, assign mode) of [particles] and [targets]."""
    if "particles" not in data:
        raise r.fail("[particles] is required")
    particles = r.layout(r.table(data, "particles"), "particles")
    targets_t = r.table(data, "targets")
    goal_given = bool(GOAL_TOP_KEYS & set(data)) or bool(
        GOAL_OBJECTIVE_KEYS & set(r.table(data, "objective"))
    )
    if "targets" not in data and not goal_given:
        raise r.fail("[targets] is required (unless pair objectives or stages give the goal)")
    goal_given = goal_given or bool(GOAL_TARGET_KEYS & set(targets_t))
    targets = r.layout(targets_t, "targets", optional=goal_given)
    assign = targets_t.get("assign", TargetAssignment.HUNGARIAN.value)
    assign_mode = r.choice(r.string(assign, "targets.assign"), TargetAssignment, "targets.assign")
    n_p = layout_count(particles)
    if not goal_given and n_p != layout_count(targets):
        n_t = layout_count(targets)
        raise r.fail(f"particles and targets differ in count: {n_p} particles, {n_t} targets")
    return particles, targets, assign_mode


def _run(r: ScenarioReader, run_t: dict, particles_t: dict, period: float):
    """(RunParams, PlantParams, PipelineParams) of [run] (and the beads' sizes of [particles])."""
    run_kw: dict[str, object] = {}
    plant_kw: dict[str, object] = {}
    for key in ("max_steps", "max_stalled_steps"):
        if key in run_t:
            run_kw[key] = r.integer(run_t[key], f"run.{key}", lo=0)
    if "stop_rms" in run_t:
        run_kw["stop_rms"] = r.number(run_t["stop_rms"], "run.stop_rms", lo=0.0)
    if "latency" in run_t:
        latency = r.number(run_t["latency"], "run.latency", lo=0.0)
        if latency > period:
            raise r.fail(f"run.latency must not exceed the period {period:g} s, got {latency!r}")
        run_kw["latency"] = latency
    if "record_every" in run_t:
        run_kw["record_every"] = r.integer(run_t["record_every"], "run.record_every", lo=1)
    if "pipeline" in run_t:
        run_kw["pipeline"] = r.boolean(run_t["pipeline"], "run.pipeline")
    pipe_kw: dict[str, object] = {}
    if "pipeline_tolerance" in run_t:
        pipe_kw["tolerance"] = r.number(
            run_t["pipeline_tolerance"], "run.pipeline_tolerance", lo=0.0
        )
    if "pipeline_reserve" in run_t:
        reserve = r.number(run_t["pipeline_reserve"], "run.pipeline_reserve", lo=0.0)
        if reserve >= period:
            raise r.fail(
                f"run.pipeline_reserve must be below the period {period:g} s, got {reserve!r}"
            )
        pipe_kw["reserve"] = reserve
    if "decision_time" in run_t:
        v = run_t["decision_time"]
        run_kw["decision_time"] = (
            v
            if v == MEASURED
            else r.number(v, f"run.decision_time (seconds or {MEASURED!r})", lo=0.0)
        )
    for key in ("diffusion", "detection_noise"):
        if key in run_t:
            plant_kw[key] = r.number(run_t[key], f"run.{key}", lo=0.0)
    for key, lo in (("diffusion_substeps", 1), ("frames_per_step", 0)):
        if key in run_t:
            plant_kw[key] = r.integer(run_t[key], f"run.{key}", lo=lo)
    if "excluded_volume" in run_t:
        plant_kw["excluded_volume"] = r.boolean(run_t["excluded_volume"], "run.excluded_volume")
    if "stuck" in run_t:
        plant_kw["stuck"] = r.indices(run_t["stuck"], "run.stuck")
    if "stuck_fraction" in run_t:
        plant_kw["stuck_fraction"] = r.number(
            run_t["stuck_fraction"], "run.stuck_fraction", lo=0.0, hi=1.0, hi_open=True
        )
    plant_kw.update(_bead_sizes(r, particles_t))
    run = r.build(RunParams, run_kw, "run")
    plant = r.build(PlantParams, plant_kw, "run")
    return run, plant, PipelineParams(**pipe_kw)  # type: ignore[arg-type]


def _bead_sizes(r: ScenarioReader, particles_t: dict) -> dict[str, float]:
    """[particles] radius > 0 and radius_sd >= 0 [µm], where given."""
    out = {}
    if "radius" in particles_t:
        out["radius"] = r.number(particles_t["radius"], "particles.radius", lo=0.0)
        if out["radius"] == 0:
            raise r.fail("particles.radius must be > 0 µm, got 0")
    if "radius_sd" in particles_t:
        out["radius_sd"] = r.number(particles_t["radius_sd"], "particles.radius_sd", lo=0.0)
    return out


def _true_flow(r: ScenarioReader, run_t: dict, flow: FlowParams) -> FlowParams:
    """The plant's flow: `flow` with [run] true_velocity_factor / true_amplitude."""
    tv = run_t.get("true_velocity_factor")
    if tv is not None:
        tv = r.number(tv, "run.true_velocity_factor", lo=0.0, lo_open=True)
    ta = run_t.get("true_amplitude")
    if ta is not None:
        ta = r.string(ta, "run.true_amplitude")
    try:
        return true_flow_params(flow, velocity_factor=tv, amplitude=ta)
    except ValueError as exc:
        raise r.fail(str(exc).replace("FlowParams.amplitude", "run.true_amplitude")) from None


def _model(r: ScenarioReader, data: dict) -> tuple[str, CalibrationParams]:
    """(trajectory mode, online-calibration settings) of [model]."""
    model_t = r.table(data, "model")
    r.keys(model_t, SCENARIO_FIELDS["model"], "model")
    mode = r.choice(r.string(model_t.get("mode", DEFAULT_MODE), "model.mode"), Mode, "model.mode")
    cal_kw: dict[str, object] = {}
    if "calibrate" in model_t:
        cal = r.string(model_t["calibrate"], "model.calibrate")
        cal_kw["calibrate"] = r.choice(cal, CalibrateMode, "model.calibrate")
    for key in ("initial_velocity_factor", "forgetting_time"):
        if key in model_t:
            cal_kw[key] = r.number(model_t[key], f"model.{key}", lo=0.0, lo_open=True)
    if "calibration_tolerance" in model_t:
        cal_kw["tolerance"] = r.number(
            model_t["calibration_tolerance"], "model.calibration_tolerance", lo=0.0, lo_open=True
        )
    if "estimate_drift" in model_t:
        cal_kw["estimate_drift"] = r.boolean(model_t["estimate_drift"], "model.estimate_drift")
    return mode, CalibrationParams(**cal_kw)  # type: ignore[arg-type]


def _goal(
    r: ScenarioReader,
    data: dict,
    targets,
    count: int,
    stop_rms: float,
    assign_mode: str,
    radius: float,
):
    """(Goal or None, the goal's keys as given) of a scenario mapping; the goal's beads have
    the sample's nominal `radius` [µm] (contact distances are sums of radii)."""
    if isinstance(targets, LayoutRandom) and goal_given_keys(data):
        raise r.fail(
            "targets.random cannot carry placement, paths or pairs: use positions, grid or ring"
        )
    pattern = None if targets is None else layout_positions(targets, np.random.default_rng(0))
    goal = r.validated(
        goal_from_dict,
        data,
        particle_count=count,
        pattern=pattern,
        stop_rms=stop_rms,
        fixed_assignment=assign_mode == TargetAssignment.FIXED.value,
        radii=radius,
    )
    return goal, goal_given_keys(data)


def goal_given_keys(data: dict) -> dict:
    """The goal's keys of a scenario mapping (empty without any)."""
    out: dict = {k: data[k] for k in GOAL_TOP_KEYS if k in data}
    tgt = {k: v for k, v in (data.get("targets") or {}).items() if k in GOAL_TARGET_KEYS}
    obj = {k: v for k, v in (data.get("objective") or {}).items() if k in GOAL_OBJECTIVE_KEYS}
    if tgt:
        out["targets"] = tgt
    if obj:
        out["objective"] = obj
    return out


def parse_scenario(text: str, *, source: str = "<string>", name: str | None = None) -> Scenario:
    """Parse and validate scenario TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        # tomllib reports "(at line L, column C)".
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    return scenario_from_dict(data, source=source, name=name)


def builtin_scenarios() -> tuple[str, ...]:
    """Names of the built-in scenarios."""
    folder = resources.files("tvflow.engine") / "scenarios"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def load_scenario(source: str | Path) -> Scenario:
    """A scenario from a TOML file path, or a built-in by name (e.g. "grid3x3-approach")."""
    path = Path(source)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"no scenario file {str(path)!r}")
        return parse_scenario(path.read_text(encoding="utf-8"), source=str(path), name=path.stem)
    names = builtin_scenarios()
    if str(source) not in names:
        raise ScenarioError(
            f"{source!r} is neither a .toml file nor a built-in scenario "
            f"(built-ins: {', '.join(names)})"
        )
    res = resources.files("tvflow.engine") / "scenarios" / f"{source}.toml"
    return parse_scenario(
        res.read_text(encoding="utf-8"), source=f"{source}.toml", name=str(source)
    )
