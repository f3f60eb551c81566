"""`Camera`: the interface every camera driver implements, and the `Frame` it returns."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from ._device import Device
from ._errors import DeviceStateError, HardwareValueError
from ._validate import count, finite, in_range, positive


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera image.

    Attributes:
        image: counts [ADU], uint16, shape (height, width); read-only.
        timestamp: when it was taken [s], on the camera's clock (the rig clock for sims).
        exposure: exposure time [s].
        index: frame number since the camera was constructed (0, 1, ...).
    """

    image: np.ndarray
    timestamp: float
    exposure: float
    index: int = 0

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint16 or img.ndim != 2:
            what = (
                f"dtype {img.dtype}, shape {img.shape}"
                if isinstance(img, np.ndarray)
                else type(img).__name__
            )
            raise HardwareValueError(f"Frame.image must be a 2-D uint16 array, got {what}")
        if img.flags.writeable:
            img = img.view()  # a read-only view; drivers hand over fresh arrays
            img.setflags(write=False)
            object.__setattr__(self, "image", img)
        object.__setattr__(self, "timestamp", finite(self.timestamp, "Frame.timestamp"))
        object.__setattr__(self, "exposure", positive(self.exposure, "Frame.exposure"))
        object.__setattr__(self, "index", count(self.index, "Frame.index"))

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) [px]."""
        return self.image.shape  # type: ignore[return-value]


class DriverTimebase:
    """A driver's own frame timestamps (pylon's tick counter, Micro-Manager's
    ``ElapsedTime-ms``) on the host's `time.monotonic()` clock.

    Anchored at the first frame (the host time it arrived), then following the driver's
    clock, so that frames keep their hardware spacing without the host's jitter; it
    re-anchors when the driver clock jumps back or strays more than `max_drift` seconds
    from the host's.
    """

    def __init__(self, *, max_drift: float = 0.5) -> None:
        self.max_drift = positive(max_drift, "max_drift")
        self._offset: float | None = None
        self._last = float("-inf")

    def to_monotonic(self, driver_s: float, host_s: float) -> float:
        """`driver_s` [s, the driver's epoch] as host monotonic time [s]; `host_s`: when
        the frame arrived (monotonic). A driver time that does not advance re-anchors."""
        t = None if self._offset is None else driver_s + self._offset
        stuck = driver_s <= self._last
        self._last = driver_s
        if t is None or stuck or t > host_s + 1e-3 or host_s - t > self.max_drift:
            self._offset = host_s - driver_s
            t = host_s
        return float(t)


class Camera(Device):
    """A camera. Public methods check state and input, then call the driver's `_do_*`.

    Life cycle: construct (stopped) → `start()` → `snap()`… → `stop()` → `close()`.
    Also a context manager: ``with cam:`` starts it and always stops and closes it.

    Drivers implement `_do_start`, `_do_stop`, `_do_snap` (returns the uint16 image and
    its timestamp [s]) and `_do_set_exposure`; optionally `_do_close`.
    """

    max_exposure: float = 10.0
    """Longest exposure the driver accepts [s]."""

    timestamp_clock: str = "monotonic"
    """What `Frame.timestamp` counts: "monotonic" (`time.monotonic()`, real drivers:
    hardware or driver timestamps mapped onto it by a `DriverTimebase`) or "rig" (the
    rig's own clock: simulated cameras)."""

    def __init__(self, *, exposure: float = 0.01) -> None:
        self._running = False
        self._frame_count = 0
        self._exposure = self._check_exposure(exposure)

    # -- public API ------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """True between `start()` and `stop()`."""
        return self._running

    @property
    def exposure(self) -> float:
        """Exposure time [s]."""
        return self._exposure

    @exposure.setter
    def exposure(self, seconds: float) -> None:
        self._check_open()
        value = self._check_exposure(seconds)
        self._call(self._do_set_exposure, value)
        self._exposure = value

    def start(self) -> None:
        """Start acquiring; idempotent."""
        self._check_open()
        if self._running:
            return
        self._call(self._do_start)
        self._running = True

    def stop(self) -> None:
        """Stop acquiring; idempotent, and allowed after `close()`."""
        if not self._running:
            return
        self._running = False
        self._call(self._do_stop)

    def snap(self) -> Frame:
        """Take one frame (the camera must be started)."""
        self._check_open()
        if not self._running:
            raise DeviceStateError(f"{type(self).__name__} is not started: call start() first")
        image, timestamp = self._call(self._do_snap)
        frame = Frame(
            image=image, timestamp=timestamp, exposure=self._exposure, index=self._frame_count
        )
        self._frame_count += 1
        return frame

    def __enter__(self) -> Camera:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- driver hooks ----------------------------------------------------------------
    @abc.abstractmethod
    def _do_start(self) -> None: ...

    @abc.abstractmethod
    def _do_stop(self) -> None: ...

    @abc.abstractmethod
    def _do_snap(self) -> tuple[np.ndarray, float]:
        """Return (image uint16 (H, W), timestamp [s])."""

    @abc.abstractmethod
    def _do_set_exposure(self, seconds: float) -> None: ...

    # -- helpers ---------------------------------------------------------------------
    def _check_exposure(self, seconds) -> float:
        return in_range(seconds, "exposure", 0.0, self.max_exposure, low_open=True, unit="s")
