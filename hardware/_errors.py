"""The one root of every hardware error, and the few kinds a caller may want to tell apart."""

from __future__ import annotations


class HardwareError(Exception):
    """Root of every error raised by `tvflow.hardware`."""


class HardwareValueError(HardwareError, ValueError):
    """A bad argument: out of range, wrong shape, wrong type or not finite.

    Also a `ValueError`, so the command line reports it as a usage error.
    """


class DeviceStateError(HardwareError):
    """The device is in the wrong state for the call (closed, not started, busy)."""


class FieldError(HardwareValueError):
    """A scan program or drive point leaves the calibrated safe field."""


class CalibrationError(HardwareError):
    """A calibration could not be fitted, read or trusted."""


class DriverError(HardwareError):
    """A vendor SDK (NI-DAQmx, pylon, Micro-Manager) failed or is not installed."""


class HardwareTimeout(HardwareError, TimeoutError):
    """A device did not answer in time."""


class HardwareGlitch(HardwareError):
    """A recoverable glitch (a dropped frame, one failed detection): the loop may go on."""


class ProtocolError(HardwareValueError):
    """A TCP bridge message that breaks the protocol (framing, JSON, types, fields)."""
