"""The NI-DAQmx scanner against the wire-level fake, and the fake against real nidaqmx."""

from __future__ import annotations

import inspect
import sys
import time

import numpy as np
import pytest
from tvflow.hardware import (
    Affine2D,
    Calibration,
    DriverError,
    NidaqChannels,
    NidaqScanner,
    ScanProgram,
    compile_waveform,
)
from tvflow.hardware import testing as fake_mod
from tvflow.hardware.testing import FakeNidaqmx

CAL = Calibration(
    Affine2D.similarity(0.162),
    Affine2D.similarity(0.1, 0.02, (0.05, -0.05)),
    (-8.0, -8.0),
    (8.0, 8.0),
)
AMP = "Dev1/ao2"


def _scanner(**kw):
    fake = FakeNidaqmx()
    kw.setdefault("calibration", CAL)
    return NidaqScanner(nidaqmx_module=fake, **kw), fake


def test_apply_regenerates_the_compiled_waveform_continuously():
    scanner, fake = _scanner(min_buffer=1000)
    prog = ScanProgram((3.0, -2.0), 1.1, duration=5.0, power=0.7)
    scanner.apply(prog)
    wf = compile_waveform(prog, CAL)
    periods = 4  # ceil(1000 / 250): whole periods only
    for row, ch in enumerate(["Dev1/ao0", "Dev1/ao1", AMP]):
        np.testing.assert_array_equal(fake.wire.regenerated(ch), wf.tiled(periods)[row])
        assert fake.wire.sample_rate(ch) == 500_000.0
    start = [e for e in fake.wire.log if e[0] == "start"][-1][1]
    assert start["mode"] == "CONTINUOUS" and start["regen"] == "ALLOW_REGENERATION"
    assert start["samples"] == periods * 250
    scanner.close()


def test_stop_leaves_the_output_held_so_blank_writes_zero():
    scanner, fake = _scanner()
    scanner.apply(ScanProgram((0.0, 0.0), 0.0, duration=5.0, amplitude="constant"))
    time.sleep(0.01)
    scanner.blank()
    events = [e for e in fake.wire.log if e[0] in ("stop", "static")]
    stop, static = events[-2], events[-1]
    assert stop[0] == "stop" and stop[1]["held"][AMP] != 0.0  # what DAQmx leaves behind
    assert static[0] == "static" and static[1][AMP] == 0.0  # what the driver then writes
    assert fake.wire.voltage(AMP) == 0.0 and fake.wire.running_task(AMP) is None
    assert (fake.wire.voltage("Dev1/ao0"), fake.wire.voltage("Dev1/ao1")) == (0.0, 0.0)


def test_program_blanks_itself_after_its_duration():
    scanner, fake = _scanner()
    scanner.apply(ScanProgram((0.0, 0.0), 0.0, duration=0.05))
    assert fake.wire.running_task(AMP) is not None
    deadline = time.monotonic() + 3.0
    while fake.wire.running_task(AMP) is not None and time.monotonic() < deadline:
        time.sleep(0.01)  # the driver's timer, not a poll of ours, ends it
    assert fake.wire.running_task(AMP) is None and fake.wire.voltage(AMP) == 0.0
    assert scanner.idle


def test_park_writes_static_drive_and_power():
    scanner, fake = _scanner(amplitude_full_scale=2.0)
    scanner.park((1.5, -2.5), power=0.1)
    assert fake.wire.voltage("Dev1/ao0") == 1.5 and fake.wire.voltage("Dev1/ao1") == -2.5
    assert fake.wire.voltage(AMP) == pytest.approx(0.2)
    scanner.blank()
    assert fake.wire.voltage(AMP) == 0.0


def test_a_rate_the_device_cannot_do_is_a_driver_error_and_blanks():
    scanner, fake = _scanner(sample_rate=2_000_000.0)  # 3 channels: 1.54 MS/s at most
    with pytest.raises(DriverError, match="exceeds the maximum") as info:
        scanner.apply(ScanProgram((0.0, 0.0), 0.0, duration=1.0))
    assert str(fake_mod.SAMP_RATE_TOO_HIGH) in str(info.value)
    assert scanner.idle and fake.wire.voltage(AMP) == 0.0 and fake.wire.running_task(AMP) is None


def test_a_missing_channel_fails_at_construction():
    with pytest.raises(DriverError, match="does not exist"):
        _scanner(channels=NidaqChannels(amplitude="Dev1/ao7"))


def test_amplitude_range_is_enforced_by_the_wire():
    fake = FakeNidaqmx()
    task = fake.Task("t")
    task.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=0.0, max_val=1.0)
    with pytest.raises(fake_mod.DaqError, match="outside"):
        task.write([1.5])
    task.close()
    with pytest.raises(fake_mod.DaqError, match="invalid"):
        task.write([0.5])


def test_two_started_tasks_cannot_share_a_channel():
    fake = FakeNidaqmx()
    a, b = fake.Task("a"), fake.Task("b")
    for t in (a, b):
        t.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        t.timing.cfg_samp_clk_timing(1000.0, sample_mode=fake_mod.AcquisitionType.CONTINUOUS)
        t.write(np.zeros((1, 10)), auto_start=False)
    a.start()
    with pytest.raises(fake_mod.DaqError, match="reserved"):
        b.start()
    a.close()
    b.start()
    b.close()


def test_missing_nidaqmx_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    with pytest.raises(DriverError, match=r"tvflow\[nidaq\]"):
        NidaqScanner(calibration=CAL)


def test_the_fake_matches_the_real_nidaqmx_api():
    nidaqmx = pytest.importorskip("nidaqmx", reason="nidaqmx not installed (tvflow[nidaq])")
    from nidaqmx import constants
    from nidaqmx.error_codes import DAQmxErrors
    from nidaqmx.task.collections import AOChannelCollection

    def params(fn):
        return [p for p in inspect.signature(fn).parameters if p != "self"]

    assert params(nidaqmx.Task.write) == params(fake_mod.Task.write)
    assert params(AOChannelCollection.add_ao_voltage_chan) == params(
        fake_mod.AOChannelCollection.add_ao_voltage_chan
    )
    from nidaqmx.task import Timing

    assert params(Timing.cfg_samp_clk_timing) == params(
        type(FakeNidaqmx().Task().timing).cfg_samp_clk_timing
    )
    for enum_name in ("AcquisitionType", "RegenerationMode", "VoltageUnits", "Edge"):
        real, fake = getattr(constants, enum_name), getattr(fake_mod, enum_name)
        for member in fake:
            assert real[member.name].value == member.value
    for code in (
        "PHYSICAL_CHAN_DOES_NOT_EXIST",
        "INVALID_TASK",
        "MIN_NOT_LESS_THAN_MAX",
        "AO_MIN_MAX_NOT_IN_DAC_RANGE",
        "WRITE_NUM_CHANS_MISMATCH",
        "SUPPLIED_VOLTAGE_DATA_OUTSIDE_SPECIFIED_RANGE",
        "SAMP_RATE_TOO_HIGH",
        "CANT_PRIME_WITH_EMPTY_BUFFER",
    ):
        assert DAQmxErrors[code].value == getattr(fake_mod, code)
    for name in (
        "start",
        "stop",
        "close",
        "is_task_done",
        "wait_until_done",
        "name",
        "out_stream",
        "timing",
        "ao_channels",
        "channel_names",
        "number_of_channels",
    ):
        assert hasattr(nidaqmx.Task, name) and hasattr(fake_mod.Task, name)
    assert (
        inspect.signature(nidaqmx.errors.DaqError.__init__).parameters.keys()
        == inspect.signature(fake_mod.DaqError.__init__).parameters.keys()
    )
