"""Bounded per-step histories for long sessions (8 h at 20 Hz is 576,000 steps).

The Runner streams every record to its sinks (JSONL, rerun) and keeps in memory only
what these hold: a series of at most `capacity` entries. While a run is shorter than
that, every step is kept; after, the series is decimated: every other entry is dropped
and only every `stride`-th new step is kept, so the kept steps stay evenly spaced over
the whole run (steps 0, stride, 2·stride, ...).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Generic, TypeVar

from tvflow.core import count

T = TypeVar("T")

RECORDS_KEPT = 2048
"""Step records a `Runner` keeps in memory (about 3.6 KiB each); `--json` histories come
from them, decimated beyond this many steps (the JSONL holds every step)."""
RMS_KEPT = 1 << 16
"""RMS values a `Runner` keeps (8 bytes each): `rms_history_um` is exact up to this many
steps."""


class Decimated(Generic[T]):
    """An evenly decimated series of at most `capacity` entries.

    Args:
        capacity: the most entries held (>= 2).
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = count("capacity", capacity, lo=2)
        self.stride = 1
        """Steps between kept entries (1 until the series first fills)."""
        self.count = 0
        """Entries appended so far (kept or not)."""
        self._items: list[T] = []

    def append(self, item: T) -> None:
        """Add the next step's entry (kept when its index is a multiple of `stride`)."""
        if self.count % self.stride == 0:
            if len(self._items) >= self.capacity:
                self._items = self._items[::2]
                self.stride *= 2
            if self.count % self.stride == 0:
                self._items.append(item)
        self.count += 1

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[T]:
        return iter(self._items)

    def __getitem__(self, i):
        return self._items[i]

    def to_list(self) -> list[T]:
        return list(self._items)
