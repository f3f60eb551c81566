"""The kernels' progress on stderr: silent for the first `QUIET_S` seconds, then a tqdm bar
with an ETA on a terminal, or a single line otherwise (logs and CI stay readable).

`kernel_progress()` is what `tvflow` installs with `tvflow.kernels.set_progress_callback`.
"""

from __future__ import annotations

import sys
import threading
from contextlib import contextmanager
from typing import Any

from tvflow.kernels import ProgressEvent, set_progress_callback

QUIET_S = 2.0
"""Work that finishes within this many seconds prints nothing."""


def _tty(stream: Any) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


class KernelProgress:
    """Receives `ProgressEvent`s and draws them.

    Args:
        stream: where to draw; None = sys.stderr at the time of each event.
    """

    def __init__(self, stream: Any = None) -> None:
        self._stream = stream
        self._bars: dict[str, Any] = {}
        self._lines: set[str] = set()
        self._timers: dict[str, threading.Timer] = {}

    @property
    def stream(self) -> Any:
        return self._stream if self._stream is not None else sys.stderr

    def __call__(self, event: ProgressEvent) -> None:
        if event.fraction is None:
            self._wait(event)
        elif _tty(self.stream):
            self._bar(event)
        elif not event.done and event.elapsed_s >= QUIET_S and event.title not in self._lines:
            self._lines.add(event.title)
            frac = event.fraction
            eta = event.elapsed_s * (1.0 - frac) / frac if frac > 0 else float("nan")
            eta_s = f"ETA {eta:.1f} s" if eta == eta else "ETA ?"
            print(
                f"tvflow: {event.title}: {event.stage}, {100 * frac:.0f}% after "
                f"{event.elapsed_s:.1f} s, {eta_s}",
                file=self.stream,
                flush=True,
            )
        elif event.done:
            self._lines.discard(event.title)

    def _bar(self, event: ProgressEvent) -> None:
        bar = self._bars.get(event.title)
        if bar is None and not event.done:
            if event.elapsed_s < QUIET_S:
                return
            from tqdm import tqdm

            bar = self._bars[event.title] = tqdm(
                total=100.0,
                desc=f"tvflow: {event.title}",
                file=self.stream,
                bar_format="{desc}: {percentage:5.1f}% |{bar:24}| {elapsed}, ETA {remaining}",
                mininterval=0.1,
            )
        if bar is None:
            return
        bar.n = 100.0 * (event.fraction or 0.0)
        bar.refresh()
        if event.done:
            bar.close()
            del self._bars[event.title]
            print(f"tvflow: {event.title}: done in {event.elapsed_s:.1f} s", file=self.stream)

    def _wait(self, event: ProgressEvent) -> None:
        if not event.done:
            timer = threading.Timer(QUIET_S, self._waited, args=(event.title,))
            timer.daemon = True
            self._timers[event.title] = timer
            timer.start()
            return
        if event.title in self._timers:
            self._timers.pop(event.title).cancel()
        if event.title in self._lines:
            self._lines.discard(event.title)
            if _tty(self.stream):
                print(f"tvflow: {event.title}: done in {event.elapsed_s:.1f} s", file=self.stream)

    def _waited(self, title: str) -> None:
        self._lines.add(title)
        print(f"tvflow: {title} (over {QUIET_S:g} s so far) ...", file=self.stream, flush=True)


@contextmanager
def kernel_progress(stream: Any = None):
    """Draw the kernels' progress while the block runs (then put back the previous receiver)."""
    previous = set_progress_callback(KernelProgress(stream))
    try:
        yield
    finally:
        set_progress_callback(previous)
