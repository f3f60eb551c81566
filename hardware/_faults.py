"""Injected faults of the simulated microscope (`[hardware.sim.faults]`).

Each rate is a probability in [0, 1], drawn independently from the faults' own random
stream (`seed`), so that a faulty run is reproducible and the beads' motion and the camera
noise are the same as without faults:

- `camera_error_rate`: a snap raises `HardwareGlitch` (a dropped frame);
- `blank_frame_rate`: the frame shows no bead (a blank or saturated frame);
- `lost_bead_rate`: each bead is left out of the frame on its own (out of focus, merged);
- `scanner_error_rate`: applying a program raises `HardwareGlitch`; the scanner blanks.

and one delay, not a rate: `slow_writer_s`, seconds added to every frame write of
`tvflow run --frames` (a slow disk: the writer falls behind and frames are dropped, never
the loop slowed).

Faults apply from the first frame a rig takes once they are set (`tvflow run` sets them
after calibrating on the clean rig). A rig whose first frames show too few beads cannot
start tracking: that is a glitch, and `max_glitches` of them end the run (exit 1).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from ._errors import HardwareValueError
from ._validate import count, in_range


class FaultKind(str, enum.Enum):
    """What an injected fault did."""

    CAMERA_ERROR = "camera_error"
    """A snap raised a `HardwareGlitch`."""
    BLANK_FRAME = "blank_frame"
    """A frame came back without beads."""
    LOST_BEAD = "lost_bead"
    """A bead was missing from a frame."""
    SCANNER_ERROR = "scanner_error"
    """An applied program raised a `HardwareGlitch` (laser blanked)."""


@dataclass(frozen=True)
class SimFaults:
    """Fault rates of the simulated microscope, each a probability in [0, 1].

    Attributes:
        camera_error_rate: per snap, a `HardwareGlitch`.
        blank_frame_rate: per snap, a frame without beads.
        lost_bead_rate: per bead and snap, the bead is missing from the frame.
        scanner_error_rate: per applied program, a `HardwareGlitch` (laser blanked).
        seed: the faults' random stream; None derives it from the microscope's seed.
        slow_writer_s: seconds added to every frame write (`--frames`), ≥ 0.
    """

    camera_error_rate: float = 0.0
    blank_frame_rate: float = 0.0
    lost_bead_rate: float = 0.0
    scanner_error_rate: float = 0.0
    seed: int | None = None
    slow_writer_s: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "camera_error_rate",
            "blank_frame_rate",
            "lost_bead_rate",
            "scanner_error_rate",
        ):
            object.__setattr__(
                self, name, in_range(getattr(self, name), f"faults.{name}", 0.0, 1.0)
            )
        if self.seed is not None:
            object.__setattr__(self, "seed", count(self.seed, "faults.seed"))
        object.__setattr__(
            self,
            "slow_writer_s",
            in_range(self.slow_writer_s, "faults.slow_writer_s", 0.0, math.inf),
        )

    @property
    def active(self) -> bool:
        """Whether any rate is above 0."""
        return any(
            r > 0
            for r in (
                self.camera_error_rate,
                self.blank_frame_rate,
                self.lost_bead_rate,
                self.scanner_error_rate,
            )
        )


class FaultInjector:
    """Draws the faults of one simulated rig and counts them (`counts`, by `FaultKind`)."""

    def __init__(self, faults: SimFaults, *, seed: int = 0, grace_frames: int = 0) -> None:
        if not isinstance(faults, SimFaults):
            raise HardwareValueError(f"faults must be SimFaults, got {type(faults).__name__}")
        self.faults = faults
        self.rng = np.random.default_rng(faults.seed if faults.seed is not None else seed)
        self.counts: dict[str, int] = {k.value: 0 for k in FaultKind}
        self.grace_frames = count(grace_frames, "grace_frames")
        self.frames = 0

    def next_frame(self) -> bool:
        """Count one snap; whether faults apply to it (False during the grace frames)."""
        self.frames += 1
        return self.frames > self.grace_frames

    def _hit(self, rate: float, kind: FaultKind) -> bool:
        if rate <= 0.0:
            return False
        hit = bool(self.rng.random() < rate)
        if hit:
            self.counts[kind.value] += 1
        return hit

    def camera_error(self) -> bool:
        return self._hit(self.faults.camera_error_rate, FaultKind.CAMERA_ERROR)

    def blank_frame(self) -> bool:
        return self._hit(self.faults.blank_frame_rate, FaultKind.BLANK_FRAME)

    def visible(self, bead_count: int) -> np.ndarray:
        """Which beads appear in this frame, shape (bead_count,) bool."""
        rate = self.faults.lost_bead_rate
        if rate <= 0.0 or bead_count == 0:
            return np.ones(bead_count, dtype=bool)
        lost = self.rng.random(bead_count) < rate
        self.counts[FaultKind.LOST_BEAD.value] += int(lost.sum())
        return ~lost

    def scanner_error(self) -> bool:
        return self._hit(self.faults.scanner_error_rate, FaultKind.SCANNER_ERROR)
