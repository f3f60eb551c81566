"""The `[hardware]` table of a `tvflow run` config (the rest of the file is a scenario).

```toml
[hardware]
period = 1.67              # s; default: [step] duration
max_steps = 300            # default: [run] max_steps
stop_rms = 0.0             # µm, 0 = never; default: [run] stop_rms
timeout = 3600.0           # s of wall time, optional
power = 1.0                # laser power fraction
exposure = 0.01            # s
camera = "sim"             # sim | pylon | pylon-emulator | micromanager | micromanager-demo
calibration = "auto"       # a calibration JSON file; for sim also "auto" or "true"
save_calibration = "cal.json"   # optional: where to write the calibration used
record = "run.jsonl"       # optional: one JSON line per cycle
clock = "virtual"          # sim: "virtual" (as fast as possible) or "real"
decision_latency = "measured"   # virtual clock: seconds charged per decision, or "measured"
safe_field = [-80.0, -80.0, 80.0, 80.0]   # µm, sample frame: no scan path leaves it;
                           # default: the calibration's field (run), ±5 mm (serve)
min_fresh_fraction = 0.8   # scan only when at least this fraction of beads was detected
                           # in the current frame; otherwise the step stalls, laser blanked

[hardware.sim]             # the simulated microscope
seed = 0                   # default: the scenario's
diffusion = 0.01           # µm²/s; default: [run] diffusion
shape = [1024, 1024]       # px
pixel_size = 0.162         # µm
substep = 0.05             # s
frame_delay_s = 0.0        # s: frames reach the host this long after their exposure
                           # (an injected latency; `tvflow bench latency --blink`)

[hardware.sim.faults]      # fault injection, each a probability per step in [0, 1]
camera_error_rate = 0.0    # snap() raises a glitch (a dropped frame)
blank_frame_rate = 0.0     # the frame comes back blank (no beads visible)
lost_bead_rate = 0.0       # each bead is missing from the frame
scanner_error_rate = 0.0   # apply() raises a glitch (the laser stays blanked)
seed = 0                   # the faults' own random stream
slow_writer_s = 0.0        # s added to every frame write (--frames): a slow disk

[hardware.nidaq]
x = "Dev1/ao0"
y = "Dev1/ao1"
amplitude = "Dev1/ao2"
sample_rate = 500000.0
amplitude_full_scale = 1.0
start_trigger = "/Dev1/PFI0"   # optional: arm each scan on this edge (the camera's
                           # exposure output); the simulated microscope honours it too
camera_trigger = "ctr0"    # optional: a DAQ counter pulses at 1/period to trigger the camera

[hardware.labview]
host = "127.0.0.1"         # loopback; any other host needs a token. "" is refused
port = 5005
token = "..."              # shared secret, required for a non-loopback host
token_file = "token.txt"   # or read it from a file (first line)
max_connections = 8        # concurrent clients
decision_budget = 5.0      # s: a decision that takes longer answers `error`
max_particles = 100        # most positions / targets per message

[hardware.pylon]
serial = "12345678"

[hardware.micromanager]
config = "MMConfig.cfg"
```
Unknown keys are errors naming the key.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields

from tvflow.core import count, did_you_mean, finite_real, member, plain

from ._clock import ClockMode
from ._errors import HardwareValueError
from ._faults import SimFaults


class HardwareKind(str, enum.Enum):
    """What `tvflow run --hardware` drives."""

    SIM = "sim"
    """The simulated microscope (`SimMicroscope`): camera, AOD and sample in software."""
    LABVIEW = "labview"
    """The lab's LabVIEW program keeps camera and AOD; tvflow serves decisions over TCP."""
    NIDAQ = "nidaq"
    """tvflow drives the AOD through NI-DAQmx and reads a Basler or Micro-Manager camera."""


class CameraKind(str, enum.Enum):
    """Which camera `[hardware] camera` names."""

    SIM = "sim"
    """The simulated microscope's camera."""
    PYLON = "pylon"
    """A Basler camera through pypylon (`tvflow[basler]`)."""
    PYLON_EMULATOR = "pylon-emulator"
    """pypylon's camera emulator, fed the simulated microscope's frames."""
    MICROMANAGER = "micromanager"
    """A camera through Micro-Manager (pymmcore-plus, `[hardware.micromanager] config`)."""
    MICROMANAGER_DEMO = "micromanager-demo"
    """Micro-Manager's DemoCamera (no hardware)."""


@dataclass(frozen=True)
class SimConfig:
    seed: int | None = None
    diffusion: float | None = None
    shape: tuple[int, int] = (1024, 1024)
    pixel_size: float = 0.162
    substep: float = 0.05
    frame_delay_s: float = 0.0
    faults: SimFaults = field(default_factory=SimFaults)


@dataclass(frozen=True)
class NidaqConfig:
    x: str = "Dev1/ao0"
    y: str = "Dev1/ao1"
    amplitude: str = "Dev1/ao2"
    sample_rate: float = 500_000.0
    amplitude_full_scale: float = 1.0
    start_trigger: str | None = None  # e.g. "/Dev1/PFI0": the AO task starts on its edge
    camera_trigger: str | None = None  # e.g. "ctr0": a DAQ counter triggers the camera


@dataclass(frozen=True)
class LabviewConfig:
    host: str = "127.0.0.1"
    port: int = 5005
    token: str | None = None
    token_file: str | None = None
    max_connections: int = 8
    decision_budget: float | None = None  # None: the bridge's default
    max_particles: int = 100


@dataclass(frozen=True)
class PylonConfig:
    serial: str | None = None


@dataclass(frozen=True)
class MicromanagerConfig:
    config: str | None = None


@dataclass(frozen=True)
class HardwareConfig:
    period: float | None = None
    max_steps: int | None = None
    stop_rms: float | None = None
    timeout: float | None = None
    power: float = 1.0
    exposure: float = 0.01
    camera: str | None = None
    calibration: str = "auto"
    save_calibration: str | None = None
    record: str | None = None
    clock: str = "virtual"
    decision_latency: float | None = None  # None: 'measured' (or the scenario's)
    safe_field: tuple[float, float, float, float] | None = None  # µm; None: calibration's
    min_fresh_fraction: float = 0.8
    sim: SimConfig = field(default_factory=SimConfig)
    nidaq: NidaqConfig = field(default_factory=NidaqConfig)
    labview: LabviewConfig = field(default_factory=LabviewConfig)
    pylon: PylonConfig = field(default_factory=PylonConfig)
    micromanager: MicromanagerConfig = field(default_factory=MicromanagerConfig)


_NESTED = {
    "faults": SimFaults,
    "sim": SimConfig,
    "nidaq": NidaqConfig,
    "labview": LabviewConfig,
    "pylon": PylonConfig,
    "micromanager": MicromanagerConfig,
}
# key -> (lo, hi, lo_open, unit): every number is finite and in its range
_NUMBERS: dict[str, tuple[float, float, bool, str]] = {
    "period": (0.0, math.inf, True, "s"),
    "timeout": (0.0, math.inf, True, "s"),
    "power": (0.0, 1.0, False, ""),
    "exposure": (0.0, math.inf, True, "s"),
    "stop_rms": (0.0, math.inf, False, "µm"),
    "diffusion": (0.0, math.inf, False, "µm²/s"),
    "pixel_size": (0.0, math.inf, True, "µm"),
    "substep": (0.0, math.inf, True, "s"),
    "sample_rate": (0.0, math.inf, True, "Hz"),
    "amplitude_full_scale": (0.0, math.inf, True, "V"),
    "decision_budget": (0.0, math.inf, True, "s"),
    "min_fresh_fraction": (0.0, 1.0, False, ""),
    "camera_error_rate": (0.0, 1.0, False, ""),
    "blank_frame_rate": (0.0, 1.0, False, ""),
    "lost_bead_rate": (0.0, 1.0, False, ""),
    "scanner_error_rate": (0.0, 1.0, False, ""),
    "slow_writer_s": (0.0, math.inf, False, "s"),
    "frame_delay_s": (0.0, math.inf, False, "s"),
}
# key -> (lo, hi)
_INTS: dict[str, tuple[int, int | None]] = {
    "max_steps": (1, None),
    "seed": (0, None),
    "port": (0, 65535),
    "max_connections": (1, None),
    "max_particles": (1, 10_000),
}
_STRINGS = {
    "camera",
    "calibration",
    "save_calibration",
    "record",
    "clock",
    "x",
    "y",
    "amplitude",
    "host",
    "serial",
    "config",
    "token",
    "token_file",
    "start_trigger",
    "camera_trigger",
}


def _value(where: str, key: str, value):
    name = f"{where}.{key}"
    if key in _NUMBERS:
        lo, hi, lo_open, unit = _NUMBERS[key]
        return finite_real(
            name, value, lo=lo, hi=hi, lo_open=lo_open, unit=unit, error=HardwareValueError
        )
    if key in _INTS:
        lo_i, hi_i = _INTS[key]
        return count(name, value, lo=lo_i, hi=hi_i, error=HardwareValueError)
    if key == "safe_field":
        from ._safe_field import SafeField

        return SafeField.of(value, name).bounds
    if key in _STRINGS:
        if not isinstance(value, str):
            raise HardwareValueError(f"{name} must be a string, got {plain(value)}")
        return value
    if key == "shape":
        if not isinstance(value, list) or len(value) != 2:
            raise HardwareValueError(f"{name} must be [height, width] in px, got {plain(value)}")
        return tuple(
            count(f"{name}[{i}]", v, lo=8, error=HardwareValueError) for i, v in enumerate(value)
        )
    if key == "decision_latency":
        if value == "measured":
            return None
        if isinstance(value, str):
            raise HardwareValueError(
                f"{name} must be seconds >= 0 or 'measured', got {plain(value)}"
            )
        return finite_real(name, value, lo=0.0, unit="s (or 'measured')", error=HardwareValueError)
    raise AssertionError(key)


_NESTING = [
    ("faults", SimConfig),
    ("sim", HardwareConfig),
    ("nidaq", HardwareConfig),
    ("labview", HardwareConfig),
    ("pylon", HardwareConfig),
    ("micromanager", HardwareConfig),
]
"""(nested table, the table that holds it)."""


def _build(cls, table: dict, where: str):
    if not isinstance(table, dict):
        raise HardwareValueError(f"[{where}] must be a table, got {plain(table)}")
    allowed = sorted(f.name for f in fields(cls))
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        hint = did_you_mean(unknown[0], allowed)
        raise HardwareValueError(
            f"unknown key {where}.{unknown[0]}{hint}; allowed: {', '.join(allowed)}"
        )
    kwargs = {}
    for key, value in table.items():
        if key in _NESTED and dict(_NESTING).get(key) is cls:
            kwargs[key] = _build(_NESTED[key], value, f"{where}.{key}")
        else:
            kwargs[key] = _value(where, key, value)
    return cls(**kwargs)


def hardware_config(table: dict | None, *, source: str | None = None) -> HardwareConfig:
    """Validate the `[hardware]` table (None: all defaults).

    Errors (`HardwareValueError`) name the field, the bad value and, for a misspelt key,
    the nearest allowed one; with `source` (the config file) they start with it, as
    scenario errors do.
    """
    try:
        return _checked(table)
    except HardwareValueError as exc:
        if source is None:
            raise
        raise HardwareValueError(f"{source}: {exc}") from None


def _checked(table: dict | None) -> HardwareConfig:
    cfg = _build(HardwareConfig, table or {}, "hardware")
    if cfg.camera is not None:
        member("hardware.camera", cfg.camera, CameraKind, error=HardwareValueError)
    if cfg.labview.host is not None and not cfg.labview.host.strip():
        raise HardwareValueError(
            "hardware.labview.host must name an interface (e.g. 127.0.0.1), got '': an empty "
            "host would bind every interface"
        )
    member("hardware.clock", cfg.clock, ClockMode, error=HardwareValueError)
    return cfg
