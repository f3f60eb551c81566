"""A one-line progress bar on a terminal (a sink of both the engine loop and the rig runner)."""

from __future__ import annotations

import sys
import time


class ProgressSink:
    """Redraws ``step k/N  RMS x µm  [#####.....]`` on stdout, only when it is a terminal.

    Args:
        total: the step budget.
        label: text in front of the bar.
        stream: where to draw (default stdout).
    """

    def __init__(self, total: int, *, label: str = "", stream=None) -> None:
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream or sys.stdout
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self._t0 = time.perf_counter()
        self._drawn = False

    def on_start(self, _start) -> None:
        self._t0 = time.perf_counter()

    def on_step(self, record) -> None:
        if not self.enabled:
            return
        rms = record.rms  # true where the plant knows it
        k = record.step + 1
        width = 28
        fill = min(width, round(width * k / self.total))
        bar = "#" * fill + "." * (width - fill)
        line = (
            f"\r{self.label} step {k:4d}/{self.total}  RMS {rms:8.3f} µm  [{bar}]  "
            f"{time.perf_counter() - self._t0:6.1f} s"
        )
        self.stream.write(line)
        self.stream.flush()
        self._drawn = True

    def on_end(self, _result) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
