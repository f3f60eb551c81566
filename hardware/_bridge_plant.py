"""`BridgePlant`: a LabVIEW client over TCP as the plant the one `Runner` drives.

LabVIEW keeps the camera and the AOD; tvflow decides. Each `positions` message is a
frame: `observe` waits for the next one (the client thread that read it waits for the
reply), and `act` sends the reply, `scan` or `idle`, through the one safe-field gate
(`SafeField.refusal`, also the rig's). The `Runner` owns everything else, as for the
simulated sample and a rig: assignment, the controller, the calibration hook, the
pipeline (the next plan is made while LabVIEW scans), the records, the sinks and the stop
reasons. The TCP side (`BridgeServer`: threads, token, ownership, limits) only calls
`set_targets` and `reply_to` from its client threads.

Timing: a frame's time is when its message arrived (`Observation.time`, on a monotonic
clock); `sleep_until` does nothing, since the next frame comes when the client sends it.
Every decision runs against a budget (`decision_budget`, `cold_budget` until the first
one is done): a reply not ready by then is answered `error` by the client thread, and
while that decision runs on, further frames are answered `error` at once. The deadline of
the frame being decided is `deadline` (monotonic seconds), for controllers that plan to
it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from tvflow.core import ActOutcome, Goal, Observation, PlantClosed, scan_segments
from tvflow.core import points as checked_points

from ._errors import HardwareValueError
from ._protocol import (
    MAX_POINT_COUNT,
    TARGETS_STOP_RMS,
    clip,
    error_reply,
    idle_reply,
    scan_reply,
    short_repr,
)
from ._safe_field import SafeField
from ._validate import count, positive

log = logging.getLogger("tvflow.hardware.bridge")

DEFAULT_DECISION_BUDGET = 5.0
"""Longest a `positions` message waits for its decision [s] (then `error`)."""


@dataclass(frozen=True, eq=False)
class ServedTargets:
    """The `targets` message in force (one object per message: a new one is a new goal).

    Attributes:
        positions: the targets [µm] (M, 2); (0, 2) where the goal keys alone give the goal.
        goal: the message's goal (placement, pairs, paths, stages, zones), or None.
        keys: the goal keys as sent (JSON-ready, ``assign`` included), {} without.
        stop_rms: the stop RMS [µm] its goal's stages were built with.
    """

    positions: np.ndarray
    goal: Goal | None = None
    keys: dict = field(default_factory=dict)
    stop_rms: float = TARGETS_STOP_RMS


@dataclass(eq=False)
class _Frame:
    """One `positions` message waiting for its reply."""

    frame: int
    positions: np.ndarray
    served: ServedTargets
    time: float
    deadline: float
    done: threading.Event = field(default_factory=threading.Event)
    reply: dict | None = None
    expired: bool = False


class BridgePlant:
    """The LabVIEW client as a `tvflow.core.Plant` (see the module docstring). Thread-safe
    between the `Runner` (observe, act) and the server's client threads (set_targets,
    reply_to).

    Args:
        period: the feedback period Δt [s] (LabVIEW's frame interval).
        targets: initial targets [µm] (M, 2), or None until a `targets` message.
        scan_length: the path length put in `scan` replies [µm] (the controller's 2l).
        default_duration: used when a decision has no duration [s]; None: `period`.
        safe_field: no reply names a path outside it (default ±`COORDINATE_LIMIT_UM`).
        decision_budget: longest wait for one decision [s]; an overrun answers `error`,
            and while it runs on, later frames answer `error` at once.
        cold_budget: the budget until the first decision is done (kernel compilation and
            step-map builds take seconds) [s].
        max_points: most targets / positions accepted.
    """

    def __init__(
        self,
        *,
        period: float,
        targets=None,
        scan_length: float = 15.54,
        default_duration: float | None = None,
        safe_field: SafeField | None = None,
        decision_budget: float = DEFAULT_DECISION_BUDGET,
        cold_budget: float = 300.0,
        max_points: int = MAX_POINT_COUNT,
    ) -> None:
        self.period = positive(period, "period")
        self.max_points = count(max_points, "max_points", minimum=1)
        self.safe_field = SafeField.limit() if safe_field is None else SafeField.of(safe_field)
        self.scan_length = positive(scan_length, "scan_length")
        self.default_duration = positive(default_duration or period, "default_duration")
        self.decision_budget = positive(decision_budget, "decision_budget")
        self.cold_budget = max(self.decision_budget, positive(cold_budget, "cold_budget"))
        self._cond = threading.Condition()
        self._served = None if targets is None else ServedTargets(self._points(targets, "targets"))
        self._observed: ServedTargets | None = None
        self._pending: _Frame | None = None  # arrived, not yet observed
        self._current: _Frame | None = None  # observed, not yet acted on
        self._warm = False
        self._closed = False
        self._t0 = time.monotonic()
        self.refused_scans = 0
        """Decisions whose path left the safe field (answered `idle`)."""
        self.overruns = 0
        """Frames answered `error` because their decision ran past the budget or was busy."""
        self.frames = 0
        """`positions` messages handed to the `Runner`."""

    # -- the client threads --------------------------------------------------------------
    def _points(self, value, name: str) -> np.ndarray:
        return checked_points(
            name, value, min_rows=1, max_rows=self.max_points, error=HardwareValueError
        )

    @property
    def targets(self) -> np.ndarray | None:
        """The targets in force [µm] (M, 2), or None before any."""
        with self._cond:
            return None if self._served is None else self._served.positions

    @property
    def served(self) -> ServedTargets | None:
        """The targets message of the frame observed last (what the `Runner` steers that
        step to), or None before the first: a recorder notes each new one."""
        with self._cond:
            return self._observed

    def set_targets(self, targets, goal: Goal | None = None, keys: dict | None = None) -> None:
        """New targets (a `targets` message) [µm] (M, 2), and its goal as a
        `tvflow.core.Goal` (placement, pairs, paths, stages, zones: the `Runner` steers
        to it) with its `keys` as sent (JSON-ready, for the record); either of targets
        and goal may be None when the other gives the goal. HardwareValueError when they
        are bad."""
        if targets is None and goal is None:
            raise HardwareValueError("a targets message needs positions or goal keys")
        arr = np.zeros((0, 2)) if targets is None else self._points(targets, "targets")
        served = ServedTargets(arr, goal, dict(keys or {}))
        with self._cond:
            self._served = served
            self._cond.notify_all()

    def wait_for_targets(self, timeout: float | None = None) -> np.ndarray | None:
        """Block until there are targets (None after `timeout` [s] or once closed)."""
        end = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._served is None and not self._closed:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self._cond.wait(0.2 if left is None else min(left, 0.2))
            return None if self._served is None else self._served.positions

    def reply_to(self, frame: int, positions) -> dict:
        """The reply to one `positions` message: waits for the `Runner`'s decision (at most
        the budget) and returns `scan`, `idle` or `error`."""
        with self._cond:
            served = self._served
        if served is None:
            return error_reply("no targets yet: send a 'targets' message first")
        targets, goal = served.positions, served.goal
        try:
            pos = checked_points("positions", positions, error=HardwareValueError)
        except HardwareValueError as exc:
            return error_reply(f"cannot decide on frame {frame}: {exc}")
        if len(pos) > self.max_points:
            return error_reply(f"positions has {len(pos)} points (at most {self.max_points})")
        if goal is not None:
            try:  # the goal's bead indices against this frame's beads, naming the key
                goal.check(len(pos))
            except ValueError as exc:
                return error_reply(clip(f"cannot decide on frame {frame}: {exc}", 400))
        if goal is None and len(pos) != len(targets):
            return error_reply(
                f"cannot decide on frame {frame}: {len(pos)} positions but {len(targets)} targets"
            )
        budget = self.decision_budget if self._warm else self.cold_budget
        now = time.monotonic()
        request = _Frame(frame, pos, served, now - self._t0, now + budget)
        with self._cond:
            if self._closed:
                return error_reply(f"cannot decide on frame {frame}: the server is stopping")
            if self._pending is not None or self._current is not None:
                self.overruns += 1
                return error_reply(
                    f"cannot decide on frame {frame} within {budget:g} s: an earlier decision "
                    "is still running past its budget"
                )
            self._pending = request
            self._cond.notify_all()
        if request.done.wait(budget):
            assert request.reply is not None
            return request.reply
        with self._cond:
            if request.done.is_set():  # answered just now
                assert request.reply is not None
                return request.reply
            request.expired = True
            self.overruns += 1
        return error_reply(f"cannot decide on frame {frame}: over its {budget:g} s budget")

    # -- the Plant protocol (the Runner's thread) ---------------------------------------
    @property
    def half_length(self) -> float:
        """l [µm], half the scan path length of the replies."""
        return 0.5 * self.scan_length

    @property
    def deadline(self) -> float | None:
        """When the frame being decided must be answered (time.monotonic() s), or None."""
        with self._cond:
            return None if self._current is None else self._current.deadline

    def now(self) -> float:
        """Seconds since the plant was made (monotonic)."""
        return time.monotonic() - self._t0

    def sleep_until(self, t: float) -> None:
        """Nothing: the next frame comes when the client sends it."""

    def observe(self) -> Observation:
        """Wait for the next `positions` message (PlantClosed once `close()` is called)."""
        with self._cond:
            while self._pending is None:
                if self._closed:
                    raise PlantClosed("the bridge was closed")
                self._cond.wait(0.2)  # short waits: signals reach the main thread
            frame, self._pending = self._pending, None
            self._current = frame
            self._observed = frame.served
            self.frames += 1
        served = frame.served
        return Observation(
            positions=frame.positions, time=frame.time, targets=served.positions, goal=served.goal
        )

    def act(self, decision, *, decision_time: float = 0.0, during=None) -> ActOutcome:
        """Send the reply to the frame observed last (through the safe-field gate); then
        run `during` (the next plan, while LabVIEW scans)."""
        with self._cond:
            frame, self._current = self._current, None
        if frame is None:
            raise RuntimeError("BridgePlant.act without an observed frame")
        reply, warnings = self._reply(frame.frame, decision)
        with self._cond:
            self._warm = True
            late = frame.expired
            if not late:
                frame.reply = reply
                frame.done.set()
        if late:
            warnings += (f"the decision on frame {frame.frame} came after its budget: dropped",)
        busy = self.now() - frame.time
        if during is not None:
            during()
        return ActOutcome(
            applied=reply["type"] == "scan" and not late,
            busy=busy,
            warnings=warnings,
        )

    def stop(self) -> None:
        """Nothing to blank: LabVIEW owns the laser (it idles without a `scan`)."""

    def close(self) -> None:
        """Stop serving: a waiting `observe` raises PlantClosed, waiting clients get
        `error`, and new frames are refused."""
        with self._cond:
            self._closed = True
            for f in (self._pending, self._current):
                if f is not None and not f.done.is_set():
                    f.reply = error_reply(f"cannot decide on frame {f.frame}: the server stopped")
                    f.done.set()
            self._pending = None
            self._cond.notify_all()

    def summary_extra(self) -> dict:
        """The bridge's own `--json` keys."""
        return {
            "bridge_frames": int(self.frames),
            "bridge_refused_scans": int(self.refused_scans),
            "bridge_overruns": int(self.overruns),
        }

    # -- the reply -----------------------------------------------------------------------
    def _reply(self, frame: int, decision) -> tuple[dict, tuple[str, ...]]:
        """(`scan` / `idle` / `error` reply, warnings) for a decision."""
        path = getattr(decision, "path", None)
        if path is None:
            return idle_reply(frame), ()
        try:
            program = scan_segments(decision, default_duration=self.default_duration)
            rows = np.array([g.path.reshape(3) for g in program], dtype=np.float64)
            durations = [float(g.duration) for g in program]
        except (AttributeError, TypeError, ValueError):
            return error_reply(f"controller returned an invalid path {short_repr(path)}"), ()
        if not (np.isfinite(rows).all() and all(math.isfinite(d) and d > 0 for d in durations)):
            return error_reply(f"controller returned an invalid path {short_repr(path)}"), ()
        rows[:, 2] %= 2 * math.pi
        reason = self.safe_field.refusal(rows, length=self.scan_length)
        if reason is not None:
            self.refused_scans += 1
            reason = clip(f"scan refused: {reason}", 300)
            log.warning("frame %d: %s", frame, reason)
            return idle_reply(frame, reason), (reason,)
        segments = [
            {"centre": (r[0], r[1]), "angle": r[2], "length": self.scan_length, "duration": d}
            for r, d in zip(rows, durations, strict=True)
        ]
        first = segments[0]
        return scan_reply(
            frame,
            first["centre"],
            first["angle"],
            self.scan_length,
            durations[0],
            segments=segments if len(segments) > 1 else None,
        ), ()
