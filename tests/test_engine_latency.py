"""Latency compensation (issue 18, item 5): old frames carried forward through the scan.

The references are the paper's scan-by-scan iteration in numpy/scipy
(`flow_reference.trajectories_reference`), independent of the kernels.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import PAPER
from flow_reference import trajectories_reference
from tvflow.core import Observation, ScanSegment
from tvflow.engine import PlantParams, SimulatedSample, flow_model
from tvflow.engine._latency import LatencyCompensation, scans_done

PARAMS = dataclasses.replace(PAPER, velocity_factor=4.0)
START = np.array([[0.5, 0.3], [-4.0, 2.5], [6.0, -3.0], [2.0, 9.0]])
PATH = np.array([1.0, -0.5, 0.4])
PERIOD, SCAN = 0.5, 0.45


@pytest.fixture(scope="module")
def model():
    return flow_model(PARAMS, mode="table")


def _one_step(model, decision, latency):
    """A deterministic sample with `latency`: one step of `decision` from START; the
    compensation's view of it, and the frame after it."""
    sample = SimulatedSample(
        model, START, period=PERIOD, latency=latency, params=PlantParams(frames_per_step=0)
    )
    comp = LatencyCompensation(latency)
    t0 = sample.now()
    sample.observe()
    out = sample.act(decision, decision_time=0.0)
    comp.acted(decision, start=t0, applied=out.applied)
    return sample, comp, sample.observe()


def test_a_frame_taken_mid_scan_is_carried_to_the_scan_start(model):
    n = PARAMS.scan_count(SCAN)
    latency = 0.3  # the frame is taken 0.2 s into the 0.45 s scan
    decision = SimpleNamespace(path=PATH, duration=SCAN, scan_count=n, segments=())
    sample, comp, obs = _one_step(model, decision, latency)
    assert obs.positions_time == pytest.approx(PERIOD - latency)
    done = round(n * (PERIOD - latency) / SCAN)
    assert 0 < done < n
    # the sample shows the positions of then (the scan boundary nearest the frame time)
    then = trajectories_reference(PARAMS, START, PATH[None], done)[0]
    np.testing.assert_allclose(obs.positions, then, atol=5e-3)
    # carried forward through the rest of the scan: the true positions now
    now = trajectories_reference(PARAMS, START, PATH[None], n)[0]
    rest = np.linalg.norm(now - then, axis=1)
    assert rest.max() > 0.5  # the rest of the scan moves the beads: the test means something
    carried = comp.observe(obs, sample.now(), model)
    np.testing.assert_allclose(carried.positions, now, atol=5e-3)
    np.testing.assert_allclose(carried.positions, sample.true_positions(), atol=1e-9)
    assert comp.compensated == 1


def test_two_segments_from_a_frame_in_the_first(model):
    a = ScanSegment(PATH, 0.2, PARAMS.scan_count(0.2))
    b = ScanSegment(np.array([-3.0, 4.0, 2.0]), 0.25, PARAMS.scan_count(0.25))
    decision = SimpleNamespace(path=a.path, duration=0.45, scan_count=a.scan_count, segments=(a, b))
    latency = 0.4  # the frame is taken 0.1 s into segment a
    sample, comp, obs = _one_step(model, decision, latency)
    done = round(a.scan_count * 0.1 / 0.2)
    then = trajectories_reference(PARAMS, START, a.path[None], done)[0]
    np.testing.assert_allclose(obs.positions, then, atol=5e-3)
    mid = trajectories_reference(PARAMS, START, a.path[None], a.scan_count)[0]
    now = trajectories_reference(PARAMS, mid, b.path[None], b.scan_count)[0]
    carried = comp.observe(obs, sample.now(), model)
    np.testing.assert_allclose(carried.positions, now, atol=5e-3)


def test_no_latency_and_frames_after_the_scan_change_nothing(model):
    n = PARAMS.scan_count(SCAN)
    decision = SimpleNamespace(path=PATH, duration=SCAN, scan_count=n, segments=())
    for latency in (0.0, 0.04):  # the scan ended 0.05 s before the frame: nothing to carry
        sample, comp, obs = _one_step(model, decision, latency)
        now = trajectories_reference(PARAMS, START, PATH[None], n)[0]
        np.testing.assert_allclose(obs.positions, now, atol=5e-3)
        assert comp.observe(obs, sample.now(), model) is obs
    # an idle step leaves nothing to carry either
    comp = LatencyCompensation(0.3)
    comp.acted(SimpleNamespace(path=None), start=0.0, applied=False)
    obs = Observation(positions=START)
    assert comp.observe(obs, 0.5, model) is obs


def test_a_stamped_frame_time_wins_over_the_configured_latency():
    comp = LatencyCompensation(0.3)
    assert comp.frame_time(Observation(positions=START), 2.0) == pytest.approx(1.7)
    stamped = Observation(positions=START, positions_time=1.95)
    assert comp.frame_time(stamped, 2.0) == 1.95


def test_scans_are_counted_at_the_nearest_boundary():
    assert scans_done(0.0, 0.5, 1000) == 0
    assert scans_done(0.25, 0.5, 1000) == 500
    assert scans_done(0.2502, 0.5, 1000) == 500
    assert scans_done(0.2508, 0.5, 1000) == 502
    assert scans_done(-1.0, 0.5, 1000) == 0
    assert scans_done(9.0, 0.5, 1000) == 1000


@pytest.mark.parametrize("latency", [-0.1, 0.6, float("nan")])
def test_the_sample_refuses_a_latency_out_of_range(model, latency):
    with pytest.raises(ValueError, match="latency"):
        SimulatedSample(model, START, period=PERIOD, latency=latency)


@pytest.mark.parametrize(("value", "match"), [(-0.1, "run.latency"), (0.3, "period")])
def test_the_scenario_key_is_validated(value, match):
    from tvflow.engine import ScenarioError, scenario_from_dict

    doc = {
        "step": {"duration": 0.2},
        "particles": {"positions": [[0.0, 0.0]]},
        "targets": {"positions": [[1.0, 0.0]]},
        "run": {"latency": value},
    }
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(doc, source="t.toml")
    doc["run"] = {"latency": 0.1}
    assert scenario_from_dict(doc, source="t.toml").run.latency == 0.1


def _loop_scenario(latency: float, *, steps: int = 6, noise: float = 0.0, diffusion=0.0):
    from tvflow.engine import scenario_from_dict

    grid = {"rows": 2, "cols": 2, "spacing": 10.0, "centre": [0.0, 0.0]}
    return scenario_from_dict(
        {
            "seed": 3,
            "flow": {"velocity_factor": 4.0},
            "step": {"duration": 0.2},
            "controller": {"method": "best-of-batch", "max_candidates": 512, "batch": 512},
            "particles": {"grid": {**grid, "spacing": 13.0}},
            "targets": {"grid": grid},
            "run": {
                "max_steps": steps,
                "stop_rms": 0.0,
                "max_stalled_steps": 0,
                "diffusion": diffusion,
                "detection_noise": noise,
                "decision_time": 0.0,
                "pipeline": True,
                "latency": latency,
            },
            "model": {"mode": "table", "calibrate": "off"},
        },
        source="latency-test",
    )


def test_the_loop_decides_on_the_positions_at_the_scan_start():
    """Frames 0.1 s old at T = 0.2 s (taken mid-scan), model = plant, no noise: the
    controller's positions (the records' observed) are the true ones at its scan start."""
    from tvflow.engine import simulate_scenario

    r = simulate_scenario(_loop_scenario(0.1))
    assert r.latency == pytest.approx(0.1) and r.to_dict()["latency_s"] == pytest.approx(0.1)
    carried = 0
    for prev, rec in zip(r.records, r.records[1:], strict=False):
        np.testing.assert_allclose(rec.observed, rec.positions, atol=1e-9)
        carried += bool(prev.applied)
    carried += bool(r.records[-1].applied)  # the frame after the last step too
    assert carried >= 3 and r.latency_compensated == carried
    assert r.to_dict()["latency_compensated_steps"] == carried


def test_latency_zero_is_the_loop_as_before():
    from tvflow.engine import simulate_scenario

    a = simulate_scenario(_loop_scenario(0.0, steps=4, noise=0.02, diffusion=0.01))
    assert a.latency == 0.0 and a.latency_compensated == 0
    b = simulate_scenario(_loop_scenario(0.0, steps=4, noise=0.02, diffusion=0.01))
    np.testing.assert_array_equal(a.rms_history, b.rms_history)


def test_only_the_scans_between_the_frame_and_its_arrival_are_carried():
    """A served frame (latency 0) that arrives before the scan it answers would have
    ended carries nothing; a 0.1 s old one carries the scans of those 0.1 s only."""
    comp = LatencyCompensation(0.0)
    n = PARAMS.scan_count(SCAN)
    comp.acted(SimpleNamespace(path=PATH, duration=SCAN, scan_count=n), start=0.0, applied=True)
    assert comp.program_between(0.3, 0.3) == []
    ((path, ran),) = comp.program_between(0.2, 0.3)
    np.testing.assert_array_equal(path, PATH)
    assert ran == scans_done(0.3, SCAN, n) - scans_done(0.2, SCAN, n) == round(n * 0.1 / SCAN)
    assert comp.program_between(0.2, 5.0)[0][1] == n - scans_done(0.2, SCAN, n)


def _bar_scenario(latency: float, *, steps: int):
    """The latency bar's sample (T = 0.2 s, 9 beads on their grid, D = 0.01 µm²/s, noise
    0.02 µm, model = plant, pipelined, decisions charged 0 s), with best-of-batch at 1024
    candidates so that a test can afford it (benchmarks/latency_compensation.py runs the
    default controller for 300 steps)."""
    from tvflow.engine import scenario_from_dict

    grid = {"rows": 3, "cols": 3, "spacing": 10.0, "centre": [0.0, 0.0]}
    controller = {
        "method": "best-of-batch",
        "window": [-35.0, -35.0, 35.0, 35.0],
        "max_candidates": 1024,
        "batch": 1024,
        "durations": [0.2 / 8, 0.2 / 4, 0.2 / 2, 0.2],
    }
    run = {"max_steps": steps, "stop_rms": 0.0, "max_stalled_steps": 0, "diffusion": 0.01}
    run.update(detection_noise=0.02, decision_time=0.0, pipeline=True, latency=latency)
    return scenario_from_dict(
        {
            "seed": 1,
            "flow": {"velocity_factor": 4.0},
            "step": {"duration": 0.2},
            "controller": controller,
            "particles": {"grid": grid},
            "targets": {"grid": grid},
            "run": run,
            "model": {"calibrate": "off"},
        },
        source="latency-bar",
    )


@pytest.mark.slow
def test_frames_taken_mid_scan_keep_the_steady_rms_within_1_25x():
    """The bar, shortened: 120 steps, the steady RMS over the last 60, latency 0.1 s vs 0
    (same seed, decisions charged 0 s: each run is reproducible exactly)."""
    from tvflow.engine import simulate_scenario

    steady = []
    for latency in (0.0, 0.1):
        r = simulate_scenario(_bar_scenario(latency, steps=120))
        assert r.steps == 120 and r.latency == pytest.approx(latency)
        steady.append(float(np.sqrt(np.mean(np.asarray(r.rms_history[-60:]) ** 2))))
    print(f"\nsteady RMS: latency 0 {steady[0]:.4f} µm, latency 0.1 s {steady[1]:.4f} µm")
    assert steady[1] <= 1.25 * steady[0]
