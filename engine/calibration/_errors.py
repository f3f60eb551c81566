"""The error of velocity calibration (the rig's camera/drive calibration has its own,
`tvflow.hardware.ScannerCalibrationError`; both are a `tvflow.core.CalibrationError`)."""

from __future__ import annotations

from tvflow.core import CalibrationError


class VelocityCalibrationError(CalibrationError, ValueError):
    """A recorded run holds nothing to fit the velocity factor v to (no scans, no
    measurable motion)."""
