"""Micro-Manager cameras through pymmcore-plus (offline: the DemoCamera of mm-test-adapters).

pymmcore-plus is imported only when a camera is built.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from ._camera import Camera, DriverTimebase
from ._errors import DriverError


def import_pymmcore_plus():
    try:
        with warnings.catch_warnings():  # SWIG module init warnings (see _pylon.py)
            warnings.filterwarnings("ignore", "builtin type", DeprecationWarning)
            import pymmcore_plus
    except ImportError as exc:
        raise DriverError(
            "the Micro-Manager camera needs 'pymmcore-plus': "
            f"pip install 'tvflow[micromanager]': {exc}"
        ) from None
    return pymmcore_plus


class MicroManagerCamera(Camera):
    """The current camera of a Micro-Manager core.

    Args:
        core: a `pymmcore_plus.CMMCorePlus` with a camera loaded; None: a new core,
            loading `config` if given.
        config: a Micro-Manager system configuration file (.cfg).
        exposure: [s].
    """

    max_exposure = 10.0

    def __init__(self, *, core=None, config: str | None = None, exposure: float = 0.01) -> None:
        mm = import_pymmcore_plus()
        try:
            self._owns_core = core is None
            self.core = core if core is not None else mm.CMMCorePlus()
            if config is not None:
                self.core.loadSystemConfiguration(config)
            if not self.core.getCameraDevice():
                raise DriverError("the Micro-Manager core has no camera device")
        except DriverError:
            raise
        except Exception as exc:
            raise DriverError(f"cannot set up Micro-Manager (config {config!r}): {exc}") from exc
        self._timebase = DriverTimebase()
        super().__init__(exposure=exposure)
        self._call(self._do_set_exposure, self.exposure)

    @classmethod
    def demo(cls, *, exposure: float = 0.01, bit_depth: int = 16) -> MicroManagerCamera:
        """The DemoCamera ("DCam") from `mm-test-adapters`, nothing else loaded."""
        mm = import_pymmcore_plus()
        try:
            import mm_test_adapters
        except ImportError as exc:
            raise DriverError(
                "the demo camera needs 'mm-test-adapters': "
                f"pip install 'tvflow[micromanager]': {exc}"
            ) from None
        try:
            core = mm.CMMCorePlus()
            core.setDeviceAdapterSearchPaths([mm_test_adapters.device_adapter_path()])
            core.loadDevice("Camera", "DemoCamera", "DCam")
            core.initializeDevice("Camera")
            core.setCameraDevice("Camera")
            core.setProperty("Camera", "PixelType", f"{bit_depth}bit")
        except Exception as exc:
            raise DriverError(f"cannot load the Micro-Manager DemoCamera: {exc}") from exc
        cam = cls(core=core, exposure=exposure)
        cam._owns_core = True
        return cam

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.core.getImageHeight()), int(self.core.getImageWidth())

    def _do_start(self) -> None:
        pass  # snap mode: each snapImage exposes one frame

    def _do_stop(self) -> None:
        if self.core.isSequenceRunning():
            self.core.stopSequenceAcquisition()

    def _do_set_exposure(self, seconds: float) -> None:
        self.core.setExposure(seconds * 1e3)  # ms

    def _do_snap(self) -> tuple[np.ndarray, float]:
        self.core.snapImage()
        t = time.monotonic()
        tagged = self.core.getTaggedImage()
        # Micro-Manager's own time of the frame where the adapter gives it (sequence
        # acquisitions: "ElapsedTime-ms"); else the time the snap returned.
        elapsed = (getattr(tagged, "tags", None) or {}).get("ElapsedTime-ms")
        if elapsed not in (None, ""):
            t = self._timebase.to_monotonic(float(elapsed) / 1e3, t)
        return np.array(tagged.pix, dtype=np.uint16, copy=True), t

    def _do_close(self) -> None:
        self._do_stop()
        if self._owns_core:
            # Unload while we still can: two live cores holding the same adapter crash.
            self.core.unloadAllDevices()
