"""Hardware: camera and scanner interfaces, drivers, the simulated microscope, detection,
calibration, the waveform compiler, the LabVIEW TCP bridge and `RigPlant`, the rig as a
closed-loop plant (the engine's `Runner` drives it; this package never imports the engine).

Vendor SDKs (nidaqmx, pypylon, pymmcore-plus) and OpenCV are imported only when used.
Test doubles (the wire-level NI-DAQmx fake, `FakeNidaqmx`) live in `tvflow.hardware.testing`,
outside these exports.
"""

from ._bridge import BridgeServer
from ._bridge_plant import BridgePlant
from ._calibrate import calibrate, calibrate_camera, calibrate_drive, calibrate_sim, grid
from ._calibration import Affine2D, AffineFit, Calibration, fit_affine
from ._camera import Camera, Frame
from ._clock import ClockMode, RealClock, VirtualClock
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
from ._protocol import (
    MAX_ERROR_BYTES,
    MAX_MESSAGE_BYTES,
    MAX_POINT_COUNT,
    ClientMessageType,
    ServerMessageType,
    encode,
    read_message,
    send_message,
)
from ._pylon import PylonCamera, PylonEmulatorCamera
from ._redetect import DetectorKind, Redetection, redetect
from ._render import SimCameraSettings
from ._rig import RigPlant, RigSettings
from ._safe_field import SafeField
from ._scanner import Scanner
from ._sim import SimCamera, SimMicroscope, SimSample, SimScanner
from ._tracking import Tracker
from ._waveform import DEFAULT_FLYBACK_SAMPLES, DEFAULT_SAMPLE_RATE, Waveform, compile_waveform

__all__ = [
    "DEFAULT_FLYBACK_SAMPLES",
    "DEFAULT_SAMPLE_RATE",
    "MAX_ERROR_BYTES",
    "MAX_MESSAGE_BYTES",
    "MAX_POINT_COUNT",
    "Affine2D",
    "AffineFit",
    "BridgePlant",
    "BridgeServer",
    "Calibration",
    "Camera",
    "ClientMessageType",
    "ClockMode",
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
    "HardwareTimeout",
    "HardwareValueError",
    "MicroManagerCamera",
    "NidaqChannels",
    "NidaqScanner",
    "Prefilter",
    "ProtocolError",
    "PylonCamera",
    "PylonEmulatorCamera",
    "RealClock",
    "Redetection",
    "RigPlant",
    "RigSettings",
    "SafeField",
    "ScanProgram",
    "Scanner",
    "ScannerCalibrationError",
    "ServerMessageType",
    "SimCamera",
    "SimCameraSettings",
    "SimMicroscope",
    "SimSample",
    "SimScanner",
    "Tracker",
    "VirtualClock",
    "Waveform",
    "calibrate",
    "calibrate_camera",
    "calibrate_drive",
    "calibrate_sim",
    "compile_waveform",
    "detect",
    "encode",
    "fit_affine",
    "grid",
    "read_message",
    "redetect",
    "send_message",
]
