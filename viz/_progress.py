"""A progress bar of a run on a terminal (a sink of the `Runner`, for any plant), by tqdm."""

from __future__ import annotations

import sys
from typing import Any


class ProgressSink:
    """Draws ``label step k/N  RMS x µm |#####     | 00:03`` in place, only on a terminal.

    Args:
        total: the step budget.
        label: text in front of the bar.
        stream: where to draw (default stdout).
    """

    def __init__(self, total: int, *, label: str = "", stream: Any = None) -> None:
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream or sys.stdout
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self._bar: Any = None

    def on_start(self, _start: Any) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        self._bar = tqdm(
            total=self.total,
            desc=f"{self.label} step {0:4d}/{self.total}",
            file=self.stream,
            bar_format="{desc} |{bar:28}| {elapsed}",
            mininterval=0.0,
            leave=True,
        )

    def on_step(self, record: Any) -> None:
        if self._bar is None:
            return
        k = record.step + 1
        rms = record.rms  # true where the plant knows it
        self._bar.set_description_str(
            f"{self.label} step {k:4d}/{self.total}  RMS {rms:8.3f} µm", refresh=False
        )
        self._bar.update(1)

    def on_end(self, _result: Any) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
