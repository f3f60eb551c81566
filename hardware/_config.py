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

[hardware.sim]             # the simulated microscope
seed = 0                   # default: the scenario's
diffusion = 0.01           # µm²/s; default: [run] diffusion
shape = [1024, 1024]       # px
pixel_size = 0.162         # µm
substep = 0.05             # s

[hardware.nidaq]
x = "Dev1/ao0"
y = "Dev1/ao1"
amplitude = "Dev1/ao2"
sample_rate = 500000.0
amplitude_full_scale = 1.0

[hardware.labview]
host = "127.0.0.1"
port = 5005

[hardware.pylon]
serial = "12345678"

[hardware.micromanager]
config = "MMConfig.cfg"
```
Unknown keys are errors naming the key.
"""

from __future__ import annotations

import difflib
import enum
import math
from dataclasses import dataclass, field, fields

from tvflow._validate import count, finite_real, plain

from ._errors import HardwareValueError


class HardwareKind(str, enum.Enum):
    """What `tvflow run --hardware` drives."""

    SIM = "sim"
    LABVIEW = "labview"
    NIDAQ = "nidaq"


class CameraKind(str, enum.Enum):
    SIM = "sim"
    PYLON = "pylon"
    PYLON_EMULATOR = "pylon-emulator"
    MICROMANAGER = "micromanager"
    MICROMANAGER_DEMO = "micromanager-demo"


@dataclass(frozen=True)
class SimConfig:
    seed: int | None = None
    diffusion: float | None = None
    shape: tuple[int, int] = (1024, 1024)
    pixel_size: float = 0.162
    substep: float = 0.05


@dataclass(frozen=True)
class NidaqConfig:
    x: str = "Dev1/ao0"
    y: str = "Dev1/ao1"
    amplitude: str = "Dev1/ao2"
    sample_rate: float = 500_000.0
    amplitude_full_scale: float = 1.0


@dataclass(frozen=True)
class LabviewConfig:
    host: str = "127.0.0.1"
    port: int = 5005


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
    sim: SimConfig = field(default_factory=SimConfig)
    nidaq: NidaqConfig = field(default_factory=NidaqConfig)
    labview: LabviewConfig = field(default_factory=LabviewConfig)
    pylon: PylonConfig = field(default_factory=PylonConfig)
    micromanager: MicromanagerConfig = field(default_factory=MicromanagerConfig)


_NESTED = {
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
}
# key -> (lo, hi)
_INTS: dict[str, tuple[int, int | None]] = {
    "max_steps": (1, None),
    "seed": (0, None),
    "port": (0, 65535),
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
    if key in _STRINGS:
        if not isinstance(value, str):
            raise HardwareValueError(f"{name} must be a string, got {plain(value)}")
        return value
    if key == "shape":
        if (
            not isinstance(value, list)
            or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 8 for v in value)
        ):
            raise HardwareValueError(
                f"{name} must be [height, width] in px (>= 8), got {plain(value)}"
            )
        return tuple(value)
    if key == "decision_latency":
        if value == "measured":
            return None
        if isinstance(value, str):
            raise HardwareValueError(
                f"{name} must be seconds >= 0 or 'measured', got {plain(value)}"
            )
        return finite_real(name, value, lo=0.0, unit="s (or 'measured')", error=HardwareValueError)
    raise AssertionError(key)


def _build(cls, table: dict, where: str):
    if not isinstance(table, dict):
        raise HardwareValueError(f"[{where}] must be a table, got {plain(table)}")
    allowed = sorted(f.name for f in fields(cls))
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        near = difflib.get_close_matches(unknown[0], allowed, n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise HardwareValueError(
            f"unknown key {where}.{unknown[0]}{hint}; allowed: {', '.join(allowed)}"
        )
    kwargs = {}
    for key, value in table.items():
        if key in _NESTED and cls is HardwareConfig:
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
        try:
            CameraKind(cfg.camera)
        except ValueError:
            choices = ", ".join(repr(c.value) for c in CameraKind)
            raise HardwareValueError(
                f"hardware.camera must be one of {choices}, got {plain(cfg.camera)}"
            ) from None
    if cfg.clock not in ("virtual", "real"):
        raise HardwareValueError(
            f"hardware.clock must be 'virtual' or 'real', got {plain(cfg.clock)}"
        )
    return cfg
