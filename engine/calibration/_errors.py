"""The error of velocity calibration (the rig's camera/drive calibration has its own,
`tvflow.hardware.CalibrationError`)."""

from __future__ import annotations


class VelocityCalibrationError(ValueError):
    """A recorded run holds nothing to fit the velocity factor v to (no scans, no
    measurable motion)."""
