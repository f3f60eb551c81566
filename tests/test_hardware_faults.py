"""Fault injection in the simulated microscope: each fault does what it says, at its rate,
reproducibly, and leaves the laser blanked."""

from __future__ import annotations

import numpy as np
import pytest
from tvflow.hardware import (
    Detector,
    HardwareGlitch,
    HardwareValueError,
    ScanProgram,
    SimCameraSettings,
    SimMicroscope,
)
from tvflow.hardware._config import hardware_config
from tvflow.hardware._faults import SimFaults

START = np.array([[-20.0, -20.0], [0.0, 0.0], [20.0, 15.0], [-15.0, 18.0], [18.0, -16.0]])
SMALL = SimCameraSettings(shape=(384, 384))


def _scope(**faults) -> SimMicroscope:
    return SimMicroscope(START, diffusion=0.0, camera=SMALL, faults=SimFaults(**faults))


def _found(scope, detector) -> int:
    return len(detector.detect(scope.camera.snap()).positions)


@pytest.fixture(scope="module")
def detector():
    clean = SimMicroscope(START, diffusion=0.0, camera=SMALL)
    return Detector(clean.true_calibration)


def test_a_clean_rig_shows_every_bead(detector):
    scope = _scope()
    scope.camera.start()
    assert scope.injector is None
    assert _found(scope, detector) == len(START)


def test_blank_frames_show_no_bead(detector):
    scope = _scope(blank_frame_rate=1.0)
    scope.camera.start()
    assert [_found(scope, detector) for _ in range(3)] == [0, 0, 0]
    assert scope.fault_counts["blank_frame"] == 3


def test_lost_beads_are_missing_at_their_rate(detector):
    scope = _scope(lost_bead_rate=0.4, seed=3)
    scope.camera.start()
    found = [_found(scope, detector) for _ in range(40)]
    lost = scope.fault_counts["lost_bead"]
    # every frame shows exactly the beads the injector kept (ground truth)
    assert sum(found) == 40 * len(START) - lost
    # and the rate is right: binomial(200, 0.4) is 80 ± 7 (1 σ)
    assert 50 <= lost <= 110


def test_camera_errors_are_glitches(detector):
    scope = _scope(camera_error_rate=1.0)
    scope.camera.start()
    with pytest.raises(HardwareGlitch, match="injected"):
        scope.camera.snap()
    assert scope.fault_counts["camera_error"] == 1


def test_scanner_errors_are_glitches_and_leave_the_laser_blanked():
    scope = _scope(scanner_error_rate=1.0)
    with pytest.raises(HardwareGlitch, match="injected"):
        scope.scanner.apply(ScanProgram((0.0, 0.0), 0.3, duration=0.2))
    assert scope.scanner.idle and scope.sample.spot is None
    assert scope.scanner.applied == []


def test_faults_are_reproducible_and_leave_the_motion_alone():
    a, b = _scope(lost_bead_rate=0.3, seed=1), _scope(lost_bead_rate=0.3, seed=1)
    va = [a.injector.visible(5) for _ in range(20)]
    vb = [b.injector.visible(5) for _ in range(20)]
    np.testing.assert_array_equal(va, vb)
    clean = SimMicroscope(START, diffusion=0.01, camera=SMALL, seed=7)
    faulty = SimMicroscope(
        START, diffusion=0.01, camera=SMALL, seed=7, faults=SimFaults(blank_frame_rate=0.5)
    )
    for scope in (clean, faulty):
        scope.clock.sleep(3.0)
        scope.camera.start()
        scope.camera.snap()
    np.testing.assert_array_equal(clean.positions, faulty.positions)


def test_the_faults_table_is_read_and_checked():
    hw = hardware_config(
        {"sim": {"faults": {"blank_frame_rate": 1, "lost_bead_rate": 0.05, "seed": 4}}}
    )
    assert hw.sim.faults == SimFaults(blank_frame_rate=1.0, lost_bead_rate=0.05, seed=4)
    for bad, match in [
        ({"camera_error_rate": 1.5}, r"camera_error_rate must be in \[0, 1\]"),
        ({"scanner_error_rate": -0.1}, "scanner_error_rate"),
        ({"blank_frame_rate": "often"}, "must be a number"),
        ({"dropped_frames": 0.1}, "unknown key hardware.sim.faults.dropped_frames"),
    ]:
        with pytest.raises(HardwareValueError, match=match):
            hardware_config({"sim": {"faults": bad}})
    with pytest.raises(HardwareValueError, match="faults"):
        SimFaults(lost_bead_rate=2.0)
