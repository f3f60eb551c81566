"""The one root of every hardware error, and the few kinds a caller may want to tell apart.

`HardwareError` is a `tvflow.core.TvflowError`; the kinds that tvflow.core names for
every layer (a bad value, a calibration, a recoverable glitch) subclass those roots too.
"""

from __future__ import annotations

from tvflow.core import CalibrationError, PlantGlitch, TvflowError, TvflowValueError


class HardwareError(TvflowError):
    """Root of every error raised by `tvflow.hardware`."""


class HardwareValueError(HardwareError, TvflowValueError):
    """A bad argument: out of range, wrong shape, wrong type or not finite.

    Also a `ValueError`, so the command line reports it as a usage error.
    """


class DeviceStateError(HardwareError):
    """The device is in the wrong state for the call (closed, not started, busy)."""


class FieldError(HardwareValueError):
    """A scan program or drive point leaves the calibrated safe field."""


class ScannerCalibrationError(HardwareError, CalibrationError):
    """The scanner's calibration (pixel ↔ sample ↔ drive maps) could not be fitted, read or
    trusted; a `tvflow.core.CalibrationError`."""


class DriverError(HardwareError):
    """A vendor SDK (NI-DAQmx, pylon, Micro-Manager) failed or is not installed."""


class HardwareTimeout(HardwareError, TimeoutError):
    """A device did not answer in time."""


class HardwareGlitch(HardwareError, PlantGlitch):
    """A recoverable glitch (a dropped frame, one failed detection): the loop may go on."""


class ProtocolError(HardwareValueError):
    """A TCP bridge message that breaks the protocol (framing, JSON, types, fields)."""
