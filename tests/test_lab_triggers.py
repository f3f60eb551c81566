"""Hardware-timed scanning: the AO task armed on a start trigger (the nidaqmx wire fake
records it), a DAQ counter triggering the camera, the simulated microscope honouring the
trigger, and driver timestamps on the host clock."""

from __future__ import annotations

import pytest
from hardware_fakes import FakeController
from tvflow.engine import MemorySink, Runner, RunParams
from tvflow.hardware import (
    Affine2D,
    Calibration,
    Detector,
    DriverError,
    HardwareValueError,
    NidaqScanner,
    RigPlant,
    RigSettings,
    ScanProgram,
    SimCameraSettings,
    SimMicroscope,
)
from tvflow.hardware._camera import DriverTimebase
from tvflow.hardware.testing import DaqError, FakeNidaqmx
from tvflow.kernels import FlowParams

CAL = Calibration(
    Affine2D.similarity(0.162),
    Affine2D.similarity(0.1, 0.02, (0.05, -0.05)),
    (-8.0, -8.0),
    (8.0, 8.0),
)
PROGRAM = ScanProgram((3.0, -2.0), 1.1, duration=5.0, power=0.7)


def _starts(fake) -> list[dict]:
    return [e[1] for e in fake.wire.log if e[0] == "start"]


def test_the_ao_task_is_armed_on_the_start_trigger():
    fake = FakeNidaqmx()
    scanner = NidaqScanner(nidaqmx_module=fake, calibration=CAL, start_trigger="/Dev1/PFI0")
    scanner.apply(PROGRAM)
    armed = [e[1] for e in fake.wire.log if e[0] == "start_trigger"]
    assert armed == [{"task": "tvflow-scan", "source": "/Dev1/PFI0"}]
    scan = [s for s in _starts(fake) if s["task"] == "tvflow-scan"]
    assert [s["trigger"] for s in scan] == ["/Dev1/PFI0"]
    scanner.close()


def test_without_a_trigger_the_task_starts_in_software():
    fake = FakeNidaqmx()
    scanner = NidaqScanner(nidaqmx_module=fake, calibration=CAL)
    scanner.apply(PROGRAM)
    assert not [e for e in fake.wire.log if e[0] == "start_trigger"]
    assert [s["trigger"] for s in _starts(fake) if s["task"] == "tvflow-scan"] == [None]
    scanner.close()


def test_a_counter_triggers_the_camera_and_the_scan_starts_on_its_output():
    fake = FakeNidaqmx()
    scanner = NidaqScanner(
        nidaqmx_module=fake, calibration=CAL, camera_trigger="ctr0", camera_rate=5.0
    )
    scanner.start_camera_trigger()
    counter = [e[1] for e in fake.wire.log if e[0] == "counter"]
    assert counter == [
        {
            "task": "tvflow-camera-trigger",
            "channels": [{"counter": "Dev1/ctr0", "freq": 5.0, "duty_cycle": 0.5}],
        }
    ]
    scanner.apply(PROGRAM)
    scan = [s for s in _starts(fake) if s["task"] == "tvflow-scan"]
    assert [s["trigger"] for s in scan] == ["/Dev1/Ctr0InternalOutput"]
    scanner.close()
    assert ("close", {"task": "tvflow-camera-trigger"}) in fake.wire.log


def test_a_terminal_the_device_lacks_is_refused():
    fake = FakeNidaqmx()
    scanner = NidaqScanner(nidaqmx_module=fake, calibration=CAL, start_trigger="/Dev1/PFI99")
    with pytest.raises(DriverError, match="PFI99") as info:
        scanner.apply(PROGRAM)
    assert isinstance(info.value.__cause__, DaqError)
    assert fake.wire.running_task("Dev1/ao0") is None  # nothing was left running
    with pytest.raises(HardwareValueError, match="start_trigger"):
        NidaqScanner(nidaqmx_module=FakeNidaqmx(), calibration=CAL, start_trigger=" ")


def test_the_sim_rig_starts_every_program_on_an_exposure_edge_after_its_frame():
    scope = SimMicroscope(
        [[-6.0, 4.0], [15.0, -5.0]],
        params=FlowParams(velocity_factor=3.0),
        seed=2,
        camera=SimCameraSettings(shape=(320, 320)),
        exposure=0.01,
    )
    scope.scanner.start_trigger = "/Dev1/PFI0"
    plant = RigPlant(
        scope.camera,
        scope.scanner,
        bead_count=2,
        settings=RigSettings(period=0.5),
        detector=Detector(scope.true_calibration),
    )
    sink = MemorySink()
    params = RunParams(max_steps=5, decision_time=0.0123, stop_rms=0.0, max_stalled_steps=0)
    Runner(
        plant, FakeController(duration=0.3), [[0.0, 0.0], [12.0, 0.0]], params=params, sinks=[sink]
    ).run()
    log = scope.scanner.trigger_log
    assert len(log) == len(scope.scanner.applied) == 5
    for record, (armed, started) in zip(sink.records, log, strict=True):
        assert record.frame_time is not None
        assert record.frame_time <= armed <= started < armed + 0.01 + 1e-9
        edges = started / 0.01
        assert abs(edges - round(edges)) < 1e-6  # on the camera's exposure edge
        assert started > record.frame_time  # after the frame it was decided on


def test_driver_timestamps_keep_their_spacing_on_the_host_clock():
    tb = DriverTimebase(max_drift=0.5)
    assert tb.to_monotonic(1000.0, host_s=50.0) == 50.0  # anchored at the first frame
    # the host saw the next frames late (jitter): the driver's 0.2 s spacing is kept
    assert tb.to_monotonic(1000.2, host_s=50.23) == pytest.approx(50.2)
    assert tb.to_monotonic(1000.4, host_s=50.41) == pytest.approx(50.4)
    # a driver clock that stops or jumps back re-anchors on the host
    assert tb.to_monotonic(1000.4, host_s=50.6) == 50.6
    assert tb.to_monotonic(3.0, host_s=50.8) == 50.8
    assert tb.to_monotonic(3.2, host_s=51.01) == pytest.approx(51.0)
    assert tb.to_monotonic(3.4, host_s=51.25) == pytest.approx(51.2)
