"""The `Plant` protocol: what the `Runner` drives, and what it hands back.

A plant observes (positions, true positions where known, the camera frame where there is
one, which beads were freshly seen, warnings), acts on a decision (scans, or idles), and
keeps a clock. The engine's `SimulatedSample` and `ReplayPlant` and the hardware's
`RigPlant` and `BridgePlant` implement it; all of them return these very classes (engine
and hardware both import `tvflow.core`, never each other).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ._goal_types import Goal


def frozen_array(a, dtype=np.float64) -> np.ndarray | None:
    """A read-only copy of `a` as `dtype` (None stays None): for the frozen dataclasses
    that hold arrays (observations, outcomes, records), so that nobody edits them."""
    if a is None:
        return None
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Observation:
    """What a plant sees at one frame.

    Attributes:
        positions: positions the controller decides on (detected, tracked) [µm], (N, 2).
        true_positions: the true positions [µm], (N, 2), where known (simulations); else None.
        fresh: per bead, True where it was detected in this frame (False: a stale, last
            known position), shape (N,); None when every position is fresh.
        frame: the camera image the positions came from, shape (H, W); None without a camera.
        pixel_to_sample: the affine map from camera pixels (column, row, 1) to sample µm,
            shape (2, 3), for drawing `frame` under the positions; None without a camera.
        warnings: detection and tracking problems, human-readable.
        detection_ms: detection wall time [ms], or None where nothing was detected.
        frame_time: when `frame` was exposed, on the plant's clock [s]: the camera's
            hardware or driver timestamp where it gives one; None without a camera.
        exposure: the exposure time of `frame` [s], or None.
        positions_time: when the beads were where `positions` says, on the plant's clock
            [s]: the middle of the exposure for a camera, the time the simulated sample
            sampled them under `[run] latency`; None: `time` less the `Runner`'s
            `RunParams.latency`. The `Runner` predicts positions this old forward through
            the scans that ran after it (latency compensation).
        time: the plant's clock at this observation, where the step's timing starts [s]
            (a served client's message arrived); None: the `Runner` reads `now()` just
            before `observe`.
        targets: the targets the plant was given with this frame [µm], (M, 2) (a LabVIEW
            client's `targets` message); None: the `Runner`'s own.
        goal: the goal beyond fixed targets the plant was given with this frame (a
            `Goal`: the goal keys of a client's `targets` message); None: the `Runner`'s.
    """

    positions: np.ndarray
    true_positions: np.ndarray | None = None
    fresh: np.ndarray | None = None
    frame: np.ndarray | None = None
    pixel_to_sample: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    detection_ms: float | None = None
    frame_time: float | None = None
    exposure: float | None = None
    time: float | None = None
    targets: np.ndarray | None = None
    goal: Goal | None = None
    positions_time: float | None = None

    def __post_init__(self) -> None:
        p = np.array(self.positions, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"Observation.positions must have shape (N, 2), got {p.shape}")
        p.setflags(write=False)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "true_positions", frozen_array(self.true_positions))
        object.__setattr__(self, "fresh", frozen_array(self.fresh, bool))
        object.__setattr__(self, "targets", frozen_array(self.targets))
        for name in ("time", "positions_time"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, float(getattr(self, name)))
        if self.frame is not None:
            f = np.asarray(self.frame)
            if f.flags.writeable:
                f = f.view()
                f.setflags(write=False)
            object.__setattr__(self, "frame", f)
        object.__setattr__(self, "pixel_to_sample", frozen_array(self.pixel_to_sample))
        object.__setattr__(self, "warnings", tuple(str(w) for w in self.warnings))

    @property
    def fresh_count(self) -> int:
        """How many beads were freshly detected in this frame."""
        if self.fresh is None:
            return len(self.positions)
        return int(np.count_nonzero(self.fresh))


@dataclass(frozen=True, eq=False)
class ActOutcome:
    """What acting on one decision did.

    Attributes:
        applied: True when a scan ran (False: the decision was idle, or the plant refused
            it; the laser stayed off).
        elapsed: how long the step lasted [s], observation to the next one; None: the
            `Runner` waits until max(period, the time the act took).
        busy: decision time plus scan time, from the moment the frame was in [s]; a step
            whose `busy` exceeds the period is an overrun. None: measured by the `Runner`.
        trajectory: true positions during the step [µm], shape (N, K, 2), where known.
        min_pair_distance: the smallest pair distance during the step [µm], where known.
        warnings: why a scan was refused, and other problems.
        program: what the plant applied (for viewers: e.g. a hardware `ScanProgram`).
        peak_temperature_rise: the largest temperature rise any particle saw during the
            step [K], where the plant knows it (the simulated sample does), else None.
        scan_start: when the scan began, on the plant's clock [s] (a rig's waveform
            start); None: the step's time plus the charged decision time (the simulated
            sample's timeline). Latency compensation integrates the scan from here.
    """

    applied: bool
    elapsed: float | None = None
    busy: float | None = None
    trajectory: np.ndarray | None = None
    min_pair_distance: float | None = None
    warnings: tuple[str, ...] = ()
    program: object | None = None
    peak_temperature_rise: float | None = None
    scan_start: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "trajectory", frozen_array(self.trajectory))
        object.__setattr__(self, "warnings", tuple(str(w) for w in self.warnings))
        mpd = self.min_pair_distance
        if mpd is not None:
            mpd = float(mpd)
            object.__setattr__(self, "min_pair_distance", mpd if math.isfinite(mpd) else None)


class Plant(Protocol):
    """What the `Runner` drives: the simulated sample, a rig, or a recorded run.

    Optional members, used where present:
        start(), stop(): called once before the first observation and once however the
            run ends (blank the laser, stop the camera); `stop` must be safe to call twice.
        glitch_errors: a tuple of exception types that, besides `PlantGlitch` (always),
            mark a recoverable glitch (a dropped frame): the `Runner` skips the step and
            observes again.
        half_length: l [µm], when the controller has no flow model to say.
        exhausted: True when the plant has nothing more to show (a replay at the end of
            its recording): the `Runner` stops with `StopReason.END_OF_RECORD`.
    """

    period: float
    """The feedback period Δt [s]."""

    def now(self) -> float:
        """The plant's clock [s] (simulated time, the rig's clock, the recorded time)."""
        ...

    def sleep_until(self, t: float) -> None:
        """Wait (laser off) until the clock reads `t` [s]; no-op when it is past."""
        ...

    def observe(self) -> Observation:
        """Take one frame and say where the beads are (may raise a glitch)."""
        ...

    def act(
        self,
        decision: Any,
        *,
        decision_time: float,
        during: Callable[[], float] | None = None,
    ) -> ActOutcome:
        """Charge `decision_time` [s] (laser off), then apply `decision` (may raise a glitch).

        `decision` has `.path` ((3,) [cx µm, cy µm, θ rad] or None), `.duration` [s] and
        `.scan_count`, `.segments` (`ScanSegment`s, read with `scan_segments`) and usually
        `.predicted_positions` (N, 2).

        `during` (the `Runner` always passes it, None unless pipelined): a callable that a
        plant which can overlap computation with the scan runs once the scan has started
        (a pipelined `Runner` decides the next step there); it returns the seconds it is
        charged, and the next frame waits for max(scan, those). A plant that cannot
        overlap ignores it, and the `Runner` then runs it itself after `act`.
        """
        ...
