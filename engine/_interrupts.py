"""Hold Ctrl-C, SIGTERM and SIGHUP over the few lines that must not be cut in half.

A step is counted in the run's tally and handed to every sink (the recording, the rerun
stream) as one act: a signal in between would leave a summary of 8 steps over a recording
of 7. `held_interrupts()` takes such a signal when it comes and replays it to the handler
that was in force once the block is over, so the handler (KeyboardInterrupt, the command
line's `SignalExit`) raises just after the block, and the cleanup sees a whole step.

A second signal of the same kind while held is not held: the handler runs at once, so a
sink that hangs can still be interrupted (press Ctrl-C twice).

Only the main thread runs Python signal handlers; elsewhere the block runs unchanged.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["held_interrupts"]

HELD_SIGNALS: tuple[int, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)
"""The signals held: Ctrl-C and the two termination signals a service manager sends."""


@contextmanager
def held_interrupts() -> Iterator[None]:
    """Run the block with `HELD_SIGNALS` held; one that came is replayed after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved: dict[int, Any] = {}
    pending: list[tuple[int, object]] = []

    def hold(signum, frame) -> None:
        if any(s == signum for s, _ in pending):  # asked twice: no more holding
            pending.clear()
            _replay(saved.get(signum), signum, frame)
        else:
            pending.append((signum, frame))

    try:
        for signum in HELD_SIGNALS:
            saved[signum] = signal.signal(signum, hold)
        yield
    finally:
        for signum, handler in saved.items():
            signal.signal(signum, handler)
        for signum, frame in pending[:1]:  # the first; the handler raises
            _replay(saved.get(signum), signum, frame)


def _replay(handler, signum: int, frame) -> None:
    """Run what `signum` would have run: a Python handler, nothing for SIG_IGN, or the
    default action (the signal sent again, to this process, with its handler back)."""
    if callable(handler):
        handler(signum, frame)
    elif handler == signal.SIG_DFL:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
