"""Real camera stacks, offline: the pylon emulator fed with our frames, Micro-Manager's
DemoCamera. Each test skips, saying why, where its package is missing."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from tvflow.hardware import DriverError, SimCameraSettings, SimMicroscope, detect


def _scope(**kw):
    kw.setdefault("camera", SimCameraSettings(shape=(200, 240)))
    return SimMicroscope(
        np.array([[-4.0, 2.0], [5.0, -3.0], [0.5, 6.5]]), diffusion=0.0, seed=11, **kw
    )


@pytest.fixture
def pylon_emulator():
    pytest.importorskip("pypylon", reason="pypylon not installed (pip install 'tvflow[basler]')")
    os.environ.setdefault("PYLON_CAMEMU", "1")
    from tvflow.hardware import PylonEmulatorCamera

    scope = _scope()
    cam = PylonEmulatorCamera(scope.camera)
    yield scope, cam
    cam.close()


def test_pylon_emulator_delivers_our_frames_bit_for_bit(pylon_emulator):
    _, cam = pylon_emulator
    assert "Emu" in cam.device_class
    cam.start()
    for _ in range(3):
        frame = cam.snap()
        src = cam.last_source_frame
        assert frame.shape == (200, 240) == cam.shape
        np.testing.assert_array_equal(frame.image, src.image)
        assert frame.timestamp == src.timestamp


def test_detection_through_pylon_is_as_good(pylon_emulator):
    scope, cam = pylon_emulator
    cam.start()
    det = detect(cam.snap(), calibration=scope.true_calibration, expected_count=3)
    d = np.linalg.norm(scope.camera.last_truth[:, None] - det.positions[None], axis=2)
    r, c = linear_sum_assignment(d)
    assert det.ok and d[r, c].max() < 0.02


def test_pylon_camera_on_the_emulator_test_pattern():
    pytest.importorskip("pypylon", reason="pypylon not installed (pip install 'tvflow[basler]')")
    os.environ.setdefault("PYLON_CAMEMU", "1")
    from tvflow.hardware import PylonCamera

    with PylonCamera(roi=(320, 240), exposure=0.002) as cam:
        f = cam.snap()
        assert f.shape == (240, 320) and f.image.dtype == np.uint16 and f.image.max() > 0
        assert cam._cam.ExposureTime.Value == pytest.approx(2000.0)  # µs


def test_missing_pypylon_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pypylon", None)
    from tvflow.hardware import PylonCamera

    with pytest.raises(DriverError, match=r"tvflow\[basler\]"):
        PylonCamera()


def test_micromanager_demo_camera():
    pytest.importorskip(
        "pymmcore_plus", reason="pymmcore-plus not installed ('tvflow[micromanager]')"
    )
    pytest.importorskip("mm_test_adapters", reason="mm-test-adapters not installed")
    from tvflow.hardware import MicroManagerCamera

    cam = MicroManagerCamera.demo(exposure=0.003)
    try:
        assert cam.core.getExposure() == pytest.approx(3.0)
        cam.start()
        f = cam.snap()
        assert f.shape == cam.shape == (512, 512) and f.image.dtype == np.uint16
        cam.exposure = 0.004
        assert cam.core.getExposure() == pytest.approx(4.0)
    finally:
        cam.close()


def test_missing_pymmcore_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pymmcore_plus", None)
    from tvflow.hardware import MicroManagerCamera

    with pytest.raises(DriverError, match=r"tvflow\[micromanager\]"):
        MicroManagerCamera()
