"""Hardware: camera and scanner interfaces, drivers, the simulated microscope, detection,
calibration, the waveform compiler, the LabVIEW TCP bridge and the closed-loop runner.

Vendor SDKs (nidaqmx, pypylon, pymmcore-plus) and OpenCV are imported only when used.
Test doubles (the wire-level NI-DAQmx fake, `FakeNidaqmx`) live in `tvflow.hardware.testing`,
outside these exports.
"""

from ._bridge import BridgeServer, DecisionService, Proposer
from ._calibrate import calibrate, calibrate_camera, calibrate_drive, calibrate_sim, grid
from ._calibration import Affine2D, AffineFit, Calibration, fit_affine
from ._camera import Camera, Frame
from ._clock import ClockMode, RealClock, VirtualClock
from ._detect import Detection, DetectionSettings, Detector, detect
from ._errors import (
    CalibrationError,
    DeviceStateError,
    DriverError,
    FieldError,
    HardwareError,
    HardwareGlitch,
    HardwareTimeout,
    HardwareValueError,
    ProtocolError,
)
from ._mmcore import MicroManagerCamera
from ._nidaq import NidaqChannels, NidaqScanner
from ._program import ScanProgram
from ._protocol import (
    MAX_MESSAGE_BYTES,
    ClientMessageType,
    ServerMessageType,
    encode,
    read_message,
    send_message,
)
from ._pylon import PylonCamera, PylonEmulatorCamera
from ._render import SimCameraSettings
from ._runner import CycleRecord, JsonlSink, MemorySink, Runner, RunnerSettings, RunSummary, Sink
from ._scanner import Scanner
from ._sim import SimCamera, SimMicroscope, SimSample, SimScanner
from ._tracking import Tracker
from ._waveform import DEFAULT_FLYBACK_SAMPLES, DEFAULT_SAMPLE_RATE, Waveform, compile_waveform

__all__ = [
    "DEFAULT_FLYBACK_SAMPLES",
    "DEFAULT_SAMPLE_RATE",
    "MAX_MESSAGE_BYTES",
    "Affine2D",
    "AffineFit",
    "BridgeServer",
    "Calibration",
    "CalibrationError",
    "Camera",
    "ClientMessageType",
    "ClockMode",
    "CycleRecord",
    "DecisionService",
    "Detection",
    "DetectionSettings",
    "Detector",
    "DeviceStateError",
    "DriverError",
    "FieldError",
    "Frame",
    "HardwareError",
    "HardwareGlitch",
    "HardwareTimeout",
    "HardwareValueError",
    "JsonlSink",
    "MemorySink",
    "MicroManagerCamera",
    "NidaqChannels",
    "NidaqScanner",
    "Proposer",
    "ProtocolError",
    "PylonCamera",
    "PylonEmulatorCamera",
    "RealClock",
    "RunSummary",
    "Runner",
    "RunnerSettings",
    "ScanProgram",
    "Scanner",
    "ServerMessageType",
    "SimCamera",
    "SimCameraSettings",
    "SimMicroscope",
    "SimSample",
    "SimScanner",
    "Sink",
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
    "send_message",
]
