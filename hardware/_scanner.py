"""`Scanner`: the interface every AOD (scan mirror) driver implements.

The laser is blanked whenever no program runs: after construction, after a program's
duration has elapsed, after `blank()`, `stop()` and `close()`, and after any exception
raised from a public method.
"""

from __future__ import annotations

import abc
import contextlib
import math
import threading

import numpy as np

from ._calibration import Calibration
from ._clock import RealClock
from ._device import Device
from ._errors import DeviceStateError, FieldError, HardwareValueError
from ._program import ScanProgram
from ._validate import in_range, pair


class Scanner(Device):
    """An acousto-optic deflector pair with a laser amplitude channel.

    `apply(program)` starts a `ScanProgram` and returns at once; it runs for
    `program.duration` and then blanks by itself (`idle` becomes True). `wait()` blocks
    until then. A new `apply` replaces a running program. Programs are in sample µm; the
    `calibration` maps them to drive volts and bounds them to its safe field.

    Drivers implement `_do_apply(program)` (start output), `_do_blank()` (laser off, stop
    output; must be safe to call at any time, repeatedly), `_do_park(drive, power)` and
    optionally `_do_close()`.
    """

    drive_limits: tuple[tuple[float, float], tuple[float, float]] = ((-10.0, 10.0), (-10.0, 10.0))
    """Hardware range of the X and Y drive [V]: ((x_min, x_max), (y_min, y_max))."""

    def __init__(self, *, calibration: Calibration | None = None, clock=None) -> None:
        self._clock = clock or RealClock()
        self._lock = threading.RLock()
        self._calibration: Calibration | None = None
        self._program: ScanProgram | None = None
        self._deadline = 0.0
        self._parked = False
        self.started_at = math.nan
        """When the last program's waveform started [s, the scanner's clock]: for a
        hardware-triggered start, the trigger edge where the driver knows it."""
        if calibration is not None:
            self.calibration = calibration

    # -- state -----------------------------------------------------------------------
    @property
    def calibration(self) -> Calibration | None:
        """Sample µm ↔ drive V calibration and safe field (None: programs are refused)."""
        return self._calibration

    @calibration.setter
    def calibration(self, value: Calibration | None) -> None:
        if value is not None and not isinstance(value, Calibration):
            raise HardwareValueError(
                f"calibration must be a Calibration, got {type(value).__name__}"
            )
        if value is not None:
            (xl, xh), (yl, yh) = self.drive_limits
            lo, hi = value.drive_low, value.drive_high
            if lo[0] < xl or hi[0] > xh or lo[1] < yl or hi[1] > yh:
                raise FieldError(
                    f"calibrated field {lo}..{hi} V exceeds the drive limits {self.drive_limits} V"
                )
        with self._lock:
            self._calibration = value

    @property
    def idle(self) -> bool:
        """True when the laser is blanked: no program running, nothing parked."""
        with self._lock:
            self._expire()
            return self._program is None and not self._parked

    @property
    def laser_on(self) -> bool:
        """The opposite of `idle`."""
        return not self.idle

    @property
    def program(self) -> ScanProgram | None:
        """The program now running, or None."""
        with self._lock:
            self._expire()
            return self._program

    # -- public API ------------------------------------------------------------------
    def apply(self, program: ScanProgram) -> None:
        """Start `program`: check its type and that it stays in the safe field, then scan."""
        with self._lock, self._failsafe():
            if not isinstance(program, ScanProgram):
                raise HardwareValueError(
                    f"program must be a ScanProgram, got {type(program).__name__}"
                )
            self._check_open()
            cal = self._calibration
            if cal is None:
                raise DeviceStateError(
                    f"{type(self).__name__} has no calibration: refusing to scan blind"
                )
            cal.check_program(program)
            self._call(self._do_apply, program)
            self._program = program
            self._parked = False
            self.started_at = self._clock.now()
            self._deadline = self.started_at + program.duration

    def blank(self) -> None:
        """Laser off now and stop any program; idempotent, allowed when closed."""
        with self._lock:
            self._program = None
            self._parked = False
            self._call(self._do_blank)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the running program has ended (then blanked). False on timeout [s]."""
        with self._lock:
            self._expire()
            if self._program is None:
                return True
            deadline = self._deadline
        t_end = deadline if timeout is None else min(deadline, self._clock.now() + timeout)
        self._clock.sleep_until(t_end)
        with self._lock:
            self._expire()
            return self._program is None

    def park(self, drive, *, power: float = 0.05) -> None:
        """Hold the beam still at `drive` (x, y) [V] with `power` (fraction), for calibration.

        The drive point must be within `drive_limits`; call `blank()` when done.
        """
        with self._lock, self._failsafe():
            x, y = pair(drive, "drive")
            (xl, xh), (yl, yh) = self.drive_limits
            in_range(x, "drive[0]", xl, xh)
            in_range(y, "drive[1]", yl, yh)
            p = in_range(power, "power", 0.0, 1.0)
            self._check_open()
            self._program = None
            self._call(self._do_park, np.array([x, y]), p)
            self._parked = True

    def stop(self) -> None:
        """Stop scanning and blank the laser (the device stays usable)."""
        self.blank()

    def close(self) -> None:
        """Blank the laser and release the device; idempotent."""
        with self._lock:
            super().close()

    def __enter__(self) -> Scanner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- driver hooks ----------------------------------------------------------------
    @abc.abstractmethod
    def _do_apply(self, program: ScanProgram) -> None: ...

    @abc.abstractmethod
    def _do_blank(self) -> None: ...

    @abc.abstractmethod
    def _do_park(self, drive: np.ndarray, power: float) -> None: ...

    # -- helpers ---------------------------------------------------------------------
    def _expire(self) -> None:
        """Blank a program whose duration has run out (lock held)."""
        if self._program is not None and self._clock.now() >= self._deadline:
            self._program = None
            self._call(self._do_blank)

    @contextlib.contextmanager
    def _failsafe(self):
        """On any exception (Ctrl-C included) blank the laser, then re-raise."""
        try:
            yield
        except BaseException:
            self._program = None
            self._parked = False
            with contextlib.suppress(Exception):  # the original error matters more
                self._do_blank()
            raise
