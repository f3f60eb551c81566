"""`Device`: what every camera and scanner driver shares, whatever it drives.

A device is open until `close()`; afterwards each public method refuses with
`DeviceStateError`. Every call into a driver hook goes through `_call`, so an SDK's own
exception reaches the caller as a `DriverError` naming the driver and the hook (the
hardware's own errors pass unchanged).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

from ._errors import DeviceStateError, DriverError, HardwareError


class Device(abc.ABC):
    """The base of `Camera` and `Scanner`: the closed state, `close` and the driver-hook
    guard."""

    _closed: bool = False

    @property
    def closed(self) -> bool:
        """True after `close()`."""
        return self._closed

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop acquiring (a camera) or blank the laser (a scanner); the device stays
        usable."""

    def close(self) -> None:
        """Stop and release the device; idempotent."""
        if self._closed:
            return
        try:
            self.stop()
        finally:
            self._closed = True
            self._call(self._do_close)

    def _do_close(self) -> None:  # noqa: B027 - optional hook, default no-op
        """Release SDK handles (default: nothing)."""

    def _check_open(self) -> None:
        if self._closed:
            raise DeviceStateError(f"{type(self).__name__} is closed")

    def _call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a driver hook; SDK exceptions become `DriverError`."""
        try:
            return fn(*args)
        except HardwareError:
            raise
        except Exception as exc:
            raise DriverError(f"{type(self).__name__}.{fn.__name__} failed: {exc}") from exc
