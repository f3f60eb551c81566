"""Basler cameras through pypylon, and the pylon camera emulator fed with our frames.

`PylonCamera` snaps by software trigger: each `snap()` exposes a new frame after the call
(no stale frame from a free-running stream). `PylonEmulatorCamera` drives the pylon camera
emulator (``PYLON_CAMEMU``, shipped inside pypylon) from another camera, typically the
`SimCamera`: each rendered frame goes to an image file, the emulator is pointed at it, and
the frame comes back through the real pylon grab API.

pypylon is imported only when a camera is built.
"""

from __future__ import annotations

import os
import tempfile
import time
import warnings

import numpy as np

from ._camera import Camera, DriverTimebase, Frame
from ._errors import DriverError, HardwareGlitch


def import_pylon():
    """`pypylon.pylon`, or `DriverError` naming the extra to install."""
    try:
        # pypylon's SWIG modules warn while they initialise; under warnings-as-errors (our
        # pytest setting) that exception inside the C module init segfaults. Silence it.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "builtin type", DeprecationWarning)
            from pypylon import pylon
    except ImportError as exc:
        raise DriverError(
            f"the Basler camera needs 'pypylon': pip install 'tvflow[basler]': {exc}"
        ) from None
    return pylon


class PylonCamera(Camera):
    """A Basler camera (or the pylon emulator).

    Args:
        serial: the camera's serial number; None: the first camera found.
        pixel_format: "Mono16", "Mono12" or "Mono8" (returned as uint16 either way).
        roi: (width, height) [px], or None for the sensor's current size.
        exposure: [s].
        timeout: longest wait for a frame [s].
    """

    def __init__(
        self,
        *,
        serial: str | None = None,
        pixel_format: str = "Mono16",
        roi: tuple[int, int] | None = None,
        exposure: float = 0.01,
        timeout: float = 2.0,
    ) -> None:
        pylon = import_pylon()
        self._pylon = pylon
        self.timeout = float(timeout)
        try:
            factory = pylon.TlFactory.GetInstance()
            if serial is None:
                device = factory.CreateFirstDevice()
            else:
                info = pylon.DeviceInfo()
                info.SetSerialNumber(str(serial))
                device = factory.CreateDevice(info)
            self._cam = pylon.InstantCamera(device)
            self._cam.Open()
            self.device_class = self._cam.GetDeviceInfo().GetDeviceClass()
            self._configure(pixel_format, roi)
        except Exception as exc:
            raise DriverError(f"cannot open the pylon camera (serial {serial!r}): {exc}") from exc
        self._timebase = DriverTimebase()
        tick = getattr(self._cam, "GevTimestampTickFrequency", None)  # GigE; USB3 counts ns
        try:
            self._tick_hz = float(tick.Value) if tick is not None else 1e9
        except Exception:  # a node that is not readable on this model
            self._tick_hz = 1e9
        super().__init__(exposure=exposure)
        self._call(self._do_set_exposure, self.exposure)

    def _configure(self, pixel_format: str, roi) -> None:
        cam = self._cam
        cam.PixelFormat.Value = pixel_format
        if roi is not None:
            cam.Width.Value, cam.Height.Value = int(roi[0]), int(roi[1])
        cam.TriggerSelector.Value = "FrameStart"
        cam.TriggerMode.Value = "On"
        cam.TriggerSource.Value = "Software"

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) [px]."""
        return int(self._cam.Height.Value), int(self._cam.Width.Value)

    # -- driver hooks ----------------------------------------------------------------
    def _do_start(self) -> None:
        self._cam.StartGrabbing(self._pylon.GrabStrategy_OneByOne)

    def _do_stop(self) -> None:
        self._cam.StopGrabbing()

    def _do_set_exposure(self, seconds: float) -> None:
        node = "ExposureTime" if hasattr(self._cam, "ExposureTime") else "ExposureTimeAbs"
        getattr(self._cam, node).Value = seconds * 1e6  # µs

    def _do_snap(self) -> tuple[np.ndarray, float]:
        image, ticks = self._grab()
        t = time.monotonic()
        if ticks > 0:  # the camera's own timestamp (ticks of GevTimestampTickFrequency, or ns)
            t = self._timebase.to_monotonic(ticks / self._tick_hz, t)
        return image, t

    def _do_close(self) -> None:
        if self._cam.IsGrabbing():
            self._cam.StopGrabbing()
        self._cam.Close()

    def _grab(self) -> tuple[np.ndarray, int]:
        """(image, the grab result's camera timestamp in ticks; 0 where it has none)."""
        pylon = self._pylon
        ms = int(self.timeout * 1000)
        self._cam.WaitForFrameTriggerReady(ms, pylon.TimeoutHandling_ThrowException)
        self._cam.ExecuteSoftwareTrigger()
        result = self._cam.RetrieveResult(ms, pylon.TimeoutHandling_ThrowException)
        try:
            if not result.GrabSucceeded():
                raise HardwareGlitch(
                    f"pylon grab failed: {result.GetErrorCode()} {result.GetErrorDescription()}"
                )
            ticks = int(getattr(result, "TimeStamp", 0) or 0)
            return np.array(result.Array, dtype=np.uint16, copy=True), ticks
        finally:
            result.Release()


class PylonEmulatorCamera(PylonCamera):
    """The pylon camera emulator showing the frames of `source` (e.g. a `SimCamera`).

    Each snap takes a frame from `source`, writes it as a 16-bit PNG, points the
    emulator's ``ImageFilename`` at it and grabs it by software trigger. The returned
    image is what pylon delivered; timestamp and exposure are the source frame's.
    """

    def __init__(
        self, source: Camera, *, directory: str | None = None, timeout: float = 2.0
    ) -> None:
        os.environ.setdefault("PYLON_CAMEMU", "1")
        self.source = source
        self._dir = directory or tempfile.mkdtemp(prefix="tvflow-camemu-")
        self._feed = 0
        self.last_source_frame: Frame | None = None
        """The source frame behind the last snap."""
        self._source_time = 0.0
        probe = source.snap() if source.running else None
        self._shape = probe.shape if probe is not None else None
        super().__init__(pixel_format="Mono16", exposure=source.exposure, timeout=timeout)
        self.timestamp_clock = source.timestamp_clock  # frames keep the source's timestamps
        if "Emu" not in self.device_class:
            raise DriverError(f"the first pylon device is a {self.device_class}, not the emulator")

    def _configure(self, pixel_format: str, roi) -> None:
        cam = self._cam
        cam.TestImageSelector.Value = "Off"
        cam.ImageFileMode.Value = "On"
        super()._configure(pixel_format, roi)

    def _do_start(self) -> None:
        self.source.start()

    def _do_stop(self) -> None:
        if self._cam.IsGrabbing():
            self._cam.StopGrabbing()
        self.source.stop()

    def _do_set_exposure(self, seconds: float) -> None:
        super()._do_set_exposure(seconds)
        if getattr(self, "source", None) is not None:
            self.source.exposure = seconds

    def _do_snap(self) -> tuple[np.ndarray, float]:
        import cv2

        frame = self.source.snap()
        self.last_source_frame = frame
        h, w = frame.shape
        cam = self._cam
        if cam.IsGrabbing():
            cam.StopGrabbing()  # ImageFilename and the ROI are locked while grabbing
        if (int(cam.Height.Value), int(cam.Width.Value)) != (h, w):
            cam.Width.Value, cam.Height.Value = w, h
        # Alternate two names: the emulator reloads a file when its name changes.
        path = os.path.join(self._dir, f"feed{self._feed % 2}.png")
        self._feed += 1
        if not cv2.imwrite(path, frame.image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise DriverError(f"cannot write the emulator frame {path}")
        cam.ImageFilename.Value = path
        cam.StartGrabbing(self._pylon.GrabStrategy_OneByOne)
        return self._grab()[0], frame.timestamp

    def _do_close(self) -> None:
        super()._do_close()
        self.source.close()
