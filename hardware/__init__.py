"""Hardware: camera and scanner interfaces, drivers, the simulated microscope, detection,
calibration, the waveform compiler, the LabVIEW TCP bridge and `RigPlant`, the rig as a
closed-loop plant (the engine's `Runner` drives it; this package never imports the engine).

Vendor SDKs (nidaqmx, pypylon, pymmcore-plus) and OpenCV are imported only when used.
Test doubles (the wire-level NI-DAQmx fake, `FakeNidaqmx`) live in `tvflow.hardware.testing`,
outside these exports.
"""

from ._blink import BlinkSettings, blink_test
from ._bridge import BridgeServer
from ._bridge_access import check_host, check_token
from ._bridge_plant import BridgePlant
from ._calibrate import calibrate, calibrate_sim, grid
from ._calibration import Affine2D, Calibration, fit_affine
from ._camera import Camera, Frame
from ._clock import VirtualClock
from ._config import HardwareKind, hardware_config
from ._detect import Detection, DetectionSettings, Detector, Prefilter, detect
from ._errors import (
    DeviceStateError,
    DriverError,
    FieldError,
    HardwareError,
    HardwareGlitch,
    HardwareTimeout,
    HardwareValueError,
    ProtocolError,
    ScannerCalibrationError,
)
from ._mmcore import MicroManagerCamera
from ._nidaq import NidaqChannels, NidaqScanner
from ._program import ScanProgram
from ._pylon import PylonCamera, PylonEmulatorCamera
from ._redetect import DetectorKind, Redetection, redetect
from ._render import SimCameraSettings
from ._rig import RigPlant, RigSettings
from ._safe_field import SafeField
from ._scanner import Scanner
from ._setup import real_camera, rig_calibration
from ._sim import SimMicroscope
from ._tracking import Tracker
from ._waveform import compile_waveform

__all__ = [
    "Affine2D",
    "BlinkSettings",
    "BridgePlant",
    "BridgeServer",
    "Calibration",
    "Camera",
    "Detection",
    "DetectionSettings",
    "Detector",
    "DetectorKind",
    "DeviceStateError",
    "DriverError",
    "FieldError",
    "Frame",
    "HardwareError",
    "HardwareGlitch",
    "HardwareKind",
    "HardwareTimeout",
    "HardwareValueError",
    "MicroManagerCamera",
    "NidaqChannels",
    "NidaqScanner",
    "Prefilter",
    "ProtocolError",
    "PylonCamera",
    "PylonEmulatorCamera",
    "Redetection",
    "RigPlant",
    "RigSettings",
    "SafeField",
    "ScanProgram",
    "Scanner",
    "ScannerCalibrationError",
    "SimCameraSettings",
    "SimMicroscope",
    "Tracker",
    "VirtualClock",
    "blink_test",
    "calibrate",
    "calibrate_sim",
    "check_host",
    "check_token",
    "compile_waveform",
    "detect",
    "fit_affine",
    "grid",
    "hardware_config",
    "real_camera",
    "redetect",
    "rig_calibration",
]
