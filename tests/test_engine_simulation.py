"""The simulated sample: true-model trajectories, Brownian motion, detection noise, timing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.engine import PlantParams, SimulatedSample, flow_model
from tvflow.kernels import FlowParams

FLOW = FlowParams(velocity_factor=9.0)
FAR = np.array([5000.0, 5000.0, 0.3])  # a path so far away that the flow is negligible


@pytest.fixture(scope="module")
def model():
    return flow_model(FLOW, mode="table")


def test_deterministic_plant_follows_the_model_trajectory(model):
    pos = np.array([[0.0, 3.0], [12.0, -4.0], [-20.0, 8.0]])
    path = np.array([1.0, -2.0, 0.4])
    sample = SimulatedSample(model, pos, period=0.5)
    out = sample.advance(path, scan_count=800, duration=0.4)
    want = model.trajectories(pos, path[None], scan_count=800)[0]
    np.testing.assert_allclose(sample.true_positions(), want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sample.observed_positions(), sample.true_positions())
    assert out.elapsed == 0.5 and sample.time == 0.5
    np.testing.assert_array_equal(out.trajectory[:, 0], pos)
    np.testing.assert_allclose(out.trajectory[:, -1], want, atol=1e-12)
    assert out.trajectory.shape[1] >= 32
    d = np.hypot(*(out.trajectory[0] - out.trajectory[1]).transpose(1, 0))
    assert out.min_pair_distance <= d.min() + 1e-12


@pytest.mark.parametrize(
    "period, decision, scan, want_elapsed",
    [
        (0.5, 0.0, None, 0.5),  # stalled step: laser off the whole period
        (0.5, 0.2, 0.25, 0.5),  # decision + scan fit in the period
        (0.5, 0.3, 0.4, 0.7),  # they do not: the step runs late
        (0.5, 2.0, None, 2.0),  # a slow decision longer than the period
    ],
)
def test_diffusion_acts_over_the_whole_step(model, period, decision, scan, want_elapsed):
    D = 0.05
    moves = []
    for seed in range(8):  # 8 samples of 500 particles: 4000 displacements per axis
        start = np.random.default_rng(seed).uniform(-50, 50, (500, 2))
        sample = SimulatedSample(
            model,
            start,
            period=period,
            rng=100 + seed,
            # Free Brownian statistics: point particles (500 hard spheres would collide).
            params=PlantParams(diffusion=D, frames_per_step=2, excluded_volume=False),
        )
        if scan is None:
            out = sample.advance(None, scan_count=0, duration=0.0, decision_time=decision)
        else:
            out = sample.advance(
                FAR, scan_count=round(2000 * scan), duration=scan, decision_time=decision
            )
        assert out.elapsed == pytest.approx(want_elapsed)
        assert sample.time == pytest.approx(want_elapsed)
        moves.append(sample.true_positions() - start)
    # Each axis: variance 2 D t; 4000 samples give ~2 % relative scatter.
    var = np.var(np.concatenate(moves), axis=0)
    np.testing.assert_allclose(var, 2 * D * want_elapsed, rtol=0.08)


def test_diffusion_acts_during_the_scan_too(model):
    """Timeline re-implemented by hand: decision wait, scan chunks with kicks, rest."""
    pos = np.array([[0.0, 2.0], [5.0, -3.0]])
    path = np.array([0.0, 0.0, 0.0])
    D, n, chunks, scan, wait, period = 0.5, 2000, 8, 1.0, 0.1, 1.5
    s = SimulatedSample(
        model,
        pos,
        period=period,
        rng=9,
        params=PlantParams(diffusion=D, diffusion_substeps=chunks, excluded_volume=False),
    )
    s.advance(path, scan_count=n, duration=scan, decision_time=wait)

    rng = np.random.default_rng(9)
    ref = pos + rng.normal(0, math.sqrt(2 * D * wait), pos.shape)
    for _ in range(chunks):
        ref = model.trajectories(ref, path[None], scan_count=n // chunks)[0]
        ref = ref + rng.normal(0, math.sqrt(2 * D * scan / chunks), pos.shape)
    ref = ref + rng.normal(0, math.sqrt(2 * D * (period - wait - scan)), pos.shape)
    np.testing.assert_allclose(s.true_positions(), ref, rtol=0, atol=1e-9)
    # and it differs from diffusing only before and after one uninterrupted scan
    plain = model.trajectories(pos, path[None], scan_count=n)[0]
    assert np.abs(s.true_positions() - plain).max() > 0.1


def test_detection_noise_has_the_requested_spread(model):
    start = np.zeros((5000, 2))
    s = SimulatedSample(
        model,
        start,
        period=1.0,
        rng=3,
        params=PlantParams(detection_noise=0.2, excluded_volume=False),  # 5000 at one point
    )
    obs = s.observed_positions()
    np.testing.assert_allclose(np.std(obs, axis=0), 0.2, rtol=0.05)
    np.testing.assert_array_equal(s.true_positions(), start)  # observing moves nothing


def test_same_seed_same_plant(model):
    def run(seed):
        s = SimulatedSample(
            model,
            np.zeros((5, 2)),
            period=0.3,
            rng=seed,
            params=PlantParams(diffusion=0.1, detection_noise=0.05),
        )
        s.advance(np.array([3.0, 0.0, 1.0]), scan_count=300, duration=0.15)
        return s.true_positions(), s.observed_positions()

    a, b, c = run(4), run(4), run(5)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"diffusion": -1.0}, "diffusion"),
        ({"detection_noise": math.inf}, "detection_noise"),
        ({"diffusion_substeps": 0}, "diffusion_substeps"),
        ({"frames_per_step": -1}, "frames_per_step"),
        ({"excluded_volume": 0}, r"^PlantParams.excluded_volume must be true or false, got 0$"),
    ],
)
def test_plant_params_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        PlantParams(**kwargs)


def test_plant_rejects_nan_positions(model):
    with pytest.raises(ValueError, match="finite"):
        SimulatedSample(model, np.array([[0.0, math.nan]]), period=1.0)


def test_plant_refuses_a_bad_period_and_decision_time_naming_the_value(model):
    with pytest.raises(ValueError, match=r"^period must be > 0 s, got 0$"):
        SimulatedSample(model, np.zeros((1, 2)), period=0)
    with pytest.raises(ValueError, match=r"^positions must have shape \(M, 2\) .*\(2, 3\)$"):
        SimulatedSample(model, np.zeros((2, 3)), period=1.0)
    plant = SimulatedSample(model, np.zeros((1, 2)), period=1.0)
    with pytest.raises(ValueError, match=r"^decision_time must be >= 0 s, got -0.5$"):
        plant.advance(None, scan_count=0, duration=0.0, decision_time=-0.5)
