"""Anytime decisions under a deadline, bounded memory of the Runner and reproducibility
with decisions charged a fixed time (issue 18; no timing assertions: deadlines in the
past or far ahead make the outcome deterministic)."""

from __future__ import annotations

import dataclasses
import math
import time
import tracemalloc
from dataclasses import replace

import numpy as np
import pytest
from conftest import PAPER
from test_engine_loop import small
from tvflow.core import ActOutcome, Observation
from tvflow.engine import (
    ControllerParams,
    ObjectiveParams,
    Runner,
    RunParams,
    make_controller,
    simulate_scenario,
)
from tvflow.engine._history import Decimated
from tvflow.kernels import FlowModel, StepMapOptions

_MODEL: list[FlowModel] = []


def _model() -> FlowModel:
    if not _MODEL:
        _MODEL.append(
            FlowModel(
                dataclasses.replace(PAPER, velocity_factor=9.0),
                mode="map",
                map_options=StepMapOptions(progress=False),
            )
        )
    return _MODEL[0]


def _grid_case():
    rng = np.random.default_rng(2)
    g = np.arange(3) * 10.0 - 10.0
    targets = np.array([[x, y] for x in g for y in g])
    return targets + rng.normal(0, 4.0, targets.shape), targets


@pytest.mark.parametrize("method", ["best-of-batch", "random-search", "mpc"])
def test_a_deadline_in_the_past_still_gives_a_plan_from_the_first_chunk(method):
    positions, targets = _grid_case()
    params = ControllerParams(method=method, max_candidates=4096, batch=4096, durations=(0.4,))
    ctl = make_controller(params, model=_model(), objective=ObjectiveParams(), period=0.4, rng=1)
    full = ctl.propose(positions, targets, deadline=None)
    late = ctl.propose(positions, targets, deadline=time.perf_counter() - 1.0)
    ahead = ctl.propose(positions, targets, deadline=time.perf_counter() + 3600.0)
    assert late.candidates_evaluated < full.candidates_evaluated
    if method not in ("random-search", "mpc"):  # (random search stops at its first
        # acceptable one; under any deadline mpc spends its time on more segments)
        assert ahead.candidates_evaluated == full.candidates_evaluated
    assert ahead.path is not None and ahead.predicted_objective < ahead.current_objective
    # the few candidates examined still give a plan that lowers σ here (beads 4 µm off)
    assert late.path is not None and late.predicted_objective < late.current_objective
    if method != "mpc":
        assert late.candidates_evaluated == 64  # the least first chunk, and no more


def test_deadline_off_keeps_the_fixed_budget_and_a_setting_overrides_the_loop():
    positions, targets = _grid_case()
    off = ControllerParams(method="best-of-batch", max_candidates=3000, deadline="off")
    ctl = make_controller(off, model=_model(), objective=ObjectiveParams(), period=0.4, rng=1)
    assert ctl.propose(positions, targets, deadline=0.0).candidates_evaluated == 3000
    with pytest.raises(ValueError, match="deadline"):
        ControllerParams(deadline="soon")
    assert ControllerParams(deadline=0.05).deadline == 0.05


def test_stalled_by_the_deadline_says_so():
    positions, targets = _grid_case()
    hard = ControllerParams(method="random-search", required_improvement=0.99, batch=256)
    ctl = make_controller(hard, model=_model(), objective=ObjectiveParams(), period=0.4, rng=1)
    d = ctl.propose(positions, targets, deadline=time.perf_counter() - 1.0)
    d = ctl.propose(positions, targets, deadline=time.perf_counter() - 1.0)  # cost known now
    assert d.path is None and d.candidates_evaluated == 64
    assert "deadline stopped the search after 64" in d.stall_reason


def test_decimated_series_keep_evenly_spaced_steps():
    s: Decimated[int] = Decimated(8)
    for i in range(100):
        s.append(i)
    assert len(s) <= 8 and s.count == 100
    assert s.to_list() == list(range(0, 100, s.stride))[: len(s)]
    assert s.to_list()[0] == 0 and 100 - s.to_list()[-1] <= s.stride
    short: Decimated[int] = Decimated(8)
    for i in range(8):
        short.append(i)
    assert short.to_list() == list(range(8)) and short.stride == 1


class _Diffusing:
    """A cheap plant: two beads diffuse, a virtual clock, nothing to act on."""

    glitch_errors = ()
    half_length = 1.0
    period = 0.02

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)
        self.p = np.array([[0.0, 0.0], [10.0, 0.0]])
        self.t = 0.0

    def now(self):
        return self.t

    def sleep_until(self, t):
        self.t = max(self.t, t)

    def observe(self):
        self.p = self.p + self.rng.normal(0, 0.02, self.p.shape)
        return Observation(positions=self.p.copy(), fresh=np.ones(2, bool))

    def act(self, decision, *, decision_time, during=None):
        if during is not None:
            during()
        self.t += self.period
        return ActOutcome(applied=False)


class _Idle:
    def propose(self, positions, targets, *, assignment=None, deadline=None):
        from tvflow.engine import Decision

        return Decision(
            path=None,
            duration=0.0,
            scan_count=0,
            predicted_objective=1.0,
            current_objective=1.0,
            candidates_evaluated=7,
            decision_ms=0.0,
            predicted_positions=positions,
        )


def test_runner_memory_stays_bounded_over_thousands_of_steps(monkeypatch):
    import tvflow.engine._loop_state as loop

    monkeypatch.setattr(loop, "RECORDS_KEPT", 64)
    monkeypatch.setattr(loop, "RMS_KEPT", 256)
    traced = {}

    class Probe:
        def on_step(self, record):
            if record.step in (1000, 3999):
                traced[record.step] = tracemalloc.get_traced_memory()[0]

    runner = Runner(
        _Diffusing(),
        _Idle(),
        np.array([[0.0, 0.0], [10.0, 0.0]]),
        params=RunParams(max_steps=4000, stop_rms=0.0, max_stalled_steps=0),
        sinks=[Probe()],
    )
    tracemalloc.start()
    try:
        summary = runner.run()
    finally:
        tracemalloc.stop()
    assert summary.steps == 4000
    assert len(summary.records) <= 64 and len(summary.rms_history) <= 256
    stride = summary.history_stride
    assert [r.step for r in summary.records] == list(range(0, 4000, stride))[: len(summary.records)]
    out = summary.to_dict()
    assert len(out["decision_ms_history"]) == len(summary.records)
    assert out["history_stride"] == stride > 1 and out["rms_history_stride"] > 1
    assert out["work_median"] == 7 and out["deadline_misses"] == 0
    # 3000 more steps (≈ 10 MiB of records unbounded) grow the heap by well under 1 MiB
    assert traced[3999] - traced[1000] < 2**20


@pytest.mark.parametrize(
    "run",
    [
        {"decision_time": 0.0, "pipeline": True},
        {"decision_time": 0.0, "pipeline": False},
        {"decision_time": 0.05, "pipeline": True, "deadline": "off"},
    ],
)
def test_seeded_runs_reproduce_step_by_step_with_fixed_decision_time(run):
    deadline = run.pop("deadline", "auto")
    sc = small(method="best-of-batch", steps=5, D=0.01, noise=0.02, stop=0.0)
    sc = replace(
        sc,
        run=replace(sc.run, **run),
        controller=replace(sc.controller, deadline=deadline),
    )
    a, b = simulate_scenario(sc, seed=3), simulate_scenario(sc, seed=3)
    assert a.steps == b.steps == 5
    np.testing.assert_array_equal(a.rms_history, b.rms_history)
    for ra, rb in zip(a.records, b.records, strict=True):
        assert (ra.decision.path is None) == (rb.decision.path is None)
        if ra.decision.path is not None:
            np.testing.assert_array_equal(ra.decision.path, rb.decision.path)
        np.testing.assert_array_equal(ra.observed, rb.observed)
        assert ra.decision.candidates_evaluated == rb.decision.candidates_evaluated
    assert a.to_dict()["work_history"] == b.to_dict()["work_history"]
    assert not math.isnan(a.final_rms)
