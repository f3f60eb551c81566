"""The task side of the `nidaqmx` fake (`tvflow.hardware.testing`): `Task` and its channel
collections, timing, triggers and output stream, with the real device's checks. What a
task does to the outputs goes through its `Wire` (`tvflow.hardware._fake_daq_wire`).
"""

from __future__ import annotations

import operator

import numpy as np

from . import _fake_daq_wire as daq
from ._fake_daq_wire import AcquisitionType, DaqError, Wire

_UNSET = object()


def _read_only(attr: str) -> property:
    """A read-only property that returns ``self.<attr>``."""
    return property(operator.attrgetter(attr))


class _AOChannel:
    def __init__(self, physical: str, name: str, lo: float, hi: float) -> None:
        self.physical_channel = physical
        self.name = name or physical
        self.ao_min = lo
        self.ao_max = hi


class _ChannelCollection:
    """What nidaqmx's `ChannelCollection` shares: the task's channels, counted and iterated."""

    def __init__(self, task: Task) -> None:
        self._task = task
        self._chans: list = []

    def __len__(self) -> int:
        return len(self._chans)

    def __iter__(self):
        return iter(self._chans)


class AOChannelCollection(_ChannelCollection):
    def add_ao_voltage_chan(
        self,
        physical_channel,
        name_to_assign_to_channel="",
        min_val=-10.0,
        max_val=10.0,
        units=daq.VoltageUnits.VOLTS,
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
                    daq.PHYSICAL_CHAN_DOES_NOT_EXIST,
                    task.name,
                )
        if not min_val < max_val:
            raise DaqError(
                f"Minimum {min_val} is not less than maximum {max_val}",
                daq.MIN_NOT_LESS_THAN_MAX,
                task.name,
            )
        lo, hi = wire.dac_range
        if min_val < lo or max_val > hi:
            raise DaqError(
                f"Requested range {min_val}..{max_val} V is not in the DAC range {lo}..{hi} V",
                daq.AO_MIN_MAX_NOT_IN_DAC_RANGE,
                task.name,
            )
        for ch in names:
            self._chans.append(
                _AOChannel(ch, name_to_assign_to_channel, float(min_val), float(max_val))
            )
        return self._chans[-1]


class _Timing:
    def __init__(self, task: Task) -> None:
        self._task = task

    def cfg_samp_clk_timing(
        self,
        rate,
        source="",
        active_edge=daq.Edge.RISING,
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
                daq.SAMP_RATE_TOO_HIGH,
                task.name,
            )
        if not isinstance(sample_mode, AcquisitionType) and sample_mode not in (
            a.value for a in AcquisitionType
        ):
            raise DaqError(
                f"Invalid sample mode {sample_mode!r}", daq.INVALID_ATTRIBUTE_VALUE, task.name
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

    def cfg_dig_edge_start_trig(self, trigger_source, trigger_edge=daq.Edge.RISING):
        task = self._task
        task._check_open()
        wire = task._wire
        source = str(trigger_source)
        if source not in wire.trigger_terminals:
            raise DaqError(
                f"Terminal cannot be routed as a start trigger: {source}",
                daq.INVALID_ROUTING_SOURCE,
                task.name,
            )
        task._trigger = (source, daq.Edge(getattr(trigger_edge, "value", trigger_edge)).name)
        wire.log.append(("start_trigger", {"task": task.name, "source": source}))


class _Triggers:
    def __init__(self, task: Task) -> None:
        self.start_trigger = _StartTrigger(task)


class COChannelCollection(_ChannelCollection):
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
                daq.PHYSICAL_CHAN_DOES_NOT_EXIST,
                task.name,
            )
        if not (freq > 0 and 0 < duty_cycle < 1):
            raise DaqError(
                f"Invalid pulse: freq {freq} Hz, duty cycle {duty_cycle}",
                daq.INVALID_ATTRIBUTE_VALUE,
                task.name,
            )
        chan = {"counter": str(counter), "freq": float(freq), "duty_cycle": float(duty_cycle)}
        self._chans.append(chan)
        return chan


class _OutStream:
    def __init__(self, task: Task) -> None:
        self._task = task
        self.regen_mode = daq.RegenerationMode.ALLOW_REGENERATION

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
        self._ao_channels = AOChannelCollection(self)
        self._co_channels = COChannelCollection(self)
        self._triggers = _Triggers(self)
        self._trigger: tuple[str, str] | None = None
        self._timing = _Timing(self)
        self._out_stream = _OutStream(self)

    # -- properties ------------------------------------------------------------------
    # nidaqmx's read-only properties, each the attribute of the same name behind "_".
    name = _read_only("_name")
    ao_channels = _read_only("_ao_channels")
    co_channels = _read_only("_co_channels")
    triggers = _read_only("_triggers")
    timing = _read_only("_timing")
    out_stream = _read_only("_out_stream")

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
            raise DaqError("Task contains no output channels", daq.INVALID_TASK, self.name)
        if arr.ndim == 0:
            arr = arr.reshape(1, 1)
        elif arr.ndim == 1:
            arr = arr.reshape(nchan, 1) if nchan > 1 else arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[0] != nchan:
            raise DaqError(
                f"Write cannot be performed: data has {arr.shape[0]} channel rows, "
                f"the task has {nchan} channels",
                daq.WRITE_NUM_CHANS_MISMATCH,
                self.name,
            )
        for row, ch in zip(arr, self.ao_channels, strict=True):
            if not np.isfinite(row).all() or row.min() < ch.ao_min or row.max() > ch.ao_max:
                raise DaqError(
                    f"Voltage data outside [{ch.ao_min}, {ch.ao_max}] V on {ch.physical_channel}"
                    f": {row.min()}..{row.max()}",
                    daq.SUPPLIED_VOLTAGE_DATA_OUTSIDE_SPECIFIED_RANGE,
                    self.name,
                )
        samples = arr.shape[1]
        if auto_start is _UNSET:
            auto_start = samples == 1
        if not self._timed:
            # On-demand: the values appear on the wire at once (DAQmx starts, writes, stops).
            self._wire.reserve(self, self._physical)
            for row, ch in zip(arr, self.ao_channels, strict=True):
                self._wire.hold(ch.physical_channel, row[-1])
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
                self._wire.release(self, self._physical)
            return samples
        if self._started:
            raise DaqError(
                "Fake: rewriting a running regeneration buffer is not modelled",
                daq.INVALID_ATTRIBUTE_VALUE,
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
                daq.CANT_PRIME_WITH_EMPTY_BUFFER,
                self.name,
            )
        self._wire.reserve(self, self._physical)
        self._started = True
        if self._timed:
            assert self._buffer is not None
            self._wire.generate(self._physical, self._buffer, self._rate)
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
            raise DaqError(
                "Task specified is invalid or does not exist", daq.INVALID_TASK, self._name
            )

    @property
    def _physical(self) -> list[str]:
        return [c.physical_channel for c in self.ao_channels]

    def _halt(self) -> None:
        if not self._started:
            return
        if self._timed and self._buffer is not None:
            # Real AO holds the last generated sample when a task stops.
            held = self._wire.halt(self._physical)
            self._wire.log.append(("stop", {"task": self.name, "held": held}))
        self._started = False
        self._wire.release(self, self._physical)
