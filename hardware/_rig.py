"""`RigPlant`: a rig (camera, detector, tracker, scanner) as a closed-loop plant.

It is a `tvflow.core.Plant` (`observe`, `act`, `now`, `sleep_until`, `period`, optional
`start`, `stop`, `glitch_errors`) and returns core's `Observation` and `ActOutcome`; it
never imports the engine: devices know no controller. The engine's `Runner` drives it and
owns the timing, the glitch and overrun policy, cancellation and the sinks.

One step on the rig's clock:

1. `observe`: snap a frame, detect the beads, track N identities (a bead not found
   keeps its last position and is marked stale);
2. the `Runner` asks the controller;
3. `act`: charge the decision time to the clock (a virtual clock advances; real time has
   already passed), compile the decision's path into a `ScanProgram`, scan it and wait
   for it (no path: the laser stays off). A path outside the safe field is refused with
   a warning, laser off, and the loop goes on. **Never blind:** when fewer than
   `min_fresh_fraction` of the beads were detected in this frame, no scan is applied
   (the laser stays blanked) and the step is a stalled, *blind* step with the reason;
   scanning resumes as soon as the beads are seen again;
4. the `Runner` waits until max(period, decision + scan) after the frame.

`HardwareGlitch` (a dropped frame, a first frame with the wrong bead count) is a
recoverable glitch; a scan that does not finish is a `HardwareTimeout` and ends the run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from tvflow.core import ActOutcome, Observation, scan_segments

from ._camera import Camera, Frame
from ._detect import Detector
from ._errors import FieldError, HardwareGlitch, HardwareTimeout
from ._program import ScanProgram
from ._safe_field import SafeField
from ._scanner import Scanner
from ._tracking import Tracker
from ._validate import count, in_range, positive


@dataclass(frozen=True)
class RigSettings:
    """How a rig acts on decisions.

    Attributes:
        period: the feedback period Δt [s].
        power: laser power fraction for every scan.
        max_jump: tracking gate [µm] (largest move between frames).
        scan_slack: extra wait beyond a scan's duration before it counts as hung [s].
        min_fresh_fraction: scan only when at least this fraction of the beads was
            detected in the current frame (0: always; 1: only with every bead seen).
        safe_field: a `SafeField` [µm, sample frame] no program may leave, on top of the
            scanner's calibrated field; None: the calibrated field alone.
    """

    period: float
    power: float = 1.0
    max_jump: float = 6.0
    scan_slack: float = 1.0
    min_fresh_fraction: float = 0.8
    safe_field: SafeField | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "period", positive(self.period, "period"))
        object.__setattr__(self, "power", in_range(self.power, "power", 0.0, 1.0))
        object.__setattr__(self, "max_jump", positive(self.max_jump, "max_jump"))
        object.__setattr__(self, "scan_slack", positive(self.scan_slack, "scan_slack"))
        object.__setattr__(
            self,
            "min_fresh_fraction",
            in_range(self.min_fresh_fraction, "min_fresh_fraction", 0.0, 1.0),
        )
        if self.safe_field is not None:
            object.__setattr__(self, "safe_field", SafeField.of(self.safe_field))


@dataclass(frozen=True)
class CycleTimes:
    """When each stage of one cycle happened, on the rig clock [s] (`tvflow bench latency`).

    Attributes:
        exposure_start: the frame's exposure began (`exposure_end` minus the exposure).
        exposure_end: the frame's timestamp (timestamps mark the end of the exposure).
        frame_available: `Camera.snap` returned the frame.
        positions: detection and tracking were done.
        decision: the decision was in (`act` was called, less the charged decision time on
            a virtual clock).
        waveform_start: the scan's waveform started (`Scanner.started_at`); NaN: no scan.
    """

    exposure_start: float
    exposure_end: float
    frame_available: float
    positions: float
    decision: float
    waveform_start: float


class RigPlant:
    """A camera, a detector, a tracker and a calibrated scanner, as a `Plant`.

    Args:
        camera: a `Camera`.
        scanner: a calibrated `Scanner`.
        bead_count: N, the beads to track (the targets' count).
        settings: `RigSettings`.
        detector: a `Detector`; None: one with the scanner's calibration. Its
            `expected_count` is set to `bead_count` where unset.
        flow: `FlowParams` for the scan programs (length, frequency, amplitude); None:
            the paper's.
        clock: the rig clock (a sim's clock); None: the scanner's.
        truth: optional callable returning the true positions (simulated rigs).
    """

    glitch_errors = (HardwareGlitch,)

    def __init__(
        self,
        camera: Camera,
        scanner: Scanner,
        *,
        bead_count: int,
        settings: RigSettings,
        detector: Detector | None = None,
        flow=None,
        clock=None,
        truth=None,
    ) -> None:
        self.camera = camera
        self.scanner = scanner
        self.bead_count = count(bead_count, "bead_count", minimum=1)
        self.settings = settings
        if detector is None:
            detector = Detector(scanner.calibration)
        if detector.expected_count is None:
            detector.expected_count = self.bead_count
        self.detector = detector
        self.flow = flow
        self.clock = clock or scanner._clock
        self.truth = truth
        self.tracker = Tracker(self.bead_count, max_jump=settings.max_jump)
        self._expected = None  # where the beads should be at the next frame
        self._t_seen = math.nan
        self._t_positions = math.nan
        self._frame: Frame | None = None
        self._frame_time = math.nan
        self.cycle_times: CycleTimes | None = None
        """The stages of the last cycle (frame to waveform start), or None before one."""
        self._fresh_count = self.bead_count
        self.blind_steps = 0
        """Steps that applied no scan because too few beads were seen."""
        self.refused_programs = 0
        """Programs refused because they left the safe field (laser off)."""
        self.unsafe_programs = 0
        """Programs outside the safe field that reached the scanner: always 0 (checked
        again after every accepted program, independently of the scanner's own check)."""
        self.scans_applied = 0

    def summary_extra(self) -> dict:
        """The rig's own `--json` keys: blind_steps, unsafe_programs, refused_programs,
        scans_applied, min_fresh_fraction."""
        return {
            "blind_steps": int(self.blind_steps),
            "unsafe_programs": int(self.unsafe_programs),
            "refused_programs": int(self.refused_programs),
            "scans_applied": int(self.scans_applied),
            "min_fresh_fraction": float(self.settings.min_fresh_fraction),
        }

    @property
    def period(self) -> float:
        """The feedback period Δt [s]."""
        return self.settings.period

    @property
    def half_length(self) -> float:
        """l [µm], half the scan path length of the programs."""
        from tvflow.kernels import FlowParams

        return float((self.flow or FlowParams()).half_length)

    # -- the Plant protocol --------------------------------------------------------------
    def start(self) -> None:
        """Laser off, camera on, tracking from scratch."""
        self.tracker = Tracker(self.bead_count, max_jump=self.settings.max_jump)
        self._expected = None
        self.scanner.blank()
        self.camera.start()

    def stop(self) -> None:
        """Laser off, camera stopped (safe to call twice)."""
        try:
            self.scanner.blank()
        finally:
            if self.camera.running:
                self.camera.stop()

    def now(self) -> float:
        return float(self.clock.now())

    def sleep_until(self, t: float) -> None:
        self.clock.sleep_until(t)

    def observe(self) -> Observation:
        """Snap, detect, track; the decision and scan are timed from here."""
        frame = self.camera.snap()
        age = time.monotonic() - frame.timestamp
        self._t_seen = self.clock.now()
        self._frame = frame
        # the frame's time on the rig clock: its own timestamp (hardware or driver) when
        # the camera counts on the rig clock, else as old as its monotonic timestamp says
        rig_clock = self.camera.timestamp_clock == "rig"
        self._frame_time = float(frame.timestamp) if rig_clock else self._t_seen - age
        truth = None if self.truth is None else np.asarray(self.truth(), dtype=np.float64)
        detection = self.detector.detect(frame)
        positions, stale, track_warnings = self.tracker.update(detection, self._expected)
        if truth is not None and len(truth) == len(positions):
            truth = truth[_pairing(positions, truth)]
        self._fresh_count = int(np.count_nonzero(~np.asarray(stale, dtype=bool)))
        self._t_positions = self.clock.now()
        return Observation(
            positions=positions,
            true_positions=truth,
            fresh=~np.asarray(stale, dtype=bool),
            frame=frame.image,
            pixel_to_sample=np.asarray(self.detector.affine.array, dtype=np.float64),
            warnings=tuple(detection.warnings) + tuple(track_warnings),
            detection_ms=float(detection.elapsed_ms),
            frame_time=self._frame_time,
            exposure=float(frame.exposure),
            # the beads were where the frame shows them at mid-exposure (the timestamp
            # marks its end): the `Runner` predicts them forward from there
            positions_time=self._frame_time - 0.5 * float(frame.exposure),
        )

    def act(self, decision, *, decision_time: float, during=None) -> ActOutcome:
        """Charge `decision_time` [s], then scan the decision's path for its duration.

        `during`, if given, is called once the scan has started (pipelined loops decide
        the next step then) and returns the seconds it is charged: on a virtual clock they
        pass before the wait for the scan's end; on a real clock they have passed already.
        """
        self.clock.charge(decision_time)
        t_decision = self.clock.now()
        t_start = math.nan
        path = getattr(decision, "path", None)
        program = None
        refused: tuple[str, ...] = ()
        if path is not None:
            refused = self._blind()
        if path is not None and not refused:
            programs, refused = self._checked_programs(decision)
            program, t_start, scan_refused, during = self._scan(programs, during)
            refused = scan_refused or refused
        if during is not None:  # no scan ran: the next decision is all the step does
            self.clock.charge(float(during()))
        # The controller's prediction guides the next frame's tracking (when it has one,
        # and only if the scan really ran).
        predicted = getattr(decision, "predicted_positions", None)
        self._expected = predicted if program is not None and predicted is not None else None
        t_seen = self._t_seen if math.isfinite(self._t_seen) else self.clock.now()
        self._note_cycle(t_seen, t_decision, t_start)
        return ActOutcome(
            applied=program is not None,
            busy=float(self.clock.now() - t_seen),
            warnings=refused,
            program=program,
            scan_start=t_start if math.isfinite(t_start) else None,
        )

    def _blind(self) -> tuple[str, ...]:
        """Never fire blind: with too few beads seen in this frame the positions are stale
        and a scan would aim at a guess; then blank and return the refusal, else ()."""
        needed = math.ceil(self.settings.min_fresh_fraction * self.bead_count - 1e-9)
        if self._fresh_count >= needed:
            return ()
        self.scanner.blank()
        self.blind_steps += 1
        return (
            f"blind: {self._fresh_count} of {self.bead_count} beads seen in this frame "
            f"(need {needed}): no scan, laser blanked",
        )

    def _checked_programs(self, decision) -> tuple[list[ScanProgram], tuple[str, ...]]:
        """The decision's programs, and () as the refusal; or, where the safe field
        refuses them, none (laser off: the loop goes on without them) and the refusal.

        A multi-path decision (issue 11) is one ScanProgram per segment, each checked
        against the safe field before any is applied, then scanned one after another (the
        scanner blanks between them)."""
        s = self.settings
        programs = [
            ScanProgram.from_path(g.path, duration=g.duration, params=self.flow, power=s.power)
            for g in scan_segments(decision, default_duration=s.period)
        ]
        field = s.safe_field
        if field is None:
            return programs, ()
        # the one gate, also the bridge's (`SafeField.refusal`)
        reason = field.refusal([p_.path for p_ in programs], length=programs[0].length)
        if reason is None:
            return programs, ()
        self.scanner.blank()
        self.refused_programs += 1
        return [], (f"scan refused: {reason}",)

    def _scan(self, programs: list[ScanProgram], during):
        """Scan `programs` one after another, each to its end; call `during` once the
        first has started. Returns (the first program applied or None, its start [s] or
        NaN, the refusal where the scanner's own field check stopped it or (), `during`
        where it was not called else None)."""
        program = None
        t_start = math.nan
        for prog in programs:
            try:
                self.scanner.apply(prog)
            except FieldError as exc:  # the scanner's own field check: stop here
                self.scanner.blank()
                self.refused_programs += 1
                return program, t_start, (f"scan refused: {exc}",), during
            if program is None:
                t_start = float(self.scanner.started_at)
            program = program or prog
            self.scans_applied += 1
            if not self._inside(prog):
                self.unsafe_programs += 1  # never expected: both checks came first
            if during is not None:
                self.clock.charge(float(during()))
                during = None
            slack = self.settings.scan_slack
            if not self.scanner.wait(timeout=prog.duration + slack):
                raise HardwareTimeout(f"scan did not finish within {prog.duration + slack:g} s")
        return program, t_start, (), during

    def _note_cycle(self, t_seen: float, t_decision: float, t_start: float) -> None:
        """Keep the stages of this cycle (`cycle_times`), once there was a frame."""
        frame = self._frame
        if frame is not None:
            self.cycle_times = CycleTimes(
                exposure_start=float(self._frame_time - frame.exposure),
                exposure_end=float(self._frame_time),
                frame_available=float(t_seen),
                positions=float(self._t_positions),
                decision=float(t_decision),
                waveform_start=t_start,
            )

    def _inside(self, program: ScanProgram) -> bool:
        """Whether an accepted program lies in the safe field and the calibrated field."""
        ends = np.asarray(program.endpoints, dtype=np.float64)
        field = self.settings.safe_field
        if field is not None and not field.contains(ends).all():
            return False
        cal = self.scanner.calibration
        return cal is None or bool(np.all(cal.contains(ends)))


def _pairing(tracked: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Index into `truth` of the bead paired with each tracked one (least squares)."""
    from scipy.optimize import linear_sum_assignment

    d2 = np.sum((tracked[:, None, :] - truth[None, :, :]) ** 2, axis=2)
    rows, cols = linear_sum_assignment(d2)
    out = np.empty(len(tracked), dtype=np.intp)
    out[rows] = cols
    return out
