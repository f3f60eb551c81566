"""Affine fits, calibration files, the safe field, and end-to-end rig calibration."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from tvflow.hardware import (
    Affine2D,
    Calibration,
    FieldError,
    HardwareValueError,
    ScannerCalibrationError,
    ScanProgram,
    SimCameraSettings,
    SimMicroscope,
    calibrate_sim,
    fit_affine,
    grid,
)

CAM = Affine2D(((0.1618, 0.0021, -41.3), (-0.0019, 0.1623, -40.8)))
DRIVE = Affine2D.similarity(0.098, math.radians(-1.7), (0.12, -0.08))


def test_affine_apply_inverse_compose():
    pts = np.random.default_rng(0).uniform(-100, 100, (20, 2))
    np.testing.assert_allclose(CAM.inverse().apply(CAM.apply(pts)), pts, atol=1e-10)
    both = CAM.then(DRIVE)
    np.testing.assert_allclose(both.apply(pts), DRIVE.apply(CAM.apply(pts)), atol=1e-12)
    assert CAM.apply(np.array([0.0, 0.0])).shape == (2,)
    assert Affine2D.similarity(0.2, 0.3).scale == pytest.approx(0.2)
    with pytest.raises(HardwareValueError, match="singular"):
        Affine2D(((1, 2, 0), (2, 4, 0)))
    with pytest.raises(HardwareValueError, match="2x3"):
        Affine2D(((1, 0), (0, 1)))


def test_fit_affine_recovers_the_map_and_reports_residuals():
    src = grid(6, 80.0, centre=(512, 512))
    noise = np.random.default_rng(1).normal(0, 0.004, src.shape)
    fit = fit_affine(src, CAM.apply(src) + noise)
    np.testing.assert_allclose(fit.transform.array[:, :2], CAM.array[:, :2], atol=2e-5)
    np.testing.assert_allclose(fit.transform.apply(src), CAM.apply(src), atol=0.004)
    assert fit.point_count == fit.inlier_count == 36
    assert 0.002 < fit.rms_residual < 0.008 and fit.max_residual >= fit.rms_residual
    exact = fit_affine(src, CAM.apply(src))
    np.testing.assert_allclose(exact.transform.array, CAM.array, atol=1e-9)
    assert exact.rms_residual < 1e-9


def test_fit_affine_drops_outliers_with_a_threshold():
    src = grid(5, 100.0)
    dst = CAM.apply(src)
    dst[3] += [5.0, -4.0]  # a mis-detected point
    fit = fit_affine(src, dst, outlier_threshold=0.5)
    assert fit.inlier_count == 24
    np.testing.assert_allclose(fit.transform.array, CAM.array, atol=1e-9)


def test_fit_affine_refuses_degenerate_input():
    with pytest.raises(ScannerCalibrationError, match=">= 3"):
        fit_affine([[0, 0], [1, 1]], [[0, 0], [1, 1]])
    with pytest.raises(ScannerCalibrationError, match="collinear"):
        fit_affine([[0, 0], [1, 1], [2, 2], [3, 3]], [[0, 0], [1, 1], [2, 2], [3, 3]])
    with pytest.raises(HardwareValueError, match="differ"):
        fit_affine([[0, 0], [1, 0], [0, 1]], [[0, 0], [1, 0]])


def _cal() -> Calibration:
    return Calibration(
        CAM, DRIVE, (-7.0, -6.0), (7.5, 6.5), camera_residual_um=0.004, drive_residual_um=0.003
    )


def test_calibration_round_trips_through_a_file(tmp_path):
    cal = _cal()
    path = tmp_path / "cal.json"
    cal.save(path)
    back = Calibration.load(path)
    assert back == cal  # floats survive exactly
    pts = np.random.default_rng(2).uniform(-30, 30, (10, 2))
    np.testing.assert_array_equal(back.to_drive(pts), cal.to_drive(pts))
    np.testing.assert_allclose(cal.from_drive(cal.to_drive(pts)), pts, atol=1e-10)
    np.testing.assert_allclose(cal.sample_to_pixels(cal.pixels_to_sample(pts)), pts, atol=1e-9)
    data = json.loads(path.read_text())
    assert data["format"] == "tvflow-calibration" and data["version"] == 1


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(format="other"), "not a tvflow-calibration"),
        (lambda d: d.update(version=7), "version"),
        (lambda d: d.update(colour="red"), "unknown calibration field"),
        (lambda d: d.pop("sample_to_drive"), "lacks"),
        (lambda d: d.update(drive_low=[1, 1], drive_high=[0, 0]), "empty"),
        (lambda d: d.update(camera_to_sample=[[1, 2, 3]]), "2x3"),
    ],
)
def test_calibration_load_names_what_is_wrong(tmp_path, edit, match):
    data = _cal().to_dict()
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ScannerCalibrationError, match=match):
        Calibration.load(path)


def test_calibration_load_refuses_bad_json(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(ScannerCalibrationError, match="JSON"):
        Calibration.load(path)


def test_safe_field():
    cal = _cal()
    corners = cal.field_corners()
    np.testing.assert_allclose(
        cal.to_drive(corners), [[-7, -6], [7.5, -6], [7.5, 6.5], [-7, 6.5]], atol=1e-12
    )
    assert cal.contains(corners).all()
    centre = cal.from_drive(np.array([0.25, 0.25]))
    assert cal.contains(centre[None])[0]
    outside = cal.from_drive(np.array([[7.6, 0.0], [0.0, -6.1]]))
    assert not cal.contains(outside).any()
    ok = ScanProgram(tuple(centre), 0.3, duration=0.1)
    cal.check_program(ok)
    # A program whose centre is inside but whose end pokes out is refused, naming the end.
    edge = cal.from_drive(np.array([7.0, 0.0]))
    with pytest.raises(FieldError, match="scan end") as info:
        cal.check_program(ScanProgram(tuple(edge), math.radians(-1.7), duration=0.1))
    assert "safe field" in str(info.value)


def test_calibrate_sim_end_to_end_recovers_the_true_maps():
    true_cam = Affine2D.similarity(0.1612, math.radians(1.3), (-30.0, -32.0))
    true_drive = Affine2D.similarity(0.104, math.radians(-2.0), (0.2, 0.1))
    scope = SimMicroscope(
        np.array([[3.0, 2.0]]),
        diffusion=0.01,
        seed=7,
        camera=SimCameraSettings(shape=(384, 384)),
        camera_to_sample=true_cam,
        sample_to_drive=true_drive,
    )
    before = scope.positions
    cal = calibrate_sim(
        scope,
        slide_count=5,
        slide_spacing=10.0,
        drive_span=2.5,
        drive_count=4,
        guess=Affine2D.similarity(0.162, 0.0, (-31.0, -31.0)),
    )
    pts = grid(5, 10.0)
    np.testing.assert_allclose(cal.pixels_to_sample(true_cam.inverse().apply(pts)), pts, atol=0.01)
    np.testing.assert_allclose(cal.to_drive(pts), true_drive.apply(pts), atol=0.002)
    assert cal.camera_residual_um < 0.01 and cal.drive_residual_um < 0.02
    assert cal.drive_low == (-2.5, -2.5) and cal.drive_high == (2.5, 2.5)
    # The sample is back, the laser off, the camera as it was.
    assert scope.scanner.idle and not scope.camera.running
    assert np.linalg.norm(scope.positions - before) < 0.5
    # The fitted calibration drives the scanner: inside accepted, outside refused.
    scope.scanner.calibration = cal
    scope.scanner.apply(ScanProgram((0.0, 0.0), 0.0, duration=0.01))
    with pytest.raises(FieldError):
        scope.scanner.apply(ScanProgram((20.0, 0.0), 0.0, duration=0.01))
    assert scope.scanner.idle
