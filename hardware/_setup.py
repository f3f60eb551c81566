"""A rig from a `[hardware]` config: its calibration and its camera.

(Reading the config file and building the controller is the command line's job,
`tvflow._rig_setup`: the hardware package never imports the engine.)
"""

from __future__ import annotations

from ._config import CameraKind, HardwareConfig, HardwareKind
from ._errors import HardwareValueError


def rig_calibration(hw: HardwareConfig, *, sim=None):
    """The calibration `hw.calibration` names: a file, or for a sim "auto" / "true"."""
    from ._calibrate import calibrate_sim
    from ._calibration import Calibration

    if hw.calibration == "auto":
        if sim is None:
            raise HardwareValueError(
                "hardware.calibration = 'auto' works only with --hardware sim; "
                "give a calibration file"
            )
        return calibrate_sim(sim)
    if hw.calibration == "true":
        if sim is None:
            raise HardwareValueError("hardware.calibration = 'true' works only with --hardware sim")
        return sim.true_calibration
    return Calibration.load(hw.calibration)


def real_camera(hw: HardwareConfig):
    """The camera `hw.camera` names, for a real rig."""
    kind = CameraKind(hw.camera or CameraKind.PYLON.value)
    if kind is CameraKind.PYLON:
        from ._pylon import PylonCamera

        return PylonCamera(serial=hw.pylon.serial, exposure=hw.exposure)
    if kind is CameraKind.MICROMANAGER:
        from ._mmcore import MicroManagerCamera

        return MicroManagerCamera(config=hw.micromanager.config, exposure=hw.exposure)
    if kind is CameraKind.MICROMANAGER_DEMO:
        from ._mmcore import MicroManagerCamera

        return MicroManagerCamera.demo(exposure=hw.exposure)
    raise HardwareValueError(f"hardware.camera = {kind.value!r} is not a camera of a real rig")


__all__ = ["HardwareKind", "real_camera", "rig_calibration"]
