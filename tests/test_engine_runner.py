"""The one `Runner` on an analytic plant (no kernels): stop reasons, timing and overruns,
glitches, hooks, cancellation and cleanup; and `RunSummary.to_dict()` as the CLI's JSON."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
from tvflow.core import ActOutcome, Observation, StopReason
from tvflow.engine import MemorySink, Runner, RunParams

TARGETS = np.array([[0.0, 0.0], [10.0, 0.0]])


class Glitch(Exception):
    pass


@dataclass(frozen=True)
class Move:
    """An analytic decision: move particle `i` by `delta` [µm] in `duration` [s]."""

    i: int | None
    delta: np.ndarray
    duration: float
    current_objective: float = math.nan

    @property
    def path(self):
        return None if self.i is None else np.array([0.0, 0.0, 0.0])

    @property
    def scan_count(self) -> int:
        return 0 if self.i is None else 1


class HalfwayController:
    """Moves the worst particle halfway to its assigned target; idle within `tolerance`."""

    def __init__(self, *, duration=0.2, tolerance=0.0):
        self.duration, self.tolerance, self.calls = duration, tolerance, 0

    def propose(self, positions, targets, *, assignment):
        self.calls += 1
        err = targets[assignment] - positions
        d = np.linalg.norm(err, axis=1)
        if d.max() <= self.tolerance:
            return Move(None, np.zeros(2), 0.0)
        i = int(np.argmax(d))
        return Move(i, 0.5 * err[i], self.duration, float(np.sqrt(np.mean(d**2))))


class Plant:
    """Positions move exactly as decided; a virtual clock; optional glitches."""

    glitch_errors = (Glitch,)
    half_length = 1.0

    def __init__(self, positions, *, period=1.0, glitch_at=(), act_glitch_at=()):
        self.p = np.array(positions, dtype=float)
        self.period, self.t = period, 0.0
        self.observations = 0
        self.glitch_at, self.act_glitch_at = set(glitch_at), set(act_glitch_at)
        self.acts = 0
        self.events: list[str] = []

    def start(self):
        self.events.append("start")

    def stop(self):
        self.events.append("stop")

    def now(self):
        return self.t

    def sleep_until(self, t):
        self.t = max(self.t, t)

    def observe(self):
        self.observations += 1
        if self.observations in self.glitch_at:
            raise Glitch(f"frame {self.observations} dropped")
        return Observation(positions=self.p + 0.0, fresh=np.ones(len(self.p), bool))

    def act(self, decision, *, decision_time, during=None):
        self.acts += 1
        if self.acts in self.act_glitch_at:
            raise Glitch("scanner hiccup")
        self.t += decision_time + decision.duration
        if decision.i is not None:
            self.p[decision.i] += decision.delta
        return ActOutcome(applied=decision.i is not None)


def _run(plant, controller=None, *, sinks=(), **params):
    params.setdefault("stop_rms", 0.0)
    runner = Runner(
        plant, controller or HalfwayController(), TARGETS, params=RunParams(**params), sinks=sinks
    )
    return runner, runner.run()


def test_steps_follow_the_period_and_the_summary_is_the_records():
    plant = Plant([[-8.0, 0.0], [10.0, 6.0]])
    sink = MemorySink()
    _, s = _run(plant, sinks=[sink], max_steps=5, decision_time=0.1)
    assert s.stop_reason == StopReason.MAX_STEPS.value and s.steps == 5 == len(sink.records)
    assert plant.events == ["start", "stop"] and sink.summary is s
    np.testing.assert_allclose([r.time for r in s.records], np.arange(5) * 1.0)
    assert all(r.elapsed == 1.0 and not r.overrun for r in s.records)
    assert all(r.busy == pytest.approx(0.3) and r.decision_time == 0.1 for r in s.records)
    # rms before each step, and after the last: halving the worst error each time
    errs = np.array([[8.0, 0.0], [0.0, 6.0]])
    want = []
    for _ in range(6):
        want.append(float(np.sqrt(np.mean(np.sum(errs**2, axis=1)))))
        i = int(np.argmax(np.linalg.norm(errs, axis=1)))
        errs[i] *= 0.5
    np.testing.assert_allclose(s.rms_history, want)
    assert s.final_rms == pytest.approx(want[-1])
    np.testing.assert_array_equal(s.final_observed, plant.p)


def test_converged_stops_before_deciding_and_stalled_counts_idle_steps():
    plant = Plant([[0.1, 0.0], [10.0, 0.0]])
    ctl = HalfwayController()
    _, s = _run(plant, ctl, stop_rms=0.5)
    assert (s.stop_reason, s.converged, s.steps, ctl.calls) == ("converged", True, 0, 0)
    _, s = _run(
        Plant([[1.0, 0.0], [10.0, 0.0]]),
        HalfwayController(tolerance=5.0),
        max_steps=50,
        max_stalled_steps=3,
    )
    assert (s.stop_reason, s.steps, s.stalled_steps) == ("stalled", 3, 3)
    assert all(r.stalled and math.isnan(r.path_distance) for r in s.records)


def test_a_long_decision_is_an_overrun_and_delays_the_next_frame():
    plant = Plant([[-8.0, 0.0], [10.0, 6.0]], period=0.5)
    _, s = _run(plant, HalfwayController(duration=0.4), max_steps=3, decision_time=0.3)
    assert s.overruns == 3 and all(r.overrun for r in s.records)
    np.testing.assert_allclose(np.diff([r.time for r in s.records]), 0.7)


def test_glitches_are_skipped_and_counted_until_too_many_in_a_row():
    plant = Plant([[-8.0, 0.0], [10.0, 6.0]], glitch_at={2, 3}, act_glitch_at={4})
    _, s = _run(plant, max_steps=4)
    assert s.steps == 4 and s.glitches == 3 and s.warning_count == 3
    assert [w.split(": ", 1)[1] for w in s.warnings] == [
        "glitch: frame 2 dropped",
        "glitch: frame 3 dropped",
        "glitch: scanner hiccup",
    ]
    broken = Plant([[-8.0, 0.0], [10.0, 6.0]], glitch_at=set(range(2, 99)))
    runner = Runner(broken, HalfwayController(), TARGETS, params=RunParams(max_glitches=3))
    with pytest.raises(Glitch):
        runner.run()
    assert runner.summary.stop_reason == "error" and runner.summary.glitches == 3
    assert runner.summary.steps == 1 and broken.events == ["start", "stop"]


def test_errors_stop_the_plant_end_the_sinks_and_propagate():
    class Boom(HalfwayController):
        def propose(self, positions, targets, *, assignment):
            if self.calls == 2:
                raise RuntimeError("controller crashed")
            return super().propose(positions, targets, assignment=assignment)

    plant, sink = Plant([[-8.0, 0.0], [10.0, 6.0]]), MemorySink()
    runner = Runner(plant, Boom(), TARGETS, params=RunParams(stop_rms=0.0), sinks=[sink])
    with pytest.raises(RuntimeError, match="crashed"):
        runner.run()
    assert plant.events == ["start", "stop"] and sink.summary is runner.summary
    d = runner.summary.to_dict()
    assert (d["stop_reason"], d["steps"], d["error"]) == (
        "error",
        2,
        "RuntimeError: controller crashed",
    )
    assert len(d["rms_history_um"]) == 3


def test_cancel_and_hooks():
    seen = []

    class Hooks:
        def after_observe(self, runner, obs, last):
            seen.append((obs.fresh_count, None if last is None else last.step))

        def before_act(self, runner, obs, decision):
            if len(seen) == 2:  # make step 1 idle, as "never fire blind" would
                return Move(None, np.zeros(2), 0.0)
            if len(seen) == 4:
                runner.cancel()
            return None

    plant = Plant([[-8.0, 0.0], [10.0, 6.0]])
    runner = Runner(
        plant, HalfwayController(), TARGETS, params=RunParams(stop_rms=0.0), hooks=[Hooks()]
    )
    s = runner.run()
    assert s.stop_reason == "cancelled" and s.steps == 4
    assert seen == [(2, None), (2, 0), (2, 1), (2, 2), (2, 3)]
    assert [r.applied for r in s.records] == [True, False, True, True]


def test_bad_targets_and_a_count_mismatch_are_value_errors():
    with pytest.raises(ValueError, match="targets must be finite"):
        Runner(Plant([[0.0, 0.0]]), HalfwayController(), [[np.nan, 0.0]])
    with pytest.raises(ValueError, match="controller must have propose"):
        Runner(Plant([[0.0, 0.0]]), object(), [[0.0, 0.0]])
    runner = Runner(Plant([[0.0, 0.0]]), HalfwayController(), TARGETS)
    with pytest.raises(ValueError, match="shows 1 particles but there are 2 targets"):
        runner.run()
    with pytest.raises(ValueError, match=r"^targets must have shape \(2, 2\), got shape \(1, 2\)$"):
        runner.set_targets([[0.0, 0.0]])
    with pytest.raises(ValueError, match=r"^targets must be finite, got inf at \[1, 0\]$"):
        runner.set_targets([[0.0, 0.0], [np.inf, 0.0]])


CONTRACT_KEYS = {
    "converged",
    "steps",
    "stalled_steps",
    "final_rms_um",
    "rms_history_um",
    "min_pair_distance_um",
    "path_distance_history_um",
    "duration_history_s",
    "decision_ms_median",
    "candidates_median",
    "seed",
    "stop_reason",
    "overruns",
    "glitches",
    "warnings",
    "detection_ms_median",
}
TIMING_KEYS = {"wall_time_s", "decision_ms_history", "decision_ms_median", "decision_ms_max"}


def test_summary_dict_is_json_without_nan_and_has_the_contract_keys():
    _, s = _run(Plant([[-8.0, 0.0], [10.0, 6.0]]), max_steps=2)
    d = s.to_dict()
    assert CONTRACT_KEYS <= set(d)
    json.dumps(d, allow_nan=False)
    assert d["candidates_median"] is None and d["detection_ms_median"] is None
    assert d["steps"] == 2


SCENARIO = """
seed = 2
[flow]
velocity_factor = 9.0
[step]
duration = 0.5
[controller]
method = "random-search"
window = [-30.0, -30.0, 30.0, 30.0]
max_candidates = 256
batch = 128
[particles]
positions = [[-20.0, 12.5], [3.0, -20.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]
[run]
max_steps = 3
diffusion = 0.01
detection_noise = 0.02
[model]
mode = "table"
"""


def test_simulate_scenario_to_dict_is_what_the_cli_writes(tmp_path):
    from tvflow._cli import main
    from tvflow.engine import parse_scenario, simulate_scenario

    f = tmp_path / "two.toml"
    f.write_text(SCENARIO)
    out = tmp_path / "out.json"
    assert main(["simulate", str(f), "--seed", "4", "--json", str(out), "--no-rerun"]) == 0
    cli = json.loads(out.read_text())
    api = simulate_scenario(parse_scenario(SCENARIO, source=str(f), name="two"), seed=4)
    mine = json.loads(json.dumps(api.to_dict(), allow_nan=False))
    assert set(cli) == set(mine) and CONTRACT_KEYS <= set(cli)
    assert {k: v for k, v in cli.items() if k not in TIMING_KEYS} == {
        k: v for k, v in mine.items() if k not in TIMING_KEYS
    }
