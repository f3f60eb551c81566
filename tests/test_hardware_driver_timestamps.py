"""Driver timestamps reach `Frame.timestamp` (issue 21, item 3): pylon's chunk timestamp
(ticks of the camera's clock) and Micro-Manager's ``ElapsedTime-ms`` tag. Tested offline
against stand-ins for `pypylon.pylon` and a Micro-Manager core (no SDK or camera needed):
frames keep the driver's own spacing, on the host's monotonic clock; a frame that carries
no timestamp gets the host's arrival time."""

from __future__ import annotations

import sys
from types import ModuleType, SimpleNamespace

import numpy as np
import pytest
from tvflow.hardware import MicroManagerCamera, PylonCamera, _mmcore, _pylon

TICK_HZ = 125e6
"""A GigE camera's GevTimestampTickFrequency [Hz] (8 ns ticks)."""


class _Result:
    def __init__(self, ticks: int, shape=(4, 6)):
        self.TimeStamp = ticks
        self.Array = np.arange(np.prod(shape), dtype=np.uint16).reshape(shape)

    def GrabSucceeded(self):
        return True

    def Release(self):
        pass


class _Device:
    """The `InstantCamera` nodes and calls `PylonCamera` uses."""

    def __init__(self, ticks: list[int], *, gige: bool = True):
        self.ticks = list(ticks)
        for node in ("PixelFormat", "TriggerSelector", "TriggerMode", "TriggerSource"):
            setattr(self, node, SimpleNamespace(Value=None))
        self.Width, self.Height = SimpleNamespace(Value=6), SimpleNamespace(Value=4)
        self.ExposureTime = SimpleNamespace(Value=0.0)
        if gige:
            self.GevTimestampTickFrequency = SimpleNamespace(Value=TICK_HZ)
        self.grabbing = False

    def Open(self):
        pass

    def Close(self):
        pass

    def GetDeviceInfo(self):
        return SimpleNamespace(GetDeviceClass=lambda: "BaslerGigE")

    def StartGrabbing(self, strategy):
        self.grabbing = True

    def StopGrabbing(self):
        self.grabbing = False

    def IsGrabbing(self):
        return self.grabbing

    def WaitForFrameTriggerReady(self, ms, handling):
        return True

    def ExecuteSoftwareTrigger(self):
        pass

    def RetrieveResult(self, ms, handling):
        return _Result(self.ticks.pop(0))


def _fake_pylon(monkeypatch, device: _Device) -> None:
    pylon = ModuleType("pypylon.pylon")
    factory = SimpleNamespace(CreateFirstDevice=lambda: "dev")
    names = {
        "TlFactory": SimpleNamespace(GetInstance=lambda: factory),
        "InstantCamera": lambda dev: device,
        "GrabStrategy_OneByOne": 1,
        "TimeoutHandling_ThrowException": 1,
    }
    for name, value in names.items():
        setattr(pylon, name, value)
    package = ModuleType("pypylon")
    setattr(package, "pylon", pylon)  # noqa: B010 - a module's attribute, for mypy
    monkeypatch.setitem(sys.modules, "pypylon", package)
    monkeypatch.setitem(sys.modules, "pypylon.pylon", pylon)


def _host_clock(monkeypatch, times: list[float], module=_pylon) -> None:
    """The host's monotonic clock as a driver module reads it: `times`, one per frame."""
    clock = iter(times)
    monkeypatch.setattr(module, "time", SimpleNamespace(monotonic=lambda: next(clock)))


def test_frames_keep_the_cameras_tick_spacing_on_the_host_clock(monkeypatch):
    # exposures 30 ms apart by the camera's clock; they reach the host 50 and 45 ms apart
    start = 10**9  # ticks since the camera's epoch
    ticks = [start, start + round(0.030 * TICK_HZ), start + round(0.061 * TICK_HZ)]
    _fake_pylon(monkeypatch, _Device(ticks))
    _host_clock(monkeypatch, [500.0, 500.050, 500.095])
    cam = PylonCamera(exposure=0.002)
    cam.start()
    stamps = [cam.snap().timestamp for _ in ticks]
    cam.close()
    assert stamps[0] == pytest.approx(500.0)  # anchored at the first frame's arrival
    assert np.diff(stamps) == pytest.approx([0.030, 0.031], abs=1e-9)  # the camera's spacing


def test_a_camera_without_timestamps_gets_the_arrival_time(monkeypatch):
    _fake_pylon(monkeypatch, _Device([0, 0], gige=False))
    _host_clock(monkeypatch, [7.0, 7.25])
    cam = PylonCamera()
    cam.start()
    assert [cam.snap().timestamp for _ in range(2)] == [7.0, 7.25]
    cam.close()


class _Core:
    """The `CMMCorePlus` calls `MicroManagerCamera` uses; frames tagged `elapsed_ms`."""

    def __init__(self, elapsed_ms: list):
        self.elapsed = list(elapsed_ms)

    def getCameraDevice(self):
        return "Camera"

    def setExposure(self, ms):
        self.exposure_ms = ms

    def isSequenceRunning(self):
        return False

    def snapImage(self):
        pass

    def getTaggedImage(self):
        ms = self.elapsed.pop(0)
        tags = {} if ms is None else {"ElapsedTime-ms": ms}
        return SimpleNamespace(tags=tags, pix=np.zeros((4, 6), dtype=np.uint16))

    def getImageHeight(self):
        return 4

    def getImageWidth(self):
        return 6


def test_micromanager_frames_keep_their_elapsed_time_spacing(monkeypatch):
    _host_clock(monkeypatch, [80.0, 80.2, 80.31], module=_mmcore)
    cam = MicroManagerCamera(core=_Core(["1000.0", "1150.0", "1250.5"]))
    cam.start()
    stamps = [cam.snap().timestamp for _ in range(3)]
    cam.close()
    assert stamps[0] == pytest.approx(80.0)
    assert np.diff(stamps) == pytest.approx([0.150, 0.1005], abs=1e-9)


def test_a_micromanager_frame_without_the_tag_gets_the_arrival_time(monkeypatch):
    _host_clock(monkeypatch, [3.0, 3.5], module=_mmcore)
    cam = MicroManagerCamera(core=_Core([None, None]))
    cam.start()
    assert [cam.snap().timestamp for _ in range(2)] == [3.0, 3.5]
    cam.close()
