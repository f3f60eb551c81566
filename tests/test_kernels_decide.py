"""The fused decision kernel: σ per candidate against numpy on the map's own positions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import PAPER
from tvflow.kernels import SCORE_PARTICLES_MAX, FlowModel, StepMapOptions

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


def _reference_sigma(final, targets, gamma, delta, cd, eps):
    """σ = γ L + δ V_LJ written out independently (paper eqs. 5–7), final (C, N, 2)."""
    d = final - targets
    rms = np.sqrt((d**2).sum(-1).mean(-1))
    sigma = gamma * rms
    if delta:
        n = final.shape[1]
        v = np.zeros(len(final))
        for i in range(n):
            for k in range(i + 1, n):
                r = np.linalg.norm(final[:, i] - final[:, k], axis=-1)
                with np.errstate(divide="ignore", invalid="ignore"):
                    term = 4 * eps * ((cd / r) ** 12 - (cd / r) ** 6)
                v += np.where(r < cd, np.where(r == 0, np.inf, term), 0.0)
        sigma = sigma + delta * v
    return sigma


POSITION_ERROR_UM = 1e-5
"""The fused kernel's f32 tables move a position by at most this (0.01 nm: coefficients
of up to ~50 µm rounded to 2⁻²⁴ relative, B-spline weights summing to 1)."""


def _sigma_sensitivity(final, gamma, delta, cd, eps):
    """An upper bound of |∂σ/∂x| summed over every coordinate, per candidate: γ for the RMS
    (1-Lipschitz in any one position), plus δ·2·Σ|dV/dr| over the pairs within 2d."""
    bound = np.full(len(final), gamma * final.shape[1])
    n = final.shape[1]
    for i in range(n):
        for k in range(i + 1, n):
            r = np.linalg.norm(final[:, i] - final[:, k], axis=-1)
            x6 = (cd / np.maximum(r, 1e-12)) ** 6
            dv = np.abs(4 * eps * (-12 * x6 * x6 + 6 * x6) / np.maximum(r, 1e-12))
            bound += np.where(r < cd, 2 * 2 * delta * dv, 0.0)
    return bound


@pytest.mark.parametrize(("n_particles", "delta"), [(9, 0.0), (25, 0.0), (9, 0.5), (40, 0.02)])
def test_fused_sigma_matches_numpy(n_particles, delta):
    model = _model()
    rng = np.random.default_rng(n_particles)
    particles = rng.uniform(-40, 40, (n_particles, 2))
    targets = rng.uniform(-40, 40, (n_particles, 2))
    C = 600
    paths = np.column_stack([rng.uniform(-60, 60, (C, 2)), rng.uniform(0, 2 * np.pi, C)])
    counts = rng.choice([417, 1670, 3340], C)  # mixed scan counts in one call, odd n included
    weights = {"rms_weight": 0.023, "repulsion_weight": delta, "critical_distance": 8.8}
    got = model.score_candidates(particles, paths, scan_counts=counts, targets=targets, **weights)
    final = np.empty((C, n_particles, 2))
    for n in np.unique(counts):
        sel = counts == n
        final[sel] = model.trajectories(particles, paths[sel], scan_count=int(n))
    ref = _reference_sigma(final, targets, 0.023, delta, 8.8, 1.0)
    # f32 tables: every position within 0.01 nm of the f64 look-up, so σ within that
    # times its sensitivity (and far closer than 1 nm would allow)
    tolerance = POSITION_ERROR_UM * _sigma_sensitivity(final, 0.023, delta, 8.8, 1.0)
    assert np.all(np.abs(got.sigma - ref) <= tolerance + 1e-12 * np.abs(ref))
    np.testing.assert_allclose(got.sigma, ref, rtol=1e-4)
    assert got.best == int(np.argmin(ref))


def test_fused_edge_cases_and_errors():
    model = _model()
    paths = np.array([[100.0, 100.0, 0.0], [-100.0, 100.0, 1.0]])
    # two coincident particles far from both paths: infinite repulsion, finite RMS
    particles = np.array([[0.0, 0.0], [0.0, 0.0]])
    got = model.score_candidates(
        particles, paths, scan_counts=50, targets=particles, rms_weight=1.0, repulsion_weight=1.0
    )
    assert np.isinf(got.sigma).all() and got.best == 0
    plain = model.score_candidates(
        particles, paths, scan_counts=50, targets=particles, rms_weight=1.0
    )
    assert np.isfinite(plain.sigma).all()
    empty = model.score_candidates(
        particles, np.zeros((0, 3)), scan_counts=50, targets=particles, rms_weight=1.0
    )
    assert empty.sigma.shape == (0,) and empty.best == -1
    with pytest.raises(ValueError, match="scan_counts"):
        model.score_candidates(
            particles, paths, scan_counts=[1, 2, 3], targets=particles, rms_weight=1.0
        )
    with pytest.raises(ValueError, match="scan_counts"):
        model.score_candidates(
            particles, paths, scan_counts=np.array([1.5, 2.0]), targets=particles, rms_weight=1.0
        )
    with pytest.raises(ValueError, match=r"^rms_weight must be > 0, got 0$"):
        model.score_candidates(particles, paths, scan_counts=5, targets=particles, rms_weight=0)
    with pytest.raises(ValueError, match=r"^critical_distance must be > 0 µm, got -1.0$"):
        model.score_candidates(
            particles,
            paths,
            scan_counts=5,
            targets=particles,
            rms_weight=1.0,
            critical_distance=-1.0,
        )
    many = np.random.default_rng(0).uniform(-50, 50, (SCORE_PARTICLES_MAX + 1, 2))
    with pytest.raises(ValueError, match="up to 256 particles"):
        model.score_candidates(
            many, paths, scan_counts=5, targets=many, rms_weight=1.0, repulsion_weight=1.0
        )
    with pytest.raises(ValueError, match="needs mode='map'"):
        FlowModel(PAPER, mode="table").score_candidates(
            particles, paths, scan_counts=5, targets=particles, rms_weight=1.0
        )


def test_large_batches_score_in_cache_order_without_changing_any_score():
    # Above LOCALITY_MIN_CANDIDATES the look-ups run in `locality_order`; each score must
    # be what the same candidate gets in a small (unordered) call.
    from tvflow.kernels._decide import LOCALITY_MIN_CANDIDATES, locality_order

    model = _model()
    rng = np.random.default_rng(3)
    particles = rng.uniform(-20, 20, (9, 2))
    targets = rng.uniform(-20, 20, (9, 2))
    C = LOCALITY_MIN_CANDIDATES + 500
    paths = np.column_stack([rng.uniform(-60, 60, (C, 2)), rng.uniform(-7, 7, C)])
    order = locality_order(paths)
    assert order is not None and sorted(order.tolist()) == list(range(C))
    assert not np.array_equal(order, np.arange(C))
    weights = {"rms_weight": 0.023, "repulsion_weight": 0.3, "critical_distance": 8.8}
    big = model.score_candidates(particles, paths, scan_counts=1670, targets=targets, **weights)
    small = np.concatenate(
        [
            model.score_candidates(
                particles, paths[i : i + 1000], scan_counts=1670, targets=targets, **weights
            ).sigma
            for i in range(0, C, 1000)
        ]
    )
    np.testing.assert_array_equal(big.sigma, small)
    assert big.best == int(np.argmin(small))


def test_a_wider_set_of_maps_gives_the_same_scores_and_a_missing_count_is_refused():
    """`map_counts` only chooses the set of maps on the device (a dose ladder's, say): a
    subset of its doses scores as with a set of its own."""
    model = _model()
    rng = np.random.default_rng(5)
    particles = rng.uniform(-20, 20, (9, 2))
    targets = rng.uniform(-20, 20, (9, 2))
    paths = np.column_stack([rng.uniform(-30, 30, (300, 2)), rng.uniform(0, 6.3, 300)])
    counts = rng.choice([104, 209], 300)
    weights = {"rms_weight": 0.023, "repulsion_weight": 0.3, "critical_distance": 8.8}
    own = model.score_candidates(particles, paths, scan_counts=counts, targets=targets, **weights)
    ladder = model.score_candidates(
        particles, paths, scan_counts=counts, targets=targets, map_counts=[52, 104, 209, 418],
        **weights,
    )  # fmt: skip
    np.testing.assert_allclose(ladder.sigma, own.sigma, rtol=1e-9, atol=1e-12)
    assert ladder.best == own.best
    with pytest.raises(ValueError, match=r"missing \[209\]"):
        model.score_candidates(
            particles, paths, scan_counts=counts, targets=targets, map_counts=[104], **weights
        )
