"""The scoring kernel's closed-form far-field tail against the scan-by-scan kernel."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import OTHER, PAPER
from tvflow.kernels import FlowModel, StepMapOptions
from tvflow.kernels._far_tail import TAIL_TOLERANCE_NM

QUIET = StepMapOptions(progress=False)


def _tail_distance_nm(model, ref_model, q: np.ndarray, n: int) -> np.ndarray:
    """|tail(q) − scan by scan| [nm] per path-frame point q (M, 2): each point is the one
    particle of a fused score with rms_weight 1 and its exact final position as target,
    so that σ is the distance itself."""
    exact = ref_model.trajectories(q, np.zeros((1, 3)), scan_count=n)[0]
    out = [
        model.score_candidates(
            q[i : i + 1], np.zeros((1, 3)), scan_counts=n, targets=exact[i : i + 1],
            rms_weight=1.0,
        ).sigma[0]
        for i in range(len(q))
    ]  # fmt: skip
    return np.array(out) * 1e3


@pytest.mark.parametrize(
    ("params", "n"),
    [(dataclasses.replace(PAPER, velocity_factor=9.0), 3340), (PAPER, 837), (OTHER, 1500)],
)
def test_tail_within_its_tolerance_of_scan_by_scan(params, n):
    model = FlowModel(params, mode="map", map_options=QUIET)
    ref_model = FlowModel(params, mode="table")
    row = model._maps.tail_row(n)
    radius = math.sqrt(row[0])
    # it serves beyond the near field only, and far enough in to matter
    assert model._maps.constants.table_box[0] < radius < 100.0
    rng = np.random.default_rng(n)
    r = radius * np.concatenate([[1.0, 1.0, 1.0], rng.uniform(1.0, 4.0, 21)])
    a = rng.uniform(0, 2 * np.pi, len(r))
    q = np.column_stack([r * np.cos(a), r * np.sin(a)])
    err = _tail_distance_nm(model, ref_model, q, n)
    assert err.max() < TAIL_TOLERANCE_NM, f"{err.max():.2g} nm at {q[err.argmax()]}"
    # a point just inside the radius is looked up in the table instead: 1 nm holds there too
    inside = _tail_distance_nm(model, ref_model, np.array([[0.0, 0.98 * radius]]), n)
    assert inside[0] < 1.0


def test_tail_of_one_and_two_scans_is_their_far_field():
    # the discrete flow's own coefficients: one scan is q + S G, two add J h and H(h, h)/2
    model = FlowModel(PAPER, mode="map", map_options=QUIET)
    ref_model = FlowModel(PAPER, mode="table")
    for n in (1, 2):
        radius = math.sqrt(model._maps.tail_row(n)[0])
        q = np.array([[radius * 1.01, 0.0], [0.0, -radius * 1.5], [radius, radius]])
        assert _tail_distance_nm(model, ref_model, q, n).max() < 1e-4


def test_scores_with_and_without_the_tail_agree():
    model = FlowModel(
        dataclasses.replace(PAPER, velocity_factor=9.0), mode="map", map_options=QUIET
    )
    radius = model.far_tail_radius(3340)
    assert radius == math.sqrt(model._maps.tail_row(3340)[0])
    rng = np.random.default_rng(5)
    particles = rng.uniform(-20, 20, (9, 2))
    targets = rng.uniform(-20, 20, (9, 2))
    paths = np.column_stack([rng.uniform(-88, 88, (5000, 2)), rng.uniform(0, 2 * np.pi, 5000)])
    kw = {"scan_counts": 3340, "targets": targets, "rms_weight": 0.023}
    tail = model.score_candidates(particles, paths, **kw)
    tables = model.score_candidates(particles, paths, far_tail=False, **kw)
    # positions within 0.002 nm (tail) and the maps' own error: σ = γ·RMS moves by γ times that
    np.testing.assert_allclose(tail.sigma, tables.sigma, rtol=0, atol=0.023 * 1e-5)
    assert not np.array_equal(tail.sigma, tables.sigma)  # the tail did serve
