"""The closed loop on a rig: frame → detection → tracking → decision → scan → record.

`Runner` owns timing, cancellation and sinks (as pymmcore-plus's runner does for its
engine). Cycle k starts at t_k on the rig's clock:

1. snap a frame, detect the beads, track N identities;
2. ask the controller (`propose(positions, targets)` → `.path`, `.duration`), timing it;
   on a virtual clock the decision time is charged as elapsed time (or a fixed
   `decision_latency`), because particles diffuse while the computer thinks;
3. scan the chosen path for its duration (no path: the laser stays off) and wait for it;
4. record, and wait for t_{k+1} = max(t_k + period, end of the scan). A cycle whose
   decision plus scan (from the moment the frame is in) outlasts the period is an
   overrun, counted and reported.

Whatever ends the run (the step budget, a target RMS, a wall-clock timeout, Ctrl-C, an
error) the laser is blanked, the camera stopped, and every sink gets `on_end` to flush.
`HardwareGlitch` (a dropped frame, a first frame with the wrong bead count) skips the
cycle; `max_glitches` in a row end the run with an error.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import IO, Protocol

import numpy as np

from ._camera import Camera, Frame
from ._detect import Detection, Detector
from ._errors import FieldError, HardwareGlitch, HardwareTimeout, HardwareValueError
from ._program import ScanProgram
from ._scanner import Scanner
from ._tracking import Tracker
from ._validate import count, in_range, points, positive


@dataclass(frozen=True)
class RunnerSettings:
    """How the loop runs.

    Attributes:
        period: the feedback period Δt [s].
        max_steps: cycles to run (decisions made).
        stop_rms: stop once the detected RMS to the targets is below this [µm]; 0 = never.
        timeout: wall-clock limit for the whole run [s]; None = none.
        power: laser power fraction for every scan.
        decision_latency: on a virtual clock, the decision time charged [s]; None charges
            the measured wall time (the lab's truth), a number makes runs reproducible.
        max_jump: tracking gate [µm] (largest move between frames).
        max_glitches: consecutive glitches that end the run.
        scan_slack: extra wait beyond a scan's duration before it counts as hung [s].
    """

    period: float
    max_steps: int = 100
    stop_rms: float = 0.0
    timeout: float | None = None
    power: float = 1.0
    decision_latency: float | None = None
    max_jump: float = 6.0
    max_glitches: int = 5
    scan_slack: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "period", positive(self.period, "period"))
        object.__setattr__(self, "max_steps", count(self.max_steps, "max_steps", minimum=1))
        object.__setattr__(self, "stop_rms", in_range(self.stop_rms, "stop_rms", 0.0, math.inf))
        if self.timeout is not None:
            object.__setattr__(self, "timeout", positive(self.timeout, "timeout"))
        object.__setattr__(self, "power", in_range(self.power, "power", 0.0, 1.0))
        if self.decision_latency is not None:
            object.__setattr__(
                self,
                "decision_latency",
                in_range(self.decision_latency, "decision_latency", 0.0, math.inf),
            )
        object.__setattr__(self, "max_jump", positive(self.max_jump, "max_jump"))
        object.__setattr__(
            self, "max_glitches", count(self.max_glitches, "max_glitches", minimum=1)
        )
        object.__setattr__(self, "scan_slack", positive(self.scan_slack, "scan_slack"))


@dataclass(frozen=True, eq=False)
class CycleRecord:
    """One cycle of the loop.

    Attributes:
        step: 0, 1, ...
        time: rig clock when the frame was taken [s].
        frame: the camera frame.
        detection: what the detector found.
        positions: tracked positions given to the controller [µm] (N, 2).
        stale: beads not seen this frame (their last position was used), (N,) bool.
        targets: [µm] (M, 2).
        decision: the controller's decision object.
        program: the scan applied, or None.
        decision_ms: decision wall time [ms].
        cycle_s: rig time from this frame to the next cycle's start [s].
        overrun: decision + scan outlasted the period.
        rms: RMS distance of the tracked positions to the targets, optimal assignment [µm].
        true_positions: the sample's true positions at the frame (simulated rigs), or None.
        rms_true: RMS of the true positions to the targets [µm], or NaN.
        warnings: detection and tracking warnings.
    """

    step: int
    time: float
    frame: Frame
    detection: Detection
    positions: np.ndarray
    stale: np.ndarray
    targets: np.ndarray
    decision: object
    program: ScanProgram | None
    decision_ms: float
    cycle_s: float
    overrun: bool
    rms: float
    true_positions: np.ndarray | None
    rms_true: float
    warnings: tuple[str, ...]


@dataclass(frozen=True)
class RunSummary:
    """How a run went.

    Attributes:
        reason: "max_steps", "stop_rms", "timeout", "interrupted" or "error".
        error: the error message when reason == "error".
        steps: cycles completed.
        stalled_steps: cycles with no scan.
        overruns: cycles whose decision + scan outlasted the period.
        glitches: cycles skipped by a `HardwareGlitch`.
        rig_time_s: rig clock from the first frame to the end [s].
        wall_time_s: wall time of the run [s].
        decision_ms_median, decision_ms_max: decision wall times [ms].
        detection_ms_median: detection wall time [ms].
        rms_history_um: detected RMS per cycle [µm].
        rms_true_history_um: true RMS per cycle [µm] (simulated rigs; else empty).
        warning_count: detection and tracking warnings over the run.
    """

    reason: str
    error: str | None
    steps: int
    stalled_steps: int
    overruns: int
    glitches: int
    rig_time_s: float
    wall_time_s: float
    decision_ms_median: float
    decision_ms_max: float
    detection_ms_median: float
    rms_history_um: tuple[float, ...] = field(default=())
    rms_true_history_um: tuple[float, ...] = field(default=())
    warning_count: int = 0

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


class Sink(Protocol):
    """Receives the run as it happens (a recorder, a live viewer)."""

    def on_start(self, runner: Runner) -> None: ...

    def on_step(self, record: CycleRecord) -> None: ...

    def on_end(self, summary: RunSummary) -> None: ...


def rms_to_targets(positions: np.ndarray, targets: np.ndarray) -> float:
    """RMS particle–target distance under the optimal (Hungarian) assignment [µm]."""
    from scipy.optimize import linear_sum_assignment

    if len(positions) == 0 or len(targets) == 0:
        return math.nan
    d2 = np.sum((positions[:, None, :] - targets[None, :, :]) ** 2, axis=2)
    r, c = linear_sum_assignment(d2)
    return float(np.sqrt(d2[r, c].mean()))


class Runner:
    """The closed loop (see the module docstring).

    Args:
        camera: a `Camera`.
        scanner: a calibrated `Scanner`.
        controller: anything with `propose(positions, targets)` returning `.path`
            ((3,) or None) and `.duration` [s].
        targets: [µm] (N, 2); N beads are tracked.
        detector: a `Detector`; None: one with the scanner's calibration.
        settings: `RunnerSettings`.
        flow: `FlowParams` for the scan programs (length, frequency, amplitude); None: the
            paper's.
        clock: the rig clock (a sim's clock); None: the scanner's.
        truth: optional callable returning the true positions (simulated rigs).
        sinks: `Sink`s.
    """

    def __init__(
        self,
        camera: Camera,
        scanner: Scanner,
        controller,
        targets,
        *,
        detector: Detector | None = None,
        settings: RunnerSettings,
        flow=None,
        clock=None,
        truth=None,
        sinks=(),
    ) -> None:
        if not callable(getattr(controller, "propose", None)):
            raise HardwareValueError(
                f"controller must have propose(positions, targets), got {type(controller).__name__}"
            )
        self.camera = camera
        self.scanner = scanner
        self.controller = controller
        self.targets = points(targets, "targets")
        if detector is None:
            detector = Detector(scanner.calibration)
        self.detector = detector
        self.settings = settings
        self.flow = flow
        self.clock = clock or scanner._clock
        self.truth = truth
        self.sinks = list(sinks)
        self._expected = None  # where the beads should be at the next frame
        self.summary: RunSummary | None = None
        if detector.expected_count is None:
            detector.expected_count = len(self.targets)

    def run(self) -> RunSummary:
        """Run the loop; the laser is off and the sinks flushed however it ends.

        KeyboardInterrupt and errors propagate after the cleanup; `self.summary` holds
        what was done either way.
        """
        s = self.settings
        clock = self.clock
        tracker = Tracker(len(self.targets), max_jump=s.max_jump)
        self._expected = None
        wall0 = time.perf_counter()
        t0 = clock.now()
        stats = _Stats()
        reason, error = "max_steps", None
        for sink in self.sinks:
            sink.on_start(self)
        try:
            self.scanner.blank()
            self.camera.start()
            t_next = t0
            glitches_in_row = 0
            step = 0
            while step < s.max_steps:
                if s.timeout is not None and time.perf_counter() - wall0 > s.timeout:
                    reason = "timeout"
                    break
                clock.sleep_until(t_next)
                t_frame = clock.now()
                try:
                    record = self._cycle(step, tracker, t_frame)
                except HardwareGlitch:
                    stats.glitches += 1
                    glitches_in_row += 1
                    if glitches_in_row >= s.max_glitches:
                        raise
                    stats.warnings += 1
                    t_next = max(t_frame, clock.now())
                    continue
                glitches_in_row = 0
                t_next = t_frame + record.cycle_s
                stats.add(record)
                for sink in self.sinks:
                    sink.on_step(record)
                step += 1
                if s.stop_rms > 0 and record.rms < s.stop_rms:
                    reason = "stop_rms"
                    break
        except KeyboardInterrupt:
            reason = "interrupted"
            raise
        except BaseException as exc:
            reason, error = "error", f"{type(exc).__name__}: {exc}"
            raise
        finally:
            try:
                self.scanner.blank()
            finally:
                try:
                    self.camera.stop()
                finally:
                    self.summary = stats.summary(
                        reason, error, clock.now() - t0, time.perf_counter() - wall0
                    )
                    for sink in self.sinks:
                        sink.on_end(self.summary)
        return self.summary

    def _cycle(self, step: int, tracker: Tracker, t_frame: float) -> CycleRecord:
        s = self.settings
        clock = self.clock
        frame = self.camera.snap()
        t_seen = clock.now()  # the frame is in: decision and scan run from here
        truth = None if self.truth is None else np.asarray(self.truth(), dtype=np.float64)
        detection = self.detector.detect(frame)
        positions, stale, track_warnings = tracker.update(detection, self._expected)
        w0 = time.perf_counter()
        decision = self.controller.propose(positions, self.targets)
        decision_s = time.perf_counter() - w0
        clock.charge(decision_s if s.decision_latency is None else s.decision_latency)
        path = getattr(decision, "path", None)
        program = None
        refused: tuple[str, ...] = ()
        if path is not None:
            duration = float(getattr(decision, "duration", None) or s.period)
            program = ScanProgram.from_path(
                path, duration=duration, params=self.flow, power=s.power
            )
            try:
                self.scanner.apply(program)
            except FieldError as exc:  # refused, laser off: the loop goes on without it
                refused = (f"scan refused: {exc}",)
                program = None
            else:
                if not self.scanner.wait(timeout=program.duration + s.scan_slack):
                    raise HardwareTimeout(
                        f"scan did not finish within {program.duration + s.scan_slack:g} s"
                    )
        # The controller's prediction guides the next frame's tracking (when it has one,
        # and only if the scan really ran).
        predicted = getattr(decision, "predicted_positions", None)
        self._expected = predicted if program is not None and predicted is not None else None
        busy = clock.now() - t_seen
        cycle = max(s.period, clock.now() - t_frame)
        return CycleRecord(
            step=step,
            time=t_frame,
            frame=frame,
            detection=detection,
            positions=positions,
            stale=stale,
            targets=self.targets,
            decision=decision,
            program=program,
            decision_ms=decision_s * 1e3,
            cycle_s=cycle,
            overrun=busy > s.period * (1 + 1e-9),
            rms=rms_to_targets(positions, self.targets),
            true_positions=truth,
            rms_true=math.nan if truth is None else rms_to_targets(truth, self.targets),
            warnings=detection.warnings + track_warnings + refused,
        )


class _Stats:
    def __init__(self) -> None:
        self.steps = self.stalled = self.overruns = self.glitches = self.warnings = 0
        self.decision_ms: list[float] = []
        self.detection_ms: list[float] = []
        self.rms: list[float] = []
        self.rms_true: list[float] = []

    def add(self, r: CycleRecord) -> None:
        self.steps += 1
        self.stalled += r.program is None
        self.overruns += r.overrun
        self.warnings += len(r.warnings)
        self.decision_ms.append(r.decision_ms)
        self.detection_ms.append(r.detection.elapsed_ms)
        self.rms.append(r.rms)
        if r.true_positions is not None:
            self.rms_true.append(r.rms_true)

    def summary(self, reason, error, rig_time, wall_time) -> RunSummary:
        return RunSummary(
            reason=reason,
            error=error,
            steps=self.steps,
            stalled_steps=self.stalled,
            overruns=self.overruns,
            glitches=self.glitches,
            rig_time_s=float(rig_time),
            wall_time_s=float(wall_time),
            decision_ms_median=_median(self.decision_ms),
            decision_ms_max=max(self.decision_ms, default=math.nan),
            detection_ms_median=_median(self.detection_ms),
            rms_history_um=tuple(self.rms),
            rms_true_history_um=tuple(self.rms_true),
            warning_count=self.warnings,
        )


def _median(values) -> float:
    return float(np.median(values)) if values else math.nan


class JsonlSink:
    """Writes one JSON line per cycle (positions, path, timings) and the summary last.

    Each line is flushed as written, so a crash or Ctrl-C loses nothing already done.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.fspath(path)
        self._fh: IO[str] | None = None

    def on_start(self, runner: Runner) -> None:
        self._fh = open(self.path, "w", encoding="utf-8")
        self._write(
            {
                "type": "start",
                "targets": runner.targets.tolist(),
                "period_s": runner.settings.period,
                "max_steps": runner.settings.max_steps,
            }
        )

    def on_step(self, r: CycleRecord) -> None:
        p = r.program
        self._write(
            {
                "type": "step",
                "step": r.step,
                "time_s": r.time,
                "positions_um": r.positions.tolist(),
                "stale": r.stale.tolist(),
                "detected": r.detection.count,
                "path": None if p is None else [p.centre[0], p.centre[1], p.angle],
                "duration_s": 0.0 if p is None else p.duration,
                "decision_ms": r.decision_ms,
                "detection_ms": r.detection.elapsed_ms,
                "overrun": r.overrun,
                "rms_um": r.rms,
                "rms_true_um": None if math.isnan(r.rms_true) else r.rms_true,
                "true_positions_um": None
                if r.true_positions is None
                else r.true_positions.tolist(),
                "warnings": list(r.warnings),
            }
        )

    def on_end(self, summary: RunSummary) -> None:
        if self._fh is None:
            return
        self._write({"type": "end", **summary.to_dict()})
        self._fh.close()
        self._fh = None

    def _write(self, obj: dict) -> None:
        assert self._fh is not None
        self._fh.write(json.dumps(obj, allow_nan=True) + "\n")
        self._fh.flush()


class MemorySink:
    """Keeps every record and the summary (tests, notebooks)."""

    def __init__(self) -> None:
        self.started = False
        self.records: list[CycleRecord] = []
        self.summary: RunSummary | None = None

    def on_start(self, runner: Runner) -> None:
        self.started = True

    def on_step(self, record: CycleRecord) -> None:
        self.records.append(record)

    def on_end(self, summary: RunSummary) -> None:
        self.summary = summary
