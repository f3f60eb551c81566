"""Per-scan displacement and instantaneous velocity against scipy/mpmath references."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import OTHER, PAPER
from flow_reference import scan_displacement_quad, u11_literal
from tvflow.kernels import FlowModel, FlowParams


def _points(p: FlowParams) -> np.ndarray:
    l, a = p.half_length, p.heat_spot_radius
    return np.array(
        [
            [0.0, 0.0],  # spot centre at mid-scan
            [0.3 * l, 0.0],  # on the path
            [l, 0.0],
            [-l, 0.0],  # path ends
            [0.4 * l, 0.01],  # 0.01 µm off the path
            [-0.2 * l, -0.01],
            [1.3 * l, 0.5 * a],  # near field
            [-0.5 * l, 1.5 * a],
            [0.0, 2.5 * a],
            [l + 2 * a, -a],
            [30.0, 0.0],
            [0.0, 40.0],
            [100.0, 50.0],
            [-180.0, 170.0],
            [250.0, 0.0],
            [0.0, -250.0],
        ]
    )


_REF: dict = {}


def reference(p: FlowParams) -> np.ndarray:
    key = p
    if key not in _REF:
        _REF[key] = np.array([scan_displacement_quad(x, y, p) for x, y in _points(p)])
    return _REF[key]


CASES = [
    pytest.param(mode, prec, params, id=f"{mode}-{prec}-{name}")
    for mode in ("exact", "table")
    for prec in ("f64", "f32")
    for name, params in (("paper", PAPER), ("other", OTHER))
]


@pytest.mark.parametrize(("mode", "precision", "params"), CASES)
def test_scan_displacement_matches_quadrature(mode, precision, params):
    model = FlowModel(params, mode=mode, precision=precision)
    got = model.scan_displacement(_points(params))
    ref = reference(params)
    err = np.linalg.norm(got - ref, axis=1) / np.linalg.norm(ref, axis=1)
    bar = 1e-9 if (mode, precision) == ("exact", "f64") else 1e-4
    assert err.max() < bar, f"worst relative error {err.max():.3g} at point {err.argmax()}"


def test_reference_values_of_physics_md():
    """Sanity of the whole chain against the values checked to 30 digits in physics.md."""
    model = FlowModel(PAPER, mode="exact")
    got = model.scan_displacement([[0, 0], [0, 10], [30, 0], [7.77, 0]])
    want = [
        -1.7617778687114233e-3,
        3.3738766498658405e-4,
        -5.0548226624877754e-5,
        -7.4199928509122134e-4,
    ]
    np.testing.assert_allclose(got[:, 0], want, rtol=1e-10)
    np.testing.assert_allclose(got[:, 1], 0.0, atol=1e-18)


@pytest.mark.parametrize("params", [PAPER, OTHER], ids=["paper", "other"])
def test_velocity_is_eq2(params):
    model = FlowModel(params, mode="exact")
    pts = _points(params)[:10]
    t0 = params.half_period
    for t in (-t0, -0.5 * t0, 0.0, 0.13 * t0, 0.9 * t0):
        got = model.velocity(pts, t)
        ref = np.array([u11_literal(x, y, t, params) for x, y in pts])
        # At t = ±t0 the cos² amplitude vanishes (to ~1e-65); compare on the scale of U.
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * params.scan_speed)


def test_velocity_integrates_to_scan_displacement():
    """∫ C v u11 dt over one scan is the scan displacement (eq. 1)."""
    p = dataclasses.replace(PAPER, velocity_factor=3.0)
    model = FlowModel(p, mode="exact")
    pts = np.array([[2.0, 1.0], [-9.0, 4.0], [15.0, -6.0]])
    x, w = np.polynomial.legendre.leggauss(200)
    t0 = p.half_period
    acc = sum(wi * model.velocity(pts, float(t0 * xi)) for xi, wi in zip(x, w, strict=False)) * t0
    np.testing.assert_allclose(
        p.displacement_prefactor * p.velocity_factor * acc,
        model.scan_displacement(pts),
        rtol=1e-9,
    )


@pytest.mark.parametrize("mode", ["exact", "table"])
def test_symmetry_and_sign(mode):
    model = FlowModel(PAPER, mode=mode)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-30, 30, (50, 2))
    d = model.scan_displacement(pts)
    mirror = [
        (np.array([-1, 1]), np.array([1, -1])),  # x -> -x: ΔX_x even, ΔX_y odd
        (np.array([1, -1]), np.array([1, -1])),  # y -> -y: ΔX_x even, ΔX_y odd
    ]
    for flip, sign in mirror:
        np.testing.assert_allclose(
            model.scan_displacement(pts * flip), d * sign, rtol=1e-6, atol=1e-14
        )
    # On both axes ΔY = 0; along the whole x axis the motion is towards −x.
    axis_x = np.column_stack([np.linspace(-60, 60, 41), np.zeros(41)])
    dx = model.scan_displacement(axis_x)
    assert np.all(dx[:, 0] < 0)
    np.testing.assert_allclose(dx[:, 1], 0.0, atol=1e-15)
    # At x = 0: against the scan for |y| < 5.509 µm, return flow beyond.
    ys = np.array([0.0, 2.0, 5.4, 5.6, 8.0, 20.0])
    d0 = model.scan_displacement(np.column_stack([np.zeros_like(ys), ys]))
    assert np.all(d0[:3, 0] < 0) and np.all(d0[3:, 0] > 0)


def test_independent_of_scan_frequency():
    pts = np.array([[0.0, 0.0], [5.0, 2.0], [-20.0, 9.0]])
    base = FlowModel(PAPER).scan_displacement(pts)
    for f in (500.0, 7000.0):
        other = FlowModel(dataclasses.replace(PAPER, scan_frequency=f)).scan_displacement(pts)
        np.testing.assert_allclose(other, base, rtol=1e-12)


@pytest.mark.parametrize("mode", ["exact", "table"])
def test_far_field_is_a_dipole(mode):
    model = FlowModel(PAPER, mode=mode)
    r = np.geomspace(20, 160, 30)
    phis = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    mean_mag = []
    for radius in r:
        pts = np.column_stack([radius * np.cos(phis), radius * np.sin(phis)])
        mean_mag.append(np.mean(np.linalg.norm(model.scan_displacement(pts), axis=1)))
    slope = np.polyfit(np.log(r), np.log(mean_mag), 1)[0]
    assert abs(slope + 2.0) < 1e-3, slope
    # Along single directions the quadrupole still bends it by about 1 % at r = 20.
    for phi in (0.0, 1.0, math.pi / 2):
        pts = np.column_stack([r * math.cos(phi), r * math.sin(phi)])
        mag = np.linalg.norm(model.scan_displacement(pts), axis=1)
        assert abs(np.polyfit(np.log(r), np.log(mag), 1)[0] + 2.0) < 0.02
    # r² |ΔX| -> (3/16) C l a² at large r
    p = PAPER
    pts = np.array([[3000.0, 0.0]])
    lim = 3 / 16 * p.displacement_prefactor * p.half_length * p.heat_spot_radius**2
    np.testing.assert_allclose(
        3000.0**2 * np.linalg.norm(model.scan_displacement(pts)), lim, rtol=1e-5
    )


def test_displacement_scales_with_amplitude_parameters():
    """α, β, ΔT0² and v only scale the field (one table serves them all)."""
    pts = np.array([[1.0, 0.5], [12.0, -3.0]])
    base = FlowModel(PAPER, mode="table").scan_displacement(pts)
    q = dataclasses.replace(
        PAPER,
        thermal_expansion=1e-3,
        thermal_viscosity=0.02,
        peak_temperature_rise=4.0,
        velocity_factor=7.0,
    )
    factor = (1e-3 * 0.02 * 16 * 7) / (5e-4 * 0.04 * 64 * 1)
    np.testing.assert_allclose(
        FlowModel(q, mode="table").scan_displacement(pts), factor * base, rtol=1e-12
    )
