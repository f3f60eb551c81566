"""Clocks: the lab's real time, or a virtual time that runs as fast as the computer can."""

from __future__ import annotations

import enum
import threading
import time

from tvflow.core import member

from ._validate import finite


class ClockMode(str, enum.Enum):
    """How a (simulated) rig keeps time."""

    REAL = "real"
    """Wall-clock time: a 1.67 s scan takes 1.67 s."""
    VIRTUAL = "virtual"
    """As fast as possible: sleeping advances the clock at once."""


class RealClock:
    """Monotonic wall-clock seconds since construction."""

    mode = ClockMode.REAL

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        """Seconds since construction [s]."""
        return time.monotonic() - self._t0

    def sleep(self, seconds: float) -> None:
        """Block for `seconds` [s] (0 or less returns at once)."""
        if seconds > 0:
            time.sleep(seconds)

    def sleep_until(self, t: float) -> None:
        """Block until now() >= t [s]."""
        self.sleep(t - self.now())

    def charge(self, seconds: float) -> None:
        """Account for computation time: real time has already passed, so nothing to do."""


class VirtualClock:
    """Virtual seconds: `sleep` advances time instantly. Thread-safe."""

    mode = ClockMode.VIRTUAL

    def __init__(self, start: float = 0.0) -> None:
        self._t = finite(start, "start")
        self._lock = threading.Lock()

    def now(self) -> float:
        """The virtual time [s]."""
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        """Advance the virtual time by `seconds` [s] (0 or less: no change)."""
        if seconds > 0:
            with self._lock:
                self._t += float(seconds)

    def sleep_until(self, t: float) -> None:
        """Advance the virtual time to t [s] if it is in the future."""
        with self._lock:
            self._t = max(self._t, float(t))

    def charge(self, seconds: float) -> None:
        """Account for `seconds` [s] of computation (a decision) as elapsed time."""
        self.sleep(seconds)


def make_clock(mode: str) -> RealClock | VirtualClock:
    """A new clock for a `ClockMode` value ("real" or "virtual")."""
    from ._errors import HardwareValueError

    m = member("clock", mode, ClockMode, error=HardwareValueError)
    return RealClock() if m is ClockMode.REAL else VirtualClock()
