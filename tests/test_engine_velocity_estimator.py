"""The online velocity-factor estimator against independent least-squares fits (numpy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.engine.calibration import VelocityEstimator


def _synthetic(rng, *, steps, n=9, v_true=6.0, v_lin=4.0, noise=0.05, drift=(0.0, 0.0), dt=1.0):
    """Linear steps: y = p + s (v − v_lin) + u Δt + e, with known s, p and start."""
    data = []
    for _ in range(steps):
        start = rng.uniform(-20, 20, (n, 2))
        s = rng.normal(0.0, 0.5, (n, 2))
        p = start + s * v_lin
        y = p + s * (v_true - v_lin) + np.asarray(drift) * dt + rng.normal(0, noise, (n, 2))
        data.append((start, y, p, s))
    return data


def test_matches_batch_weighted_least_squares_with_its_prior():
    """Without forgetting, the recursion equals one batch fit of every step plus the prior."""
    rng = np.random.default_rng(1)
    noise = 0.05
    est = VelocityEstimator(
        4.0,
        prior_sd=2.0,
        diffusion=0.0,
        detection_noise=noise / math.sqrt(2),
        gate=1e6,
        min_displacement=0.0,
    )
    data = _synthetic(rng, steps=12, noise=noise)
    for start, y, p, s in data:
        est.update(
            start=start,
            observed=y,
            predicted=p,
            sensitivity=s,
            model_velocity_factor=4.0,
            elapsed=1.0,
        )
    R = noise**2
    # Rows: prior (v = 4 ± 2) and every axis of every particle, whitened.
    A = [np.array([1.0 / 2.0])]
    b = [np.array([4.0 / 2.0])]
    for _, y, p, s in data:
        A.append(s.reshape(-1) / math.sqrt(R))
        b.append((y - p + 4.0 * s).reshape(-1) / math.sqrt(R))
    A_ = np.concatenate(A)[:, None]
    b_ = np.concatenate(b)
    fit, *_ = np.linalg.lstsq(A_, b_, rcond=None)
    cov = np.linalg.inv(A_.T @ A_)
    np.testing.assert_allclose(est.velocity_factor, fit[0], rtol=1e-10)
    np.testing.assert_allclose(est.sd, math.sqrt(cov[0, 0]), rtol=1e-10)
    assert abs(est.velocity_factor - 6.0) < 4 * est.sd


def test_drift_is_estimated_with_v_by_a_joint_fit():
    rng = np.random.default_rng(2)
    noise = 0.05
    drift = (0.03, -0.02)
    est = VelocityEstimator(
        4.0,
        prior_sd=2.0,
        drift=True,
        drift_prior_sd=1.0,
        diffusion=0.0,
        detection_noise=noise / math.sqrt(2),
        gate=1e6,
        min_displacement=0.0,
    )
    data = _synthetic(rng, steps=20, noise=noise, drift=drift, dt=1.67)
    rows, rhs = [], []
    for start, y, p, s in data:
        est.update(
            start=start,
            observed=y,
            predicted=p,
            sensitivity=s,
            model_velocity_factor=4.0,
            elapsed=1.67,
        )
        for i in range(len(y)):
            rows += [[s[i, 0], 1.67, 0.0], [s[i, 1], 0.0, 1.67]]
            rhs += list(y[i] - p[i] + 4.0 * s[i])
    A = np.array(rows) / noise
    b = np.array(rhs) / noise
    prior = np.diag([1 / 2.0, 1.0, 1.0])
    fit, *_ = np.linalg.lstsq(np.vstack([prior, A]), np.concatenate([[2.0, 0, 0], b]), rcond=None)
    np.testing.assert_allclose(est.velocity_factor, fit[0], rtol=1e-9)
    np.testing.assert_allclose(est.drift_velocity, fit[1:], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(est.drift_velocity, drift, atol=0.005)


def test_lost_merged_and_stale_beads_do_not_pull_the_estimate():
    rng = np.random.default_rng(3)
    clean = VelocityEstimator(4.0, diffusion=0.0, detection_noise=0.05 / math.sqrt(2))
    dirty = VelocityEstimator(4.0, diffusion=0.0, detection_noise=0.05 / math.sqrt(2))
    rejected = 0
    for k, (start, y, p, s) in enumerate(_synthetic(rng, steps=30, noise=0.05)):
        kw = {"start": start, "predicted": p, "sensitivity": s}
        kw.update(model_velocity_factor=4.0, elapsed=1)
        clean.update(observed=y, **kw)
        bad = y.copy()
        valid = np.ones(len(y), dtype=bool)
        bad[0] = np.nan  # lost
        if k >= 5:  # once the estimate has settled: two beads merged into one blob, 3 µm off
            bad[1] = bad[2] = 0.5 * (y[1] + y[2]) + 3.0
        bad[3] = start[3]  # stale: the tracker kept its old position ...
        valid[3] = False  # ... and says so
        u = dirty.update(observed=bad, valid=valid, **kw)
        rejected += u.rejected
    assert rejected >= 25  # the merged pair was gated out most of the time
    assert abs(dirty.velocity_factor - 6.0) < 0.05
    assert abs(dirty.velocity_factor - clean.velocity_factor) < 3 * clean.sd


def test_stalled_steps_carry_no_information():
    rng = np.random.default_rng(4)
    est = VelocityEstimator(4.0, forgetting_time=20.0)
    start, y, p, s = _synthetic(rng, steps=1)[0]
    est.update(
        start=start, observed=y, predicted=p, sensitivity=s, model_velocity_factor=4.0, elapsed=1.0
    )
    v, sd = est.velocity_factor, est.sd
    u = est.skip(1.0)
    assert not u.informative and u.velocity_factor == v
    assert est.sd == pytest.approx(sd * math.exp(0.5 / 20.0), rel=1e-12)
    # Particles that the scan did not move (prediction = start) inform nothing either.
    u = est.update(
        start=start,
        observed=start + 0.01,
        predicted=start,
        sensitivity=s * 0,
        model_velocity_factor=4.0,
        elapsed=1.0,
    )
    assert not u.informative and est.velocity_factor == v
    for _ in range(1000):  # forgetting never makes it less certain than the prior
        est.skip(10.0)
    assert est.sd == pytest.approx(2.0)


def test_forgetting_follows_a_change_of_the_rig():
    rng = np.random.default_rng(5)
    fast = VelocityEstimator(4.0, forgetting_time=10.0, diffusion=0.0, detection_noise=0.03)
    slow = VelocityEstimator(4.0, diffusion=0.0, detection_noise=0.03)
    for k, (start, _, p, s) in enumerate(_synthetic(rng, steps=80, noise=0.0)):
        v_true = 5.0 if k < 40 else 6.0
        y = p + s * (v_true - 4.0) + rng.normal(0, 0.04, p.shape)
        for est in (fast, slow):
            est.update(
                start=start,
                observed=y,
                predicted=p,
                sensitivity=s,
                model_velocity_factor=4.0,
                elapsed=1.0,
            )
    assert abs(fast.velocity_factor - 6.0) < 0.02
    assert abs(slow.velocity_factor - 5.5) < 0.1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"initial": 0.0}, "initial"),
        ({"initial": 4.0, "forgetting_time": -1.0}, "forgetting_time"),
        ({"initial": 4.0, "gate": math.nan}, "gate"),
        ({"initial": 4.0, "bounds": (5.0, 9.0)}, "bounds"),
    ],
)
def test_bad_settings_are_named(kwargs, match):
    v = kwargs.pop("initial")
    with pytest.raises(ValueError, match=match):
        VelocityEstimator(v, **kwargs)
