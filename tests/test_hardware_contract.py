"""One contract every camera and scanner implementation passes (python-microscope style).

Each implementation enters through a fixture that yields the device plus a probe of what
is physically true (for scanners: is the laser on, as the sample or the wire sees it).
Drivers whose SDK is missing are skipped with the reason.
"""

from __future__ import annotations

import itertools
import os
import time

import numpy as np
import pytest
from tvflow.hardware import (
    DeviceStateError,
    DriverError,
    FieldError,
    Frame,
    HardwareError,
    HardwareValueError,
    NidaqScanner,
    ScanProgram,
    SimCameraSettings,
    SimMicroscope,
)
from tvflow.hardware.testing import FakeNidaqmx

SMALL = SimCameraSettings(shape=(128, 160))


def _sim(**kw) -> SimMicroscope:
    return SimMicroscope(
        np.array([[0.0, 0.0], [6.0, 3.0]]), diffusion=0.0, seed=1, camera=SMALL, **kw
    )


# -- cameras -------------------------------------------------------------------------
def _camera_sim():
    return _sim().camera


def _camera_pylon_emulator():
    pytest.importorskip("pypylon", reason="pypylon not installed (pip install 'tvflow[basler]')")
    os.environ.setdefault("PYLON_CAMEMU", "1")
    from tvflow.hardware import PylonEmulatorCamera

    return PylonEmulatorCamera(_sim().camera)


def _camera_micromanager():
    pytest.importorskip(
        "pymmcore_plus", reason="pymmcore-plus not installed ('tvflow[micromanager]')"
    )
    pytest.importorskip("mm_test_adapters", reason="mm-test-adapters not installed")
    from tvflow.hardware import MicroManagerCamera

    return MicroManagerCamera.demo()


CAMERAS = {
    "sim": _camera_sim,
    "pylon-emulator": _camera_pylon_emulator,
    "micromanager-demo": _camera_micromanager,
}


@pytest.fixture(params=sorted(CAMERAS))
def camera(request):
    cam = CAMERAS[request.param]()
    yield cam
    cam.close()


def test_camera_is_stopped_after_construction(camera):
    assert not camera.running
    with pytest.raises(DeviceStateError, match="not started"):
        camera.snap()


def test_camera_snaps_uint16_frames_with_timestamp_and_exposure(camera):
    camera.exposure = 0.005
    camera.start()
    frames = [camera.snap() for _ in range(3)]
    for f in frames:
        assert isinstance(f, Frame)
        assert f.image.dtype == np.uint16 and f.image.ndim == 2
        assert f.exposure == pytest.approx(0.005)
        assert np.isfinite(f.timestamp)
        assert not f.image.flags.writeable
    assert [f.index for f in frames] == [frames[0].index + k for k in range(3)]
    assert all(b.timestamp >= a.timestamp for a, b in itertools.pairwise(frames))
    camera.stop()
    assert not camera.running


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "fast", True, 1e6])
def test_camera_refuses_bad_exposure(camera, bad):
    before = camera.exposure
    with pytest.raises(HardwareValueError, match="exposure"):
        camera.exposure = bad
    assert camera.exposure == before


def test_camera_start_stop_are_idempotent_and_close_is_final(camera):
    camera.start()
    camera.start()
    camera.stop()
    camera.stop()
    camera.close()
    camera.close()
    assert camera.closed and not camera.running
    with pytest.raises(DeviceStateError, match="closed"):
        camera.start()
    with pytest.raises(DeviceStateError):
        camera.snap()


def test_camera_context_manager_stops_on_error(camera):
    with pytest.raises(RuntimeError), camera:
        assert camera.running
        raise RuntimeError("boom")
    assert camera.closed and not camera.running


def test_camera_errors_share_the_root():
    assert issubclass(DeviceStateError, HardwareError)
    assert issubclass(HardwareValueError, ValueError)


# -- scanners ------------------------------------------------------------------------
class _SimProbe:
    """The sample's view: laser on = a scan running or the beam parked."""

    def __init__(self, scope: SimMicroscope) -> None:
        self.scope = scope
        self.wait_s = 0.0  # virtual clock

    def laser_on(self) -> bool:
        s = self.scope.sample
        s.advance_to(self.scope.clock.now())
        return s._scan is not None or s.spot is not None

    def let_time_pass(self, seconds: float) -> None:
        self.scope.clock.sleep(seconds)


class _WireProbe:
    """The DAQ wire's view: laser on = any voltage on the amplitude output."""

    def __init__(self, fake: FakeNidaqmx, channel: str) -> None:
        self.wire = fake.wire
        self.channel = channel

    def laser_on(self) -> bool:
        regen = self.wire.regenerated(self.channel)
        return (regen is not None and regen.max() > 0) or self.wire.voltage(self.channel) != 0.0

    def let_time_pass(self, seconds: float) -> None:
        time.sleep(seconds)


def _scanner_sim():
    scope = _sim()
    return scope.scanner, _SimProbe(scope)


def _scanner_nidaq():
    fake = FakeNidaqmx()
    # The wire starts "dirty": whatever a previous program left on the outputs.
    fake.wire.hold("Dev1/ao2", 0.8)
    scanner = NidaqScanner(calibration=_sim().true_calibration, nidaqmx_module=fake, min_buffer=500)
    return scanner, _WireProbe(fake, "Dev1/ao2")


SCANNERS = {"sim": _scanner_sim, "nidaq-fake": _scanner_nidaq}


@pytest.fixture(params=sorted(SCANNERS))
def scanner_and_probe(request):
    scanner, probe = SCANNERS[request.param]()
    yield scanner, probe
    scanner.close()
    assert not probe.laser_on()


def _program(**kw) -> ScanProgram:
    args = {"centre": (2.0, -1.0), "angle": 0.4, "duration": 0.05}
    args.update(kw)
    return ScanProgram(**args)


def test_scanner_laser_blanked_after_construction(scanner_and_probe):
    scanner, probe = scanner_and_probe
    assert scanner.idle and not scanner.laser_on
    assert not probe.laser_on()


def test_scanner_apply_then_blank(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=5.0))
    assert not scanner.idle and probe.laser_on()
    assert scanner.program is not None
    scanner.blank()
    assert scanner.idle and not probe.laser_on()
    scanner.blank()  # idempotent
    assert scanner.idle


def test_scanner_program_ends_by_itself(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=0.05))
    assert scanner.wait(timeout=5.0)
    assert scanner.idle
    probe.let_time_pass(0.05)
    assert not probe.laser_on()


def test_scanner_laser_blanked_after_stop(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=5.0))
    scanner.stop()
    assert scanner.idle and not probe.laser_on()


def test_scanner_new_program_replaces_the_running_one(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=5.0))
    second = _program(centre=(-3.0, 2.0), duration=5.0)
    scanner.apply(second)
    assert scanner.program == second and probe.laser_on()
    scanner.blank()


@pytest.mark.parametrize(
    "bad",
    [None, "scan", (0.0, 0.0, 0.0), np.array([0.0, 0.0, 0.0])],
    ids=["none", "str", "tuple", "array"],
)
def test_scanner_refuses_non_programs_and_blanks(scanner_and_probe, bad):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=5.0))
    with pytest.raises(HardwareValueError, match="ScanProgram"):
        scanner.apply(bad)
    assert scanner.idle and not probe.laser_on()


def test_scanner_refuses_programs_leaving_the_safe_field_and_blanks(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=5.0))
    with pytest.raises(FieldError, match="safe field"):
        scanner.apply(_program(centre=(88.0, 0.0)))
    assert scanner.idle and not probe.laser_on()


def test_scanner_laser_blanked_after_a_driver_exception(scanner_and_probe, monkeypatch):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=5.0))
    original = scanner._do_apply

    def failing(program):
        original(program)  # the output is started, then the driver fails
        raise RuntimeError("driver exploded")

    monkeypatch.setattr(scanner, "_do_apply", failing)
    with pytest.raises(DriverError, match="driver exploded"):
        scanner.apply(_program(duration=5.0))
    assert scanner.idle and not probe.laser_on()


def test_scanner_laser_blanked_after_ctrl_c(scanner_and_probe, monkeypatch):
    scanner, probe = scanner_and_probe
    original = scanner._do_apply

    def interrupted(program):
        original(program)
        raise KeyboardInterrupt

    monkeypatch.setattr(scanner, "_do_apply", interrupted)
    with pytest.raises(KeyboardInterrupt):
        scanner.apply(_program(duration=5.0))
    assert scanner.idle and not probe.laser_on()


def test_scanner_park_for_calibration(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.park((1.0, -2.0), power=0.05)
    assert not scanner.idle and probe.laser_on()
    scanner.blank()
    assert scanner.idle and not probe.laser_on()
    with pytest.raises(HardwareValueError, match=r"drive\[0\]"):
        scanner.park((50.0, 0.0))
    assert scanner.idle and not probe.laser_on()


def test_scanner_close_is_final_and_blanked(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.apply(_program(duration=5.0))
    scanner.close()
    scanner.close()
    assert scanner.idle and not probe.laser_on()
    with pytest.raises(DeviceStateError, match="closed"):
        scanner.apply(_program())
    assert not probe.laser_on()


def test_scanner_without_calibration_refuses_to_scan(scanner_and_probe):
    scanner, probe = scanner_and_probe
    scanner.calibration = None
    with pytest.raises(DeviceStateError, match="calibration"):
        scanner.apply(_program())
    assert scanner.idle and not probe.laser_on()
