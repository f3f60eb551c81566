"""Progress of slow kernel work, reported to the one callback the caller installs.

The kernels print nothing. Work that knows how far it is (a step-map build) reports the
fraction done; work that cannot say (Taichi's start, a kernel's first compile) reports its
start and its end. The command line installs a receiver that draws a bar
(`set_progress_callback`); without one, nothing is reported.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class ProgressEvent:
    """How far one piece of kernel work is.

    Attributes:
        title: what is being done, e.g. "building step map (n = 6700 scans, v = 9)".
        stage: the current part ("Φ_64"), or "" where the work has no parts.
        fraction: the fraction done, in [0, 1]; None for work that cannot say (a wait).
        elapsed_s: seconds since the work started.
        done: True once, when the work has ended.
    """

    title: str
    stage: str
    fraction: float | None
    elapsed_s: float
    done: bool = False


ProgressCallback = Callable[[ProgressEvent], None]
"""Receives every `ProgressEvent` of the process (called on the working thread)."""

_callback: ProgressCallback | None = None


def set_progress_callback(callback: ProgressCallback | None) -> ProgressCallback | None:
    """Install the receiver of the kernels' progress (None: report nothing); returns the
    one it replaces."""
    global _callback
    previous, _callback = _callback, callback
    return previous


def _report(title: str, stage: str, fraction: float | None, t0: float, done: bool) -> float:
    elapsed = time.perf_counter() - t0
    if _callback is not None:
        _callback(ProgressEvent(title, stage, fraction, elapsed, done))
    return elapsed


class Progress:
    """Reports the fraction done of one piece of work.

    Args:
        title: what is being done.
        enabled: False reports nothing.
    """

    def __init__(self, title: str, *, enabled: bool = True) -> None:
        self.title = title
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, stage: str, fraction: float) -> None:
        """`fraction` in [0, 1] of the whole work is done; `stage` names the current part."""
        if self.enabled:
            frac = min(max(float(fraction), 0.0), 1.0)
            _report(self.title, stage, frac, self.t0, False)

    def done(self) -> float:
        """The work has ended; returns the elapsed seconds."""
        if self.enabled:
            return _report(self.title, "", 1.0, self.t0, True)
        return time.perf_counter() - self.t0


class Waiting:
    """A context for work that cannot report its fraction: reports its start and its end.

    Args:
        title: what is being waited for, e.g. "starting Taichi on 'cuda'".
    """

    def __init__(self, title: str) -> None:
        self.title = title
        self.t0 = 0.0

    def __enter__(self) -> Waiting:
        self.t0 = time.perf_counter()
        _report(self.title, "", None, self.t0, False)
        return self

    def __exit__(self, *exc) -> None:
        _report(self.title, "", None, self.t0, True)
