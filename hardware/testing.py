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

The fake is in two halves: the device side (`Wire`, the error codes, the constants) and
the task side (`Task` and its collections).
"""

from __future__ import annotations

import types

from ._fake_daq_task import AOChannelCollection, COChannelCollection, Task
from ._fake_daq_wire import (
    AO_MIN_MAX_NOT_IN_DAC_RANGE,
    CANT_PRIME_WITH_EMPTY_BUFFER,
    INVALID_ATTRIBUTE_VALUE,
    INVALID_ROUTING_SOURCE,
    INVALID_TASK,
    MIN_NOT_LESS_THAN_MAX,
    PHYSICAL_CHAN_DOES_NOT_EXIST,
    RESOURCE_RESERVED,
    SAMP_RATE_TOO_HIGH,
    SUPPLIED_VOLTAGE_DATA_OUTSIDE_SPECIFIED_RANGE,
    WAIT_INFINITELY,
    WRITE_NUM_CHANS_MISMATCH,
    AcquisitionType,
    DaqError,
    Edge,
    RegenerationMode,
    VoltageUnits,
    Wire,
)

__all__ = [
    "AO_MIN_MAX_NOT_IN_DAC_RANGE",
    "CANT_PRIME_WITH_EMPTY_BUFFER",
    "INVALID_ATTRIBUTE_VALUE",
    "INVALID_ROUTING_SOURCE",
    "INVALID_TASK",
    "MIN_NOT_LESS_THAN_MAX",
    "PHYSICAL_CHAN_DOES_NOT_EXIST",
    "RESOURCE_RESERVED",
    "SAMP_RATE_TOO_HIGH",
    "SUPPLIED_VOLTAGE_DATA_OUTSIDE_SPECIFIED_RANGE",
    "WAIT_INFINITELY",
    "WRITE_NUM_CHANS_MISMATCH",
    "AOChannelCollection",
    "AcquisitionType",
    "COChannelCollection",
    "DaqError",
    "Edge",
    "FakeNidaqmx",
    "RegenerationMode",
    "Task",
    "VoltageUnits",
    "Wire",
]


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
