"""Scan-segment distances and the action-at-a-distance law (paper eqs. 8–9)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.engine import path_distance_cap
from tvflow.engine._geometry import nearest_distance, segment_distances
from tvflow.engine._reach import action_prefactor
from tvflow.kernels import FlowParams


def test_segment_distance_against_dense_sampling_of_the_segment():
    rng = np.random.default_rng(0)
    paths = np.column_stack([rng.uniform(-20, 20, (30, 2)), rng.uniform(0, 2 * math.pi, 30)])
    pts = rng.uniform(-30, 30, (12, 2))
    l = 7.77
    s = np.linspace(-l, l, 200001)
    want = np.empty((30, 12))
    for c, (cx, cy, th) in enumerate(paths):
        seg = np.column_stack([cx + s * math.cos(th), cy + s * math.sin(th)])
        for i, p in enumerate(pts):
            want[c, i] = np.min(np.hypot(*(seg - p).T))
    got = segment_distances(paths, pts, l)
    np.testing.assert_allclose(got, want, atol=1e-4)  # sampling step 7.8e-5 µm
    np.testing.assert_allclose(nearest_distance(paths, pts, l), want.min(axis=1), atol=1e-4)


def test_segment_distance_simple_cases():
    path = np.array([[0.0, 0.0, 0.0]])  # along x, from -l to l
    pts = np.array([[0.0, 3.0], [10.0, 0.0], [-10.0, -4.0], [5.0, 0.0]])
    d = segment_distances(path, pts, 7.0)[0]
    np.testing.assert_allclose(d, [3.0, 3.0, 5.0, 0.0], atol=1e-15)


def test_action_prefactor_closed_form_at_paper_parameters():
    # B = (3/2)(1/(8 t0)) αβΔT0² U a² ∫A²dt, ∫cos⁴ = (3/4) t0  ⇒  B = (9/64) αβΔT0² U a²
    p = FlowParams()
    want = 9 / 64 * 5e-4 * 0.04 * 64 * (15.54 * 2000) * 16
    assert action_prefactor(p) == pytest.approx(want, rel=1e-14)
    assert action_prefactor(p) == pytest.approx(89.5, abs=0.05)  # physics.md
    # constant amplitude: ∫1 dt = 2 t0 = (8/3) × the cos² value
    pc = FlowParams(amplitude="constant")
    assert action_prefactor(pc) == pytest.approx(want * 8 / 3, rel=1e-14)


def test_action_prefactor_is_the_far_field_of_the_flow_model():
    """|ΔX| per second at distance r → v·B/r² (2-D dipole), computed by the kernels."""
    from tvflow.kernels import FlowModel

    for p in (FlowParams(), FlowParams(amplitude="constant", velocity_factor=2.0)):
        model = FlowModel(p, mode="exact")
        r = 400.0
        pts = np.array([[r, 0.0], [0.0, r], [r / math.sqrt(2), r / math.sqrt(2)]])
        speed = np.hypot(*model.scan_displacement(pts).T) * p.scan_frequency  # µm/s
        np.testing.assert_allclose(speed * r**2, p.velocity_factor * action_prefactor(p), rtol=2e-3)


def test_path_distance_cap_reproduces_physics_md():
    # v = 4, p = 10 %, Δt = 1.67 s: r ≈ 77 µm · (L/µm)^(−1/2)
    p = FlowParams(velocity_factor=4.0)
    r1 = path_distance_cap(p, duration=1.67, improvement=0.1, rms=1.0)
    assert r1 == pytest.approx(math.sqrt(4 * 89.51 * 1.67 / 0.1), rel=1e-3)
    assert round(r1) == 77
    assert path_distance_cap(p, duration=1.67, improvement=0.1, rms=4.0) == pytest.approx(r1 / 2)
    assert path_distance_cap(p, duration=1.67, improvement=0.1, rms=0.0) == math.inf
    with pytest.raises(ValueError, match="improvement"):
        path_distance_cap(p, duration=1.0, improvement=0.0, rms=1.0)
