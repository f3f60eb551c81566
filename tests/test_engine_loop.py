"""The step loop: predicted = actual, monotone σ, stopping, records, sinks, reproducibility."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from tvflow.core import StopReason
from tvflow.engine import (
    ObjectiveParams,
    RunParams,
    assign,
    objective,
    parse_scenario,
    rms_distance,
    simulate_scenario,
)

SMALL = """
seed = 4
[flow]
velocity_factor = 9.0
[step]
duration = 0.5
[objective]
repulsion_weight = {delta}
critical_distance = 8.8
[controller]
method = "{method}"
required_improvement = {p}
durations = {durations}
window = [-50.0, -50.0, 50.0, 50.0]
max_candidates = 600
batch = 128
[particles]
positions = [[-30.0, 12.0], [14.0, -20.0], [25.0, 18.0], [-6.0, 30.0]]
[targets]
grid = {{ rows = 2, cols = 2, spacing = 10.0 }}
[run]
max_steps = {steps}
stop_rms = {stop}
max_stalled_steps = {stalled}
diffusion = {D}
detection_noise = {noise}
"""


def small(
    method="random-search",
    p=0.05,
    durations="[0.5]",
    delta=0.0,
    steps=8,
    stop=0.5,
    stalled=20,
    D=0.0,
    noise=0.0,
    extra="",
):
    text = (
        SMALL.format(
            method=method,
            p=p,
            durations=durations,
            delta=delta,
            steps=steps,
            stop=stop,
            stalled=stalled,
            D=D,
            noise=noise,
        )
        + extra
    )
    return parse_scenario(text, source="small.toml")


@pytest.mark.parametrize(
    "method, delta, durations",
    [
        ("random-search", 0.0, "[0.5]"),
        ("random-search", 1.0, "[0.5, 0.1]"),
        ("best-of-batch", 0.0, "[0.5, 0.25, 0.05]"),
    ],
)
def test_predicted_equals_actual_and_every_applied_step_lowers_sigma(method, delta, durations):
    p = 0.05
    sc = small(method=method, p=p, durations=durations, delta=delta, steps=6)
    # One table-mode model is both the controller's and the plant's, so the prediction is
    # exactly what happens. (With the default "map" mode the plant still moves scan by scan
    # and the two agree to the map's < 1 nm.)
    result = simulate_scenario(sc, mode="table")
    applied = [r for r in result.records if not r.stalled]
    assert len(applied) >= 3
    recs = result.records
    for k, rec in enumerate(recs):
        after = recs[k + 1].positions if k + 1 < len(recs) else result.final_positions
        if rec.stalled:
            np.testing.assert_array_equal(after, rec.positions)
            continue
        # plant == model, no diffusion: the prediction is what happens
        np.testing.assert_allclose(after, rec.decision.predicted_positions, rtol=0, atol=1e-9)
        # σ actually achieved under the step's (fixed) assignment
        s_after = float(objective(after, rec.targets, sc.objective))
        assert s_after == pytest.approx(rec.decision.predicted_objective, rel=1e-9)
        if method == "random-search":
            assert s_after <= (1 - p) * rec.objective * (1 + 1e-12)
        else:
            assert s_after < rec.objective
        # re-assigning afterwards can only help the RMS part
        a = assign(after, sc.targets.positions())
        assert (
            rms_distance(after, sc.targets.positions()[a])
            <= rms_distance(after, rec.targets) + 1e-12
        )


def test_mismatched_plant_moves_differently_from_the_prediction():
    sc = small(steps=2, extra="")
    sc = replace(sc, true_flow=replace(sc.flow, velocity_factor=4.5))
    r = simulate_scenario(sc)
    rec = r.records[0]
    assert not rec.stalled
    moved_true = r.records[1].positions - rec.positions
    moved_pred = rec.decision.predicted_positions - rec.positions
    # about half as far (not exactly: the trajectory bends)
    ratio = np.linalg.norm(moved_true) / np.linalg.norm(moved_pred)
    assert 0.3 < ratio < 0.8


def test_history_records_and_sinks():
    events = []

    class Sink:
        def on_start(self, start):
            events.append(("start", start))

        def on_step(self, record):
            events.append(("step", record))

        def on_end(self, result):
            events.append(("end", result))

    seen = []
    sc = small(steps=5, extra="record_every = 100\n")
    # Table mode: the records' predicted trajectory (scan by scan) and the decision's
    # prediction are then the same model. (In "map" mode they differ by the map's error,
    # which is up to ~40 nm for some paths at v = 9: a kernels matter, not the loop's.)
    result = simulate_scenario(sc, sinks=[Sink()], on_step=seen.append, mode="table")
    kinds = [e[0] for e in events]
    assert kinds == ["start"] + ["step"] * result.steps + ["end"]
    assert seen == [e[1] for e in events if e[0] == "step"]
    start = events[0][1]
    np.testing.assert_array_equal(start.targets, sc.targets.positions())
    assert start.period == 0.5 and start.half_length == pytest.approx(7.77)
    t = 0.0
    for k, rec in enumerate(result.records):
        assert rec.step == k and rec.time == pytest.approx(t)
        t += rec.elapsed
        assert sorted(rec.assignment.tolist()) == [0, 1, 2, 3]
        np.testing.assert_array_equal(rec.targets, sc.targets.positions()[rec.assignment])
        assert rec.rms == pytest.approx(result.rms_history[k])
        assert rec.rms == pytest.approx(float(rms_distance(rec.positions, rec.targets)))
        with pytest.raises(ValueError):
            rec.positions[0, 0] = 1.0  # records are read-only
        if not rec.stalled:
            n = rec.decision.scan_count
            assert rec.predicted_trajectory.shape == (4, n // 100 + 1, 2)
            np.testing.assert_array_equal(rec.predicted_trajectory[:, 0], rec.observed)
            np.testing.assert_allclose(
                rec.predicted_trajectory[:, -1], rec.decision.predicted_positions, atol=1e-9
            )
            seg = rec.decision.path
            c, s = math.cos(seg[2]), math.sin(seg[2])
            ends = np.array(
                [[seg[0] - 7.77 * c, seg[1] - 7.77 * s], [seg[0] + 7.77 * c, seg[1] + 7.77 * s]]
            )
            assert rec.path_distance <= np.hypot(*(rec.positions[:, None] - ends).T).min() + 1e-9
            closest = min(
                np.hypot(*(f[:, None] - f[None]).T)[np.triu_indices(4, 1)].min()
                for f in np.swapaxes(rec.trajectory, 0, 1)
            )
            assert rec.min_pair_distance == pytest.approx(closest)
    assert len(result.rms_history) == result.steps + 1
    assert result.sim_time == pytest.approx(t)
    assert result.min_pair_distance <= min(r.min_pair_distance for r in result.records)


def test_stop_reasons():
    r = simulate_scenario(small(stop=1000.0))
    assert (r.converged, r.stop_reason, r.steps) == (True, StopReason.CONVERGED.value, 0)
    r = simulate_scenario(small(steps=3, stop=0.0))
    assert (r.converged, r.stop_reason, r.steps) == (False, "max-steps", 3)
    # p = 100 % can never be met: every step stalls
    r = simulate_scenario(small(p=1.0, steps=10, stalled=3))
    assert (r.stop_reason, r.steps, r.stalled_steps) == ("stalled", 3, 3)
    assert all(rec.stalled and rec.elapsed == 0.5 for rec in r.records)
    r = simulate_scenario(small(p=1.0, steps=4, stalled=0))  # 0 = never give up
    assert (r.stop_reason, r.steps, r.stalled_steps) == ("max-steps", 4, 4)


def test_seeded_runs_are_reproducible_with_diffusion_and_noise():
    sc = small(steps=4, D=0.01, noise=0.05, stop=0.0)
    a, b = simulate_scenario(sc, seed=3), simulate_scenario(sc, seed=3)
    c = simulate_scenario(sc, seed=4)
    np.testing.assert_array_equal(a.rms_history, b.rms_history)
    np.testing.assert_array_equal(a.final_positions, b.final_positions)
    for ra, rb in zip(a.records, b.records, strict=True):
        np.testing.assert_array_equal(ra.decision.path, rb.decision.path)
        np.testing.assert_array_equal(ra.observed, rb.observed)
    assert not np.array_equal(a.final_positions, c.final_positions)


def test_measured_decision_time_lengthens_slow_steps():
    sc = small(steps=2, stop=0.0)
    # The serial loop (measured decision time otherwise defaults to the pipeline).
    sc = replace(sc, run=replace(sc.run, decision_time="measured", pipeline=False))
    r = simulate_scenario(sc)
    for rec in r.records:
        assert rec.elapsed == pytest.approx(
            max(0.5, rec.decision.decision_ms / 1e3 + rec.decision.duration)
        )
    slow = replace(sc, run=replace(sc.run, decision_time=2.0))
    r = simulate_scenario(slow)
    assert all(rec.elapsed == pytest.approx(2.0 + rec.decision.duration) for rec in r.records)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"max_steps": -1}, "max_steps"),
        ({"stop_rms": -0.1}, "stop_rms"),
        ({"max_stalled_steps": 1.5}, "max_stalled_steps"),
        ({"decision_time": "slow"}, "decision_time"),
        ({"record_every": 0}, "record_every"),
    ],
)
def test_run_params_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        RunParams(**kwargs)


def test_objective_weights_reach_the_controller():
    sc = small(delta=1.0)
    assert sc.objective == ObjectiveParams(repulsion_weight=1.0)
