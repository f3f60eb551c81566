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
    np.testing.assert_allclose(got.sigma, ref, rtol=1e-12, atol=0)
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
    with pytest.raises(ValueError, match="rms_weight"):
        model.score_candidates(particles, paths, scan_counts=5, targets=particles, rms_weight=0)
    many = np.random.default_rng(0).uniform(-50, 50, (SCORE_PARTICLES_MAX + 1, 2))
    with pytest.raises(ValueError, match="up to 256 particles"):
        model.score_candidates(
            many, paths, scan_counts=5, targets=many, rms_weight=1.0, repulsion_weight=1.0
        )
    with pytest.raises(ValueError, match="needs mode='map'"):
        FlowModel(PAPER, mode="table").score_candidates(
            particles, paths, scan_counts=5, targets=particles, rms_weight=1.0
        )
