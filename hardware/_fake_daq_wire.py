"""The device side of the `nidaqmx` fake (`tvflow.hardware.testing`): the real DAQmx error
codes and enum values, `DaqError`, and `Wire`, what each AO channel outputs.

The wire owns the device's state: which task holds each channel (two started tasks cannot
share one), the voltage each output holds, and the buffer each output regenerates while a
timed task runs. Tasks (`tvflow.hardware._fake_daq_task`) change it through `reserve`,
`release`, `hold`, `generate` and `halt`.
"""

from __future__ import annotations

import enum
import threading
import time
from typing import Protocol

import numpy as np

# Real DAQmx error codes.
PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
INVALID_TASK = -200088
INVALID_ATTRIBUTE_VALUE = -200077
MIN_NOT_LESS_THAN_MAX = -200082
AO_MIN_MAX_NOT_IN_DAC_RANGE = -200759
WRITE_NUM_CHANS_MISMATCH = -200524
SUPPLIED_VOLTAGE_DATA_OUTSIDE_SPECIFIED_RANGE = -200075
SAMP_RATE_TOO_HIGH = -200332
CANT_PRIME_WITH_EMPTY_BUFFER = -201435
RESOURCE_RESERVED = -50103
INVALID_ROUTING_SOURCE = -89120


class DaqError(Exception):
    """Same signature as `nidaqmx.errors.DaqError`."""

    def __init__(self, message, error_code, task_name=""):
        super().__init__(f"{message}\nStatus Code: {error_code}")
        self.error_code = error_code
        self.task_name = task_name


class AcquisitionType(enum.Enum):
    """nidaqmx's sample modes (`nidaqmx.constants.AcquisitionType`), by their DAQmx codes."""

    FINITE = 10178
    """A set number of samples, then the task is done (DAQmx_Val_FiniteSamps)."""
    CONTINUOUS = 10123
    """Samples until stopped (DAQmx_Val_ContSamps)."""
    HW_TIMED_SINGLE_POINT = 12522
    """One sample per clock tick, each written in time (DAQmx_Val_HWTimedSinglePoint)."""


class RegenerationMode(enum.Enum):
    """nidaqmx's output regeneration (`nidaqmx.constants.RegenerationMode`)."""

    ALLOW_REGENERATION = 10097
    """The buffer repeats until new samples are written (DAQmx_Val_AllowRegen)."""
    DONT_ALLOW_REGENERATION = 10158
    """Every sample is output once; running dry is an error (DAQmx_Val_DoNotAllowRegen)."""


class VoltageUnits(enum.Enum):
    """nidaqmx's voltage units (`nidaqmx.constants.VoltageUnits`)."""

    VOLTS = 10348
    """Samples in volts (DAQmx_Val_Volts)."""
    FROM_CUSTOM_SCALE = 10065
    """Samples in a custom scale's units (DAQmx_Val_FromCustomScale)."""


class Edge(enum.Enum):
    """nidaqmx's trigger edges (`nidaqmx.constants.Edge`)."""

    RISING = 10280
    """A rising edge triggers (DAQmx_Val_Rising)."""
    FALLING = 10171
    """A falling edge triggers (DAQmx_Val_Falling)."""


WAIT_INFINITELY = -1.0


class WireTask(Protocol):
    """What the wire knows of a task that holds channels: its name."""

    @property
    def name(self) -> str: ...


class Wire:
    """The device side: what each AO channel outputs.

    Attributes:
        device: device name ("Dev1").
        ao_count: number of AO channels.
        dac_range: (min, max) [V].
        max_rate: largest AO sample clock [S/s] by number of channels in the task
            (X-series-like: 2.86, 2.00, 1.54, 1.25 MS/s for 1–4 channels).
        log: (event, details) tuples in order.
    """

    def __init__(
        self,
        device: str = "Dev1",
        ao_count: int = 4,
        dac_range=(-10.0, 10.0),
        max_rate=(2.86e6, 2.0e6, 1.54e6, 1.25e6),
    ) -> None:
        self.device = device
        self.ao_count = ao_count
        self.dac_range = tuple(dac_range)
        self.max_rate = tuple(max_rate)
        self.log: list[tuple[str, dict]] = []
        self.counters = [f"{device}/ctr{i}" for i in range(4)]
        self.trigger_terminals = [f"/{device}/PFI{i}" for i in range(16)] + [
            f"/{device}/Ctr{i}InternalOutput" for i in range(4)
        ]
        self._held = dict.fromkeys(self.channels, 0.0)
        self._owner: dict[str, WireTask] = {}
        self._generating: dict[str, tuple[np.ndarray, float, float]] = {}
        """Channel -> (regenerated samples [V] (n,), sample rate [S/s], start [s, monotonic])."""
        self._lock = threading.Lock()

    @property
    def channels(self) -> list[str]:
        return [f"{self.device}/ao{i}" for i in range(self.ao_count)]

    def running_task(self, channel: str) -> WireTask | None:
        """The started task driving `channel`, or None."""
        return self._owner.get(channel)

    def voltage(self, channel: str) -> float:
        """The voltage on `channel` now [V]."""
        generating = self._generating.get(channel)
        if generating is not None:
            samples, rate, start = generating
            return float(samples[_position(len(samples), rate, start, time.monotonic())])
        return self._held[channel]

    def regenerated(self, channel: str) -> np.ndarray | None:
        """The buffer a running timed task regenerates on `channel` [V], or None."""
        generating = self._generating.get(channel)
        return None if generating is None else generating[0].copy()

    def sample_rate(self, channel: str) -> float | None:
        """The sample clock [S/s] of the timed task running on `channel`, or None."""
        generating = self._generating.get(channel)
        return None if generating is None else generating[1]

    # -- what tasks do to the device -------------------------------------------------
    def reserve(self, task: WireTask, channels: list[str]) -> None:
        """Claim `channels` for `task` (started, or writing on demand); DAQmx error -50103
        if another task holds one of them."""
        with self._lock:
            for ch in channels:
                owner = self._owner.get(ch)
                if owner is not None and owner is not task:
                    raise DaqError(
                        f"The specified resource is reserved: {ch} is in use "
                        f"by task {owner.name!r}",
                        RESOURCE_RESERVED,
                        task.name,
                    )
            for ch in channels:
                self._owner[ch] = task

    def release(self, task: WireTask, channels: list[str]) -> None:
        """Give back those of `channels` that `task` holds."""
        with self._lock:
            for ch in channels:
                if self._owner.get(ch) is task:
                    del self._owner[ch]

    def hold(self, channel: str, volts: float) -> None:
        """Let `channel` hold `volts` [V] (an on-demand write; or a wire left "dirty")."""
        self._held[channel] = float(volts)

    def generate(self, channels: list[str], samples: np.ndarray, rate: float) -> None:
        """Start regenerating `samples` [V] (one row per channel) at `rate` [S/s], now."""
        start = time.monotonic()
        for row, ch in zip(samples, channels, strict=True):
            self._generating[ch] = (row, float(rate), start)

    def halt(self, channels: list[str]) -> dict[str, float]:
        """Stop regenerating on `channels`. Real AO holds the last generated sample when a
        task stops (not 0 V): each output keeps the sample it was generating. Returns the
        held voltages [V] by channel."""
        now = time.monotonic()
        held = {}
        for ch in channels:
            samples, rate, start = self._generating.pop(ch)
            self._held[ch] = held[ch] = float(samples[_position(len(samples), rate, start, now)])
        return held


def _position(n: int, rate: float, start: float, now: float) -> int:
    """The index in an n-sample regenerated buffer that a sample clock of `rate` [S/s],
    started at `start` [s], generates at `now` [s]."""
    return int((now - start) * rate) % n
