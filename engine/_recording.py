"""Recording a run as JSONL, and reading it back (`tvflow simulate|run --record`, `replay`).

File layout, one JSON object per line, each flushed as written (a crash or Ctrl-C loses
nothing already done):

- ``{"type": "header", "format": "tvflow-run", "version": 1, ...}``: everything a replay
  needs: ``scenario`` (the scenario as a dict, `scenario_from_dict` reads it back),
  ``seed``, ``mode``, ``flow`` and ``true_flow`` (the model's and the plant's flow
  parameters, velocity factor included), ``velocity_factor``, ``controller``,
  ``objective``, ``period_s``, ``run``, ``targets_um``, ``initial_positions_um``,
  ``initial_observed_um``, ``half_length_um``, ``window_um``, ``method``, ``command``,
  ``rng`` (how the controller's stream is seeded), ``info`` and ``pixel_to_sample`` (the
  camera's pixel → µm affine (2, 3), null without a camera).
- one ``{"type": "step", ...}`` per step: ``step``, ``time_s``, ``observed_um`` (what the
  decision was made on), ``true_positions_um`` (null where unknown), ``fresh`` (null: all
  fresh), ``assignment``, ``decision`` (``segments``: a list of {``centre``, ``angle``,
  ``length``, ``duration``, ``scan_count``}, one element today, empty when idle; and
  ``applied``, ``predicted_objective``, ``current_objective``,
  ``candidates_evaluated``, ``accepted_index``), ``predicted_positions_um`` (where the
  chosen path should take the particles, in the order of ``observed_um``), ``rms_um``,
  ``rms_observed_um``, ``objective``, ``path_distance_um``, ``min_pair_distance_um``,
  ``elapsed_s``, ``decision_ms``, ``decision_time_s``, ``detection_ms``, ``busy_s``,
  ``overrun``, ``warnings``, ``stuck`` (the beads found stuck so far, `StuckDetector`);
  with a frames store (`tvflow run --frames`) also
  ``frame_index``, the step's frame in it (null: dropped).
- a served session (`tvflow serve --record`) also has one ``{"type": "targets", ...}`` line
  before the first step and before each step whose frame came under a new `targets`
  message of the client: ``step`` (the first step it steers), ``positions_um`` (the
  message's targets, [] where its goal keys alone give them), ``goal`` (its goal keys as
  sent: placement, anchor, path, assign, contact, apart, stages, zones; null without) and
  ``stop_rms_um`` (a stage's stop RMS where it gives none). A replay hands each to the
  controller from that step on, as the bridge did.
- ``{"type": "end", ...}``: the `RunSummary.to_dict()` keys, plus ``final_observed_um``.

Non-finite numbers are written as null.

The controller's random stream is NOT stored per step: it is one continuous stream seeded
from the header's seed, so a replay re-decides the steps in order and, with the same
controller, consumes it exactly as the run did (``rng``: "sequential").
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO

import numpy as np
from tvflow.core import LayoutRing, TvflowValueError, segments_json

from ._results import RunStart, RunSummary, StepRecord

FORMAT = "tvflow-run"
VERSION = 1


def _clean(x):
    """JSON-ready: arrays to lists, non-finite floats to None, tuples to lists."""
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _fields(obj) -> dict:
    """A dataclass's fields as a dict, None values left out (TOML has no null)."""
    return {k: _clean(v) for k, v in dataclasses.asdict(obj).items() if v is not None}


def _layout(layout) -> dict:
    from ._scenario_reader import LayoutGrid, LayoutRandom

    if layout is None:
        return {}
    if isinstance(layout, LayoutRing):
        return {"ring": _fields(layout)}
    if isinstance(layout, LayoutGrid):
        return {"grid": _fields(layout)}
    if isinstance(layout, LayoutRandom):
        return {"random": _fields(layout)}
    return {"positions": _clean(np.asarray(layout, dtype=np.float64))}


def scenario_to_dict(scenario) -> dict:
    """The scenario as the dict `scenario_from_dict` validates (a TOML document's shape).

    ``scenario_from_dict(scenario_to_dict(s))`` gives a scenario equal to `s` field by field.
    """
    run = {
        k: v
        for k, v in _fields(scenario.run).items()
        if k in ("max_steps", "stop_rms", "max_stalled_steps", "decision_time", "record_every")
    }
    plant = _fields(scenario.plant)
    bead = {k: plant.pop(k) for k in ("radius", "radius_sd")}  # [particles] keys
    run.update(plant)
    if scenario.true_flow.velocity_factor != scenario.flow.velocity_factor:
        run["true_velocity_factor"] = scenario.true_flow.velocity_factor
    if scenario.true_flow.amplitude != scenario.flow.amplitude:
        run["true_amplitude"] = scenario.true_flow.amplitude
    run["stuck"] = list(scenario.plant.stuck)
    run["detect_stuck"] = bool(scenario.detect_stuck)
    if scenario.run.pipeline is not None:
        run["pipeline"] = bool(scenario.run.pipeline)
    if scenario.run.latency:
        run["latency"] = scenario.run.latency
    pipe = scenario.pipeline
    run["pipeline_tolerance"] = pipe.tolerance
    if pipe.reserve is not None:
        run["pipeline_reserve"] = pipe.reserve
    model: dict = {"mode": scenario.mode}
    cal = scenario.calibration
    if cal.calibrate is not None:
        model["calibrate"] = cal.calibrate
    for key, value in (
        ("initial_velocity_factor", cal.initial_velocity_factor),
        ("forgetting_time", cal.forgetting_time),
    ):
        if value is not None:
            model[key] = value
    model["calibration_tolerance"] = cal.tolerance
    model["estimate_drift"] = cal.estimate_drift
    model["contacts"] = bool(scenario.model_contacts)
    return {
        "name": scenario.name,
        "description": scenario.description,
        "seed": int(scenario.seed),
        "flow": _fields(scenario.flow),
        "step": {"duration": float(scenario.period)},
        "objective": {
            **_fields(scenario.objective),
            **_clean(scenario.goal_keys.get("objective", {})),
        },
        "controller": _fields(scenario.controller),
        "particles": {**_layout(scenario.particles), **bead},
        "targets": {
            **_layout(scenario.targets),
            "assign": scenario.assign,
            **scenario.goal_keys.get("targets", {}),
        },
        "run": run,
        "model": model,
        **_goal_keys(scenario.goal_keys),
    }


def _goal_keys(keys: dict) -> dict:
    """The goal's top-level keys (stages, zones) and [objective] pairs, as given."""
    return {k: _clean(v) for k, v in keys.items() if k not in ("targets", "objective")}


def recording_header(
    scenario,
    *,
    seed: int,
    mode: str | None = None,
    command: str = "simulate",
    calibrate: str | None = None,
    pipeline: bool | None = None,
    **info,
) -> dict:
    """The settings part of a recording's header (what `RunRecorder` writes first).

    `calibrate` ("online"/"off") and `pipeline` are the run's resolved settings (command
    defaults applied), so that a replay re-decides the way the run did; None: the
    scenario's, with `tvflow simulate`'s defaults.
    """
    if calibrate is None:
        calibrate = scenario.calibration.calibrate or "off"
    if pipeline is None:
        pipeline = scenario.run.pipelined
    return {
        "command": command,
        "calibrate": calibrate,
        "pipeline": bool(pipeline),
        "scenario": scenario_to_dict(scenario),
        "seed": int(seed),
        "mode": mode or scenario.mode,
        "flow": _fields(scenario.flow),
        "true_flow": _fields(scenario.true_flow),
        "velocity_factor": float(scenario.flow.velocity_factor),
        "controller": _fields(scenario.controller),
        "objective": {
            **_fields(scenario.objective),
            **_clean(scenario.goal_keys.get("objective", {})),
        },
        "run": _fields(scenario.run),
        "rng": "sequential",
        "info": _clean(info),
    }


def step_line(record: StepRecord, *, length: float) -> dict:
    """One step of a recording (see the module docstring)."""
    d = record.decision
    return _clean(
        {
            "type": "step",
            "step": record.step,
            "time_s": record.time,
            "observed_um": record.observed,
            "true_positions_um": record.true_positions,
            "fresh": record.fresh,
            "assignment": record.assignment,
            "decision": {
                "segments": segments_json(d, length=length),
                "applied": record.applied,
                "predicted_objective": getattr(d, "predicted_objective", None),
                "current_objective": getattr(d, "current_objective", None),
                "candidates_evaluated": getattr(d, "candidates_evaluated", None),
                "accepted_index": getattr(d, "accepted_index", None),
            },
            "predicted_positions_um": record.predicted_positions,
            "rms_um": record.rms,
            "rms_observed_um": record.rms_observed,
            "objective": record.objective,
            "path_distance_um": record.path_distance,
            "min_pair_distance_um": record.min_pair_distance,
            "elapsed_s": record.elapsed,
            "decision_ms": record.decision_ms,
            "decision_time_s": record.decision_time,
            "detection_ms": record.detection_ms,
            "busy_s": record.busy,
            "overrun": record.overrun,
            "warnings": list(record.warnings),
            "stuck": list(record.stuck),
        }
    )


class RunRecorder:
    """A sink writing the run as JSONL (see the module docstring), each line flushed.

    Args:
        path: the file to write (truncated).
        header: settings for the header line (`recording_header`).
        frame_index: where the step's camera frame was stored (a frames store's
            ``frame_index(step)``, e.g. `tvflow.viz.FrameRecorder`): each step line then
            has ``frame_index`` (null: no frame, or it was dropped).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        header: dict | None = None,
        frame_index: Callable[[int], int | None] | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.header = dict(header or {})
        self.frame_index = frame_index
        self._fh: IO[str] | None = None
        self._length = math.nan

    def on_start(self, start: RunStart) -> None:
        self._fh = open(self.path, "w", encoding="utf-8")
        self._length = 2.0 * start.half_length
        line = {
            "type": "header",
            "format": FORMAT,
            "version": VERSION,
            **self.header,
            "period_s": start.period,
            "targets_um": start.targets,
            "initial_positions_um": start.positions,
            "initial_observed_um": start.observed,
            "half_length_um": start.half_length,
            "window_um": start.window,
            "method": start.method,
            "time_s": start.time,
            "pixel_to_sample": start.pixel_to_sample,
        }
        line.setdefault("info", {})
        line["info"] = {**_clean(start.info), **line["info"]}
        self._write(line)

    def on_step(self, record: StepRecord) -> None:
        line = step_line(record, length=self._length)
        if self.frame_index is not None:
            line["frame_index"] = self.frame_index(record.step)
        self._write(line)

    def on_targets(self, step: int, positions, keys: dict | None, *, stop_rms: float) -> None:
        """A served ``targets`` line (module docstring), between `on_start` and `on_end`:
        in force from step `step` on, its targets [µm] (M, 2) (M = 0: the goal keys give
        them) and its goal keys as sent; `stop_rms` [µm] as the bridge parsed them with."""
        self._write(
            {
                "type": "targets",
                "step": int(step),
                "positions_um": np.asarray(positions, dtype=np.float64).reshape(-1, 2),
                "goal": dict(keys) if keys else None,
                "stop_rms_um": float(stop_rms),
            }
        )

    def on_end(self, summary: RunSummary) -> None:
        if self._fh is None:
            return
        self._write(
            {"type": "end", **summary.to_dict(), "final_observed_um": summary.final_observed}
        )
        self._fh.close()
        self._fh = None

    def _write(self, obj: dict) -> None:
        assert self._fh is not None
        self._fh.write(json.dumps(_clean(obj), allow_nan=False) + "\n")
        self._fh.flush()


class RecordError(TvflowValueError):
    """A recording cannot be read; the message names the file and the line."""


def _array(x, shape_tail=(2,)) -> np.ndarray:
    if x is None:
        return np.full((0, *shape_tail), np.nan)
    return np.array([[np.nan if v is None else v for v in row] for row in x], dtype=np.float64)


def _read_lines(path: str) -> tuple[dict, list[dict], list[tuple[int, dict]], dict | None]:
    """A recording's (header, step lines, served targets lines with the index of the step
    line each precedes, end line or None), checked (`RecordError` naming file and line)."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        raise RecordError(f"cannot read the recording {path!r}: {exc.strerror}") from None
    header: dict | None = None
    steps: list[dict] = []
    served: list[tuple[int, dict]] = []
    end = None
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            if i == len(text.splitlines()):  # a torn last line of a killed run
                break
            raise RecordError(f"{path}:{i}: not JSON ({exc.msg})") from None
        kind = obj.get("type") if isinstance(obj, dict) else None
        if kind == "header":
            header = obj
        elif kind == "step":
            steps.append(obj)
        elif kind == "targets":
            served.append((len(steps), obj))
        elif kind == "end":
            end = obj
        else:
            raise RecordError(f"{path}:{i}: unknown line type {kind!r}")
    if header is None or header.get("format") != FORMAT:
        raise RecordError(f"{path}: not a tvflow run recording (no {FORMAT!r} header line)")
    if header.get("version") != VERSION:
        raise RecordError(
            f"{path}: recording version {header.get('version')!r}, this tvflow reads {VERSION}"
        )
    return header, steps, served, end


@dataclass(frozen=True, eq=False)
class RecordedRun:
    """A recording, read back as arrays (K recorded steps, N particles).

    Attributes:
        path: the file.
        header: the header line (settings) as a dict.
        steps: the step lines as dicts, in order.
        end: the end line, or None (a run that was killed).
        targets: [µm] (N, 2).
        time: [s] (K,), at each observation.
        observed: observed positions each decision was made on [µm] (K, N, 2).
        true_positions: [µm] (K, N, 2), NaN where unknown.
        predicted: predicted positions after each step's chosen scan [µm] (K, N, 2), in the
            order of `observed`; NaN where not recorded.
        applied: a scan ran (K,) bool.
        paths: [cx, cy, θ] of each step's first segment (K, 3), NaN when idle.
        durations: [s] (K,), 0 when idle.
        scan_counts: (K,) int, 0 when idle.
        next_observed: the observation after each step [µm] (K, N, 2): step k+1's, and for
            the last step the end line's `final_observed_um` (NaN if missing).
        served: a served session's ``targets`` lines, each as (the index of the first
            step line it steers, the line), in order; () for other runs.
    """

    path: str
    header: dict
    steps: tuple[dict, ...]
    end: dict | None
    targets: np.ndarray
    time: np.ndarray
    observed: np.ndarray
    true_positions: np.ndarray
    predicted: np.ndarray
    applied: np.ndarray
    paths: np.ndarray
    durations: np.ndarray
    scan_counts: np.ndarray
    next_observed: np.ndarray
    served: tuple[tuple[int, dict], ...] = ()

    @property
    def step_count(self) -> int:
        return len(self.steps)

    @classmethod
    def read(cls, path: str | os.PathLike) -> RecordedRun:
        """Read and check a recording (`RecordError` naming the file and line if bad)."""
        path = os.fspath(path)
        header, steps, served, end = _read_lines(path)
        targets = _array(header["targets_um"])
        n = len(targets)
        k = len(steps)

        def stack(key):
            return np.array(
                [
                    _array(s.get(key)) if s.get(key) is not None else np.full((n, 2), np.nan)
                    for s in steps
                ]
            ).reshape(k, n, 2)

        observed = stack("observed_um")
        paths = np.full((k, 3), np.nan)
        durations = np.zeros(k)
        counts = np.zeros(k, dtype=np.int64)
        for j, s in enumerate(steps):
            segs = s["decision"]["segments"]
            if segs:
                g = segs[0]
                paths[j] = [g["centre"][0], g["centre"][1], g["angle"]]
                durations[j] = g["duration"]
                counts[j] = g["scan_count"]
        final = None if end is None else end.get("final_observed_um")
        last = _array(final) if final is not None else np.full((n, 2), np.nan)
        nxt = np.concatenate([observed[1:], last.reshape(1, n, 2)]) if k else observed
        return cls(
            path=path,
            header=header,
            steps=tuple(steps),
            end=end,
            targets=targets,
            time=np.array([s["time_s"] for s in steps], dtype=np.float64),
            observed=observed,
            true_positions=stack("true_positions_um"),
            predicted=stack("predicted_positions_um"),
            applied=np.array([bool(s["decision"]["applied"]) for s in steps], dtype=bool),
            paths=paths,
            durations=durations,
            scan_counts=counts,
            next_observed=nxt,
            served=tuple(served),
        )

    def scenario(self):
        """The recorded scenario (validated again)."""
        from ._scenario import scenario_from_dict

        return scenario_from_dict(
            self.header["scenario"],
            source=f"{self.path} (header)",
            name=self.header["scenario"].get("name"),
        )

    def __repr__(self) -> str:
        return f"RecordedRun({self.path!r}, {self.step_count} steps, {len(self.targets)} particles)"
