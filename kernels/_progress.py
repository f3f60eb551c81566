"""Progress of slow kernel work on stderr: silent for the first 2 s, then a bar with an ETA
on a terminal, or a single line otherwise (logs and CI stay readable)."""

from __future__ import annotations

import sys
import time
from typing import Any

QUIET_S = 2.0
"""Work that finishes within this many seconds prints nothing."""


class Progress:
    """Report the fraction done of one piece of work.

    Args:
        title: what is being done, e.g. "building step map (n = 6700 scans, v = 9)".
        enabled: False prints nothing at all.
        stream: where to print; None = sys.stderr at the time of each print.
    """

    def __init__(self, title: str, *, enabled: bool = True, stream=None) -> None:
        self.title = title
        self.enabled = enabled
        self._stream = stream
        self.t0 = time.perf_counter()
        self._shown = False
        self._last = 0.0

    @property
    def stream(self):
        return self._stream if self._stream is not None else sys.stderr

    def _tty(self) -> bool:
        isatty = getattr(self.stream, "isatty", None)
        return bool(isatty and isatty())

    def __call__(self, stage: str, fraction: float) -> None:
        """`fraction` in [0, 1] of the whole work is done; `stage` names the current part."""
        if not self.enabled:
            return
        now = time.perf_counter()
        elapsed = now - self.t0
        if elapsed < QUIET_S:
            return
        frac = min(max(float(fraction), 0.0), 1.0)
        eta = elapsed * (1.0 - frac) / frac if frac > 0 else float("nan")
        eta_s = f"ETA {eta:5.1f} s" if eta == eta else "ETA   ?  "
        if self._tty():
            if now - self._last < 0.1 and frac < 1.0:
                return
            self._last = now
            bar = "#" * int(24 * frac)
            print(
                f"\rtvflow: {self.title}: {stage:<10.10s} [{bar:<24s}] {100 * frac:5.1f}% "
                f"{elapsed:6.1f} s, {eta_s}",
                end="",
                file=self.stream,
                flush=True,
            )
            self._shown = True
        elif not self._shown:
            print(
                f"tvflow: {self.title}: {stage}, {100 * frac:.0f}% after {elapsed:.1f} s, {eta_s}",
                file=self.stream,
                flush=True,
            )
            self._shown = True

    def done(self) -> float:
        """Finish the display (a newline after a bar); returns the elapsed seconds."""
        elapsed = time.perf_counter() - self.t0
        if self.enabled and self._shown and self._tty():
            print(f"\rtvflow: {self.title}: done in {elapsed:.1f} s" + " " * 40, file=self.stream)
        return elapsed


class Waiting:
    """A context for work that cannot report its fraction (Taichi's start, a compile):
    after `QUIET_S` it prints one line saying what is being waited for; a terminal also
    gets the elapsed time when it is done.

    Args:
        title: what is being done, e.g. "starting Taichi on 'cuda'".
        enabled: False prints nothing.
        stream: where to print; None = sys.stderr.
    """

    def __init__(self, title: str, *, enabled: bool = True, stream=None) -> None:
        self.title = title
        self.enabled = enabled
        self._stream = stream
        self._timer: Any = None
        self._shown = False
        self.t0 = 0.0

    @property
    def stream(self):
        return self._stream if self._stream is not None else sys.stderr

    def _show(self) -> None:
        self._shown = True
        print(f"tvflow: {self.title} (over {QUIET_S:g} s so far) ...", file=self.stream, flush=True)

    def __enter__(self) -> Waiting:
        import threading

        self.t0 = time.perf_counter()
        if self.enabled:
            self._timer = threading.Timer(QUIET_S, self._show)
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._timer is not None:
            self._timer.cancel()
        isatty = getattr(self.stream, "isatty", None)
        if self._shown and isatty and isatty():
            elapsed = time.perf_counter() - self.t0
            print(f"tvflow: {self.title}: done in {elapsed:.1f} s", file=self.stream, flush=True)
