"""A wire-level fake of the `nidaqmx` Task API (the subset an AO scanner uses).

It stands in for the `nidaqmx` module where there is no NI driver (here and in CI), and it
keeps the real device's limits, so that a driver that passes against it has the calls
right:

- physical channels must exist ("Dev1/ao0" … "Dev1/ao3"), min_val < max_val within the
  DAC range (±10 V);
- a write must fit the channels' [min_val, max_val] and have one row per channel;
- a sample clock faster than the device's AO limit for that many channels is refused;
- a buffered task cannot start with an empty buffer;
- two started tasks cannot share a channel (DAQmx error -50103, "resource is reserved");
- a closed task is invalid;
- and, what matters for a laser: stopping a regenerating task leaves each output at the
  sample it was generating when stopped, not at 0 V. Blanking must write 0 V explicitly;
- triggers are recorded: a digital-edge start trigger (``triggers.start_trigger.
  cfg_dig_edge_start_trig``) must name a PFI line or an internal counter output of the
  device, and a started task's log entry says what it was armed on; counter output
  tasks (``co_channels.add_co_pulse_chan_freq`` on "Dev1/ctr0" … "ctr3", implicit
  timing) are logged as ``counter``.

`FakeNidaqmx().wire` is the device side: the voltage on each channel now, the buffer a
running task regenerates, and a log of what happened. Error codes and enum values are the
real ones (`nidaqmx.error_codes`, `nidaqmx.constants`).
"""

from __future__ import annotations

import enum
import threading
import time
import types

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
    FINITE = 10178
    CONTINUOUS = 10123
    HW_TIMED_SINGLE_POINT = 12522


class RegenerationMode(enum.Enum):
    ALLOW_REGENERATION = 10097
    DONT_ALLOW_REGENERATION = 10158


class VoltageUnits(enum.Enum):
    VOLTS = 10348
    FROM_CUSTOM_SCALE = 10065


class Edge(enum.Enum):
    RISING = 10280
    FALLING = 10171


WAIT_INFINITELY = -1.0

_UNSET = object()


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
        self._owner: dict[str, Task] = {}
        self._lock = threading.Lock()

    @property
    def channels(self) -> list[str]:
        return [f"{self.device}/ao{i}" for i in range(self.ao_count)]

    def running_task(self, channel: str):
        """The started task driving `channel`, or None."""
        return self._owner.get(channel)

    def voltage(self, channel: str) -> float:
        """The voltage on `channel` now [V]."""
        task = self._owner.get(channel)
        if task is not None and task._buffer is not None and task._timed:
            return float(task._buffer[task._chan_index(channel), task._position()])
        return self._held[channel]

    def regenerated(self, channel: str) -> np.ndarray | None:
        """The buffer a running timed task regenerates on `channel` [V], or None."""
        task = self._owner.get(channel)
        if task is None or task._buffer is None or not task._timed:
            return None
        return task._buffer[task._chan_index(channel)].copy()

    def sample_rate(self, channel: str) -> float | None:
        task = self._owner.get(channel)
        return None if task is None or not task._timed else task._rate


class _AOChannel:
    def __init__(self, physical: str, name: str, lo: float, hi: float) -> None:
        self.physical_channel = physical
        self.name = name or physical
        self.ao_min = lo
        self.ao_max = hi


class AOChannelCollection:
    def __init__(self, task: Task) -> None:
        self._task = task
        self._chans: list[_AOChannel] = []

    def add_ao_voltage_chan(
        self,
        physical_channel,
        name_to_assign_to_channel="",
        min_val=-10.0,
        max_val=10.0,
        units=VoltageUnits.VOLTS,
        custom_scale_name="",
    ):
        task = self._task
        task._check_open()
        wire = task._wire
        names = [c.strip() for c in str(physical_channel).split(",") if c.strip()]
        for ch in names:
            if ch not in wire.channels:
                raise DaqError(
                    f"Physical channel specified does not exist on this device: {ch}",
                    PHYSICAL_CHAN_DOES_NOT_EXIST,
                    task.name,
                )
        if not min_val < max_val:
            raise DaqError(
                f"Minimum {min_val} is not less than maximum {max_val}",
                MIN_NOT_LESS_THAN_MAX,
                task.name,
            )
        lo, hi = wire.dac_range
        if min_val < lo or max_val > hi:
            raise DaqError(
                f"Requested range {min_val}..{max_val} V is not in the DAC range {lo}..{hi} V",
                AO_MIN_MAX_NOT_IN_DAC_RANGE,
                task.name,
            )
        for ch in names:
            self._chans.append(
                _AOChannel(ch, name_to_assign_to_channel, float(min_val), float(max_val))
            )
        return self._chans[-1]

    def __len__(self) -> int:
        return len(self._chans)

    def __iter__(self):
        return iter(self._chans)


class _Timing:
    def __init__(self, task: Task) -> None:
        self._task = task

    def cfg_samp_clk_timing(
        self,
        rate,
        source="",
        active_edge=Edge.RISING,
        sample_mode=AcquisitionType.FINITE,
        samps_per_chan=1000,
    ):
        task = self._task
        task._check_open()
        nchan = max(1, len(task.ao_channels))
        limit = task._wire.max_rate[min(nchan, len(task._wire.max_rate)) - 1]
        if not 0 < rate <= limit:
            raise DaqError(
                f"Sample rate {rate} S/s exceeds the maximum {limit} S/s for {nchan} AO channel(s)",
                SAMP_RATE_TOO_HIGH,
                task.name,
            )
        if not isinstance(sample_mode, AcquisitionType) and sample_mode not in (
            a.value for a in AcquisitionType
        ):
            raise DaqError(
                f"Invalid sample mode {sample_mode!r}", INVALID_ATTRIBUTE_VALUE, task.name
            )
        task._timed = True
        task._rate = float(rate)
        task._mode = AcquisitionType(getattr(sample_mode, "value", sample_mode))
        task._samps_per_chan = int(samps_per_chan)

    def cfg_implicit_timing(self, sample_mode=AcquisitionType.FINITE, samps_per_chan=1000):
        task = self._task
        task._check_open()
        task._mode = AcquisitionType(getattr(sample_mode, "value", sample_mode))

    @property
    def samp_clk_rate(self) -> float:
        return self._task._rate


class _StartTrigger:
    def __init__(self, task: Task) -> None:
        self._task = task

    def cfg_dig_edge_start_trig(self, trigger_source, trigger_edge=Edge.RISING):
        task = self._task
        task._check_open()
        wire = task._wire
        source = str(trigger_source)
        if source not in wire.trigger_terminals:
            raise DaqError(
                f"Terminal cannot be routed as a start trigger: {source}",
                INVALID_ROUTING_SOURCE,
                task.name,
            )
        task._trigger = (source, Edge(getattr(trigger_edge, "value", trigger_edge)).name)
        wire.log.append(("start_trigger", {"task": task.name, "source": source}))


class _Triggers:
    def __init__(self, task: Task) -> None:
        self.start_trigger = _StartTrigger(task)


class COChannelCollection:
    def __init__(self, task: Task) -> None:
        self._task = task
        self._chans: list[dict] = []

    def add_co_pulse_chan_freq(
        self,
        counter,
        name_to_assign_to_channel="",
        units=None,
        idle_state=None,
        initial_delay=0.0,
        freq=1.0,
        duty_cycle=0.5,
    ):
        task = self._task
        task._check_open()
        if str(counter) not in task._wire.counters:
            raise DaqError(
                f"Physical channel specified does not exist on this device: {counter}",
                PHYSICAL_CHAN_DOES_NOT_EXIST,
                task.name,
            )
        if not (freq > 0 and 0 < duty_cycle < 1):
            raise DaqError(
                f"Invalid pulse: freq {freq} Hz, duty cycle {duty_cycle}",
                INVALID_ATTRIBUTE_VALUE,
                task.name,
            )
        chan = {"counter": str(counter), "freq": float(freq), "duty_cycle": float(duty_cycle)}
        self._chans.append(chan)
        return chan

    def __len__(self) -> int:
        return len(self._chans)

    def __iter__(self):
        return iter(self._chans)


class _OutStream:
    def __init__(self, task: Task) -> None:
        self._task = task
        self.regen_mode = RegenerationMode.ALLOW_REGENERATION

    @property
    def output_buf_size(self) -> int:
        b = self._task._buffer
        return 0 if b is None else b.shape[1]


class Task:
    """`nidaqmx.Task` for AO voltage channels, on-demand or sample-clocked."""

    def __init__(self, new_task_name="", *, grpc_options=None, _wire: Wire | None = None):
        if _wire is None:
            raise RuntimeError("create fake tasks through FakeNidaqmx().Task")
        self._wire = _wire
        self._name = new_task_name or f"_unnamedTask<{id(self):x}>"
        self._closed = False
        self._started = False
        self._timed = False
        self._rate = 0.0
        self._mode = AcquisitionType.FINITE
        self._samps_per_chan = 0
        self._buffer: np.ndarray | None = None
        self._t_start = 0.0
        self._ao_channels = AOChannelCollection(self)
        self._co_channels = COChannelCollection(self)
        self._triggers = _Triggers(self)
        self._trigger: tuple[str, str] | None = None
        self._timing = _Timing(self)
        self._out_stream = _OutStream(self)

    # -- properties ------------------------------------------------------------------
    @property
    def ao_channels(self) -> AOChannelCollection:
        return self._ao_channels

    @property
    def co_channels(self) -> COChannelCollection:
        return self._co_channels

    @property
    def triggers(self) -> _Triggers:
        return self._triggers

    @property
    def timing(self) -> _Timing:
        return self._timing

    @property
    def out_stream(self) -> _OutStream:
        return self._out_stream

    @property
    def name(self) -> str:
        return self._name

    @property
    def channel_names(self) -> list[str]:
        return [c.name for c in self.ao_channels]

    @property
    def number_of_channels(self) -> int:
        return len(self.ao_channels)

    # -- operations ------------------------------------------------------------------
    def write(self, data, auto_start=_UNSET, timeout=10.0):
        self._check_open()
        arr = np.asarray(data, dtype=np.float64)
        nchan = len(self.ao_channels)
        if nchan == 0:
            raise DaqError("Task contains no output channels", INVALID_TASK, self.name)
        if arr.ndim == 0:
            arr = arr.reshape(1, 1)
        elif arr.ndim == 1:
            arr = arr.reshape(nchan, 1) if nchan > 1 else arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[0] != nchan:
            raise DaqError(
                f"Write cannot be performed: data has {arr.shape[0]} channel rows, "
                f"the task has {nchan} channels",
                WRITE_NUM_CHANS_MISMATCH,
                self.name,
            )
        for row, ch in zip(arr, self.ao_channels, strict=True):
            if not np.isfinite(row).all() or row.min() < ch.ao_min or row.max() > ch.ao_max:
                raise DaqError(
                    f"Voltage data outside [{ch.ao_min}, {ch.ao_max}] V on {ch.physical_channel}"
                    f": {row.min()}..{row.max()}",
                    SUPPLIED_VOLTAGE_DATA_OUTSIDE_SPECIFIED_RANGE,
                    self.name,
                )
        samples = arr.shape[1]
        if auto_start is _UNSET:
            auto_start = samples == 1
        if not self._timed:
            # On-demand: the values appear on the wire at once (DAQmx starts, writes, stops).
            self._reserve()
            for row, ch in zip(arr, self.ao_channels, strict=True):
                self._wire._held[ch.physical_channel] = float(row[-1])
            self._wire.log.append(
                (
                    "static",
                    {
                        c.physical_channel: float(r[-1])
                        for r, c in zip(arr, self.ao_channels, strict=True)
                    },
                )
            )
            if not self._started:
                self._release()
            return samples
        if self._started:
            raise DaqError(
                "Fake: rewriting a running regeneration buffer is not modelled",
                INVALID_ATTRIBUTE_VALUE,
                self.name,
            )
        self._buffer = arr.copy()
        if auto_start:
            self.start()
        return samples

    def start(self):
        self._check_open()
        if self._started:
            return
        if self._timed and self._buffer is None:
            raise DaqError(
                "Generation cannot be started because the output buffer is empty",
                CANT_PRIME_WITH_EMPTY_BUFFER,
                self.name,
            )
        self._reserve()
        self._started = True
        self._t_start = time.monotonic()
        self._wire.log.append(
            (
                "start",
                {
                    "task": self.name,
                    "rate": self._rate,
                    "mode": self._mode.name,
                    "samples": 0 if self._buffer is None else self._buffer.shape[1],
                    "regen": self.out_stream.regen_mode.name,
                    "trigger": None if self._trigger is None else self._trigger[0],
                },
            )
        )
        if len(self.co_channels):
            self._wire.log.append(
                ("counter", {"task": self.name, "channels": list(self.co_channels)})
            )

    def stop(self):
        self._check_open()
        self._halt()

    def close(self):
        if self._closed:
            return
        self._halt()
        self._closed = True
        self._wire.log.append(("close", {"task": self.name}))

    def is_task_done(self) -> bool:
        self._check_open()
        return not self._started or self._mode is not AcquisitionType.CONTINUOUS

    def wait_until_done(self, timeout=10.0):
        self._check_open()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- internals -------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise DaqError("Task specified is invalid or does not exist", INVALID_TASK, self._name)

    def _chan_index(self, channel: str) -> int:
        return [c.physical_channel for c in self.ao_channels].index(channel)

    def _position(self) -> int:
        assert self._buffer is not None
        n = self._buffer.shape[1]
        return int((time.monotonic() - self._t_start) * self._rate) % n

    def _reserve(self) -> None:
        with self._wire._lock:
            for ch in self.ao_channels:
                owner = self._wire._owner.get(ch.physical_channel)
                if owner is not None and owner is not self:
                    raise DaqError(
                        f"The specified resource is reserved: {ch.physical_channel} is in use "
                        f"by task {owner.name!r}",
                        RESOURCE_RESERVED,
                        self.name,
                    )
            for ch in self.ao_channels:
                self._wire._owner[ch.physical_channel] = self

    def _release(self) -> None:
        with self._wire._lock:
            for ch in self.ao_channels:
                if self._wire._owner.get(ch.physical_channel) is self:
                    del self._wire._owner[ch.physical_channel]

    def _halt(self) -> None:
        if not self._started:
            return
        if self._timed and self._buffer is not None:
            k = self._position()
            held = {}
            for i, ch in enumerate(self.ao_channels):
                # Real AO holds the last generated sample when a task stops.
                self._wire._held[ch.physical_channel] = held[ch.physical_channel] = float(
                    self._buffer[i, k]
                )
            self._wire.log.append(("stop", {"task": self.name, "held": held}))
        self._started = False
        self._release()


class FakeNidaqmx(types.SimpleNamespace):
    """Drop-in for the `nidaqmx` module: `.Task`, `.constants`, `.errors`, plus `.wire`."""

    def __init__(self, wire: Wire | None = None) -> None:
        w = wire or Wire()
        constants = types.SimpleNamespace(
            AcquisitionType=AcquisitionType,
            RegenerationMode=RegenerationMode,
            VoltageUnits=VoltageUnits,
            Edge=Edge,
            WAIT_INFINITELY=WAIT_INFINITELY,
        )
        errors = types.SimpleNamespace(DaqError=DaqError, Error=DaqError)

        def task(new_task_name="", *, grpc_options=None):
            return Task(new_task_name, grpc_options=grpc_options, _wire=w)

        super().__init__(Task=task, constants=constants, errors=errors, wire=w)
