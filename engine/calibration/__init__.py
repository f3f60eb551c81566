"""Velocity calibration: the model's velocity factor v follows the sample.

- estimator: `VelocityEstimator`, a Kalman filter on v from observed displacements;
- predictor: `ScanPredictor`, one path's scan-by-scan prediction at any v with ∂/∂v;
- online: `OnlineCalibration` (v̂ after every step of a run, handed to the controller; a
  `Runner` hook, for every plant, `tvflow serve`'s LabVIEW client included);
- offline: `fit_velocity_factor` / `fit_recording`, v fitted to a recorded run
  (`tvflow replay --calibrate`).

Typical use::

    from tvflow.engine.calibration import fit_recording
    from tvflow.engine import RecordedRun

    fit = fit_recording(RecordedRun.read("run.jsonl"))
    fit.velocity_factor, fit.sd
"""

from ._errors import VelocityCalibrationError
from ._estimator import EstimatorUpdate, VelocityEstimator
from ._offline import (
    CalibrationStep,
    VelocityFit,
    fit_recording,
    fit_velocity_factor,
    steps_from_recording,
    steps_from_records,
)
from ._online import CalibrateMode, CalibrationParams, OnlineCalibration, StepResiduals
from ._predictor import ScanPredictor, model_with_velocity_factor, scan_program

__all__ = [
    "CalibrateMode",
    "CalibrationParams",
    "CalibrationStep",
    "EstimatorUpdate",
    "OnlineCalibration",
    "ScanPredictor",
    "StepResiduals",
    "VelocityCalibrationError",
    "VelocityEstimator",
    "VelocityFit",
    "fit_recording",
    "fit_velocity_factor",
    "model_with_velocity_factor",
    "scan_program",
    "steps_from_recording",
    "steps_from_records",
]
