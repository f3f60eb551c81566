"""Pipelined decisions: step timing, plan checks and re-decisions on the simulated sample."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from tvflow.engine import (
    PipelineParams,
    RunParams,
    ScenarioError,
    loop_setup,
    parse_scenario,
    simulate_scenario,
)

TEXT = """
seed = 5
[flow]
velocity_factor = {v}
[step]
duration = 0.5
[controller]
method = "best-of-batch"
durations = [0.1, 0.4]
window = [-40.0, -40.0, 40.0, 40.0]
max_candidates = 256
batch = 256
[particles]
positions = [[-20.0, 12.0], [14.0, -15.0], [18.0, 16.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]
[run]
max_steps = {steps}
stop_rms = 0.0
max_stalled_steps = 0
decision_time = {tau}
true_velocity_factor = {v_true}
{extra}
[model]
mode = "table"
"""


def scenario(*, v=6.0, v_true=6.0, steps=6, tau=0.3, extra=""):
    return parse_scenario(
        TEXT.format(v=v, v_true=v_true, steps=steps, tau=tau, extra=extra), source="p.toml"
    )


def test_pipelined_steps_last_max_of_scan_and_decision():
    """With a fixed 0.3 s decision: serial steps take 0.3 + d, pipelined max(T, d, 0.3)."""
    serial = simulate_scenario(scenario(extra="pipeline = false"))
    piped = simulate_scenario(scenario(extra="pipeline = true"))
    for rec in serial.records:
        d = rec.decision.duration
        assert rec.elapsed == pytest.approx(max(0.5, 0.3 + d))
        assert rec.overrun == (0.3 + d > 0.5)
    assert any(r.overrun for r in serial.records)
    first, *rest = piped.records
    # The first step has no plan yet: a full, serial decision.
    assert first.elapsed == pytest.approx(max(0.5, 0.3 + max(first.decision.duration, 0.3)))
    for rec in rest:
        assert rec.elapsed == pytest.approx(max(0.5, rec.decision.duration, 0.3))
        assert not rec.overrun
    assert piped.redecisions == 0


def test_matched_plant_follows_the_plan_without_redecisions():
    """No noise, model = plant: the plan's assumed positions are what is observed."""
    r = simulate_scenario(scenario(extra="pipeline = true"))
    assert r.redecisions == 0
    for rec in r.records:
        if not rec.stalled:
            assert rec.decision.predicted_objective < rec.decision.current_objective
    assert r.rms_history[-1] < r.rms_history[0]


def test_a_model_that_misses_triggers_a_fresh_decision():
    r = simulate_scenario(
        scenario(v=9.0, v_true=2.0, extra="pipeline = true\npipeline_tolerance = 0.5")
    )
    assert r.redecisions >= 1


def test_pipelined_scans_leave_room_for_the_check():
    sc = scenario(extra="pipeline = true\npipeline_reserve = 0.2")
    r = simulate_scenario(sc)
    assert max(rec.decision.duration for rec in r.records) <= 0.3 + 1e-12
    assert sc.pipeline.reserve_for(0.5) == pytest.approx(0.2)
    assert PipelineParams().reserve_for(0.2) == pytest.approx(0.02)
    assert PipelineParams().reserve_for(1.67) == pytest.approx(0.05)


def test_measured_decisions_default_to_the_pipeline():
    sc = scenario(tau='"measured"', steps=3)
    assert sc.run.pipelined
    assert not scenario().run.pipelined
    r = simulate_scenario(sc)
    for rec in r.records[1:]:
        assert rec.busy <= rec.elapsed + 1e-12
    np.testing.assert_array_less(0.0, [rec.elapsed for rec in r.records])
    assert not replace(sc.run, pipeline=False).pipelined


@pytest.mark.parametrize(
    "extra, field",
    [
        ("pipeline = 1", "run.pipeline"),
        ("pipeline_tolerance = -1.0", "run.pipeline_tolerance"),
        ("pipeline_reserve = 0.5", "run.pipeline_reserve"),
    ],
)
def test_bad_pipeline_keys_are_named(extra, field):
    with pytest.raises(ScenarioError, match=field):
        scenario(extra=extra)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"neighbours": -1}, "PipelineParams.neighbours must be an integer >= 0, got -1"),
        ({"tolerance": math.nan}, "PipelineParams.tolerance must be finite, got nan"),
        ({"spread": -0.5}, "PipelineParams.spread must be >= 0 µm, got -0.5"),
        ({"reserve": -0.1}, "PipelineParams.reserve must be >= 0 s, got -0.1"),
    ],
)
def test_pipeline_params_refuse_bad_values_naming_field_range_and_value(kwargs, message):
    with pytest.raises(ValueError) as err:
        PipelineParams(**kwargs)
    assert str(err.value) == message


def test_run_params_pipeline_is_true_false_or_none():
    with pytest.raises(
        ValueError, match=r"^RunParams.pipeline must be true or false, got the text 'on'$"
    ):
        RunParams(pipeline="on")
    assert RunParams(pipeline=None).pipeline is None
    assert RunParams(pipeline=np.bool_(True)).pipeline is True


MPC_TEXT = TEXT.replace(
    """method = "best-of-batch"
durations = [0.1, 0.4]
window = [-40.0, -40.0, 40.0, 40.0]
max_candidates = 256
batch = 256""",
    """window = [-40.0, -40.0, 40.0, 40.0]
max_candidates = 128""",
)


def test_pipelined_mpc_keeps_its_dose_ladder_within_the_reserve():
    """The default controller, pipelined: a whole ladder of doses (not one capped dose),
    every program within T − reserve, and each checked plan lowers σ on the frame."""
    assert 'method = "best-of-batch"' not in MPC_TEXT
    sc = parse_scenario(
        MPC_TEXT.format(v=6.0, v_true=6.0, steps=5, tau=0.3, extra="pipeline = true"),
        source="p.toml",
    )
    assert sc.controller.method == "mpc"
    top = 0.5 - sc.pipeline.reserve_for(0.5)
    schedule = loop_setup(sc).controller.schedule
    assert len(schedule) >= 5  # the ladder: T − reserve, then powers of two
    assert max(d for d, _ in schedule) == pytest.approx(top)
    r = simulate_scenario(sc)
    for rec in r.records:
        if rec.stalled:
            continue
        assert rec.decision.duration <= top + 1e-12
        assert rec.decision.predicted_objective < rec.decision.current_objective
    assert r.rms_history[-1] < r.rms_history[0]


def test_pipelined_mpc_budget_shrinks_only_the_defaults():
    from tvflow.engine._mpc_search import pipelined_mpc_budget

    sc = parse_scenario(
        MPC_TEXT.format(v=6.0, v_true=6.0, steps=1, tau=0.3, extra="pipeline = true"),
        source="p.toml",
    )
    base = replace(sc.controller, max_candidates=None, segments=None)
    short = pipelined_mpc_budget(base, 0.18)
    # the segments are left to the decision's deadline (`ModelPredictive._set_effort`)
    assert (short.max_candidates, short.segments) == (256, None)
    assert pipelined_mpc_budget(base, 0.45).max_candidates == 512
    assert pipelined_mpc_budget(base, 1.62).max_candidates == 2048
    assert pipelined_mpc_budget(base, 1.62).segments is None
    mine = replace(base, max_candidates=4096, segments=4)
    assert pipelined_mpc_budget(mine, 0.18) == mine
