"""The simulated microscope's camera and scanner, both looking at one `SimSample`.

The camera renders the sample through the TRUE camera map with seeded noise. The scanner
maps a program to drive volts with the calibration the rig *believes*, and the beam lands
where the TRUE drive map puts it; with an imperfect calibration the scan lands off target,
as in the lab. Both reach the sample, the clock, the true maps and the fault injector
through the microscope that owns them (`SimScope`: `tvflow.hardware._sim.SimMicroscope`).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from ._calibration import Affine2D, Calibration
from ._camera import Camera
from ._clock import ClockMode, RealClock, VirtualClock
from ._errors import HardwareGlitch
from ._faults import FaultInjector
from ._program import ScanProgram
from ._render import SimCameraSettings, add_noise, expected_electrons
from ._scanner import Scanner
from ._sim_sample import SimSample
from ._validate import at_least


class SimScope(Protocol):
    """What the simulated devices see of their microscope (`SimMicroscope`)."""

    clock: RealClock | VirtualClock
    sample: SimSample
    camera_settings: SimCameraSettings
    camera_rng: np.random.Generator
    true_camera_to_sample: Affine2D
    true_sample_to_drive: Affine2D
    injector: FaultInjector | None
    camera: SimCamera


class SimCamera(Camera):
    """Renders the shared sample through the TRUE camera map, with seeded noise.

    On a real clock a snap takes the exposure time; on a virtual clock it is an instant
    snapshot (as the engine's simulated observation is), so the loop's timing is the
    decision plus the scan. Either way the frame integrates the exposure that ends at its
    time stamp: while a scan runs during it, beads are rendered at `motion_samples` times
    over it (motion blur).

    `frame_delay` [s] (≥ 0) is an injected latency: a frame reaches the host that long
    after its exposure ends (readout, transfer, a frame grabber's buffer), its time stamp
    still the exposure's end; `snap` returns then. The blink test measures it.
    """

    timestamp_clock = "rig"

    def __init__(
        self, microscope: SimScope, *, exposure: float = 0.01, frame_delay: float = 0.0
    ) -> None:
        self._scope = microscope
        self.frame_delay = at_least(frame_delay, "frame_delay", 0.0, unit="s")
        super().__init__(exposure=exposure)
        self.last_truth: np.ndarray | None = None
        """True bead positions [µm] (N, 2) when the last frame was taken."""
        self.last_exposure_truth: np.ndarray | None = None
        """True bead positions [µm] (N, 2) averaged over the last frame's exposure (what a
        centroid of a motion-blurred bead measures)."""

    @property
    def settings(self) -> SimCameraSettings:
        return self._scope.camera_settings

    def _do_start(self) -> None:
        pass

    def _do_stop(self) -> None:
        pass

    def _do_set_exposure(self, seconds: float) -> None:
        pass

    def _do_snap(self) -> tuple[np.ndarray, float]:
        scope = self._scope
        if scope.clock.mode is ClockMode.REAL:
            scope.clock.sleep(self.exposure)  # a real exposure takes time; render at its end
        t = scope.clock.now()
        tracks, truth, spot = scope.sample.exposure(t, self.exposure, self.settings.motion_samples)
        injector = scope.injector
        if injector is not None and not injector.next_frame():
            injector = None  # a grace frame: the beads are found once, cleanly
        if injector is not None:
            if injector.camera_error():
                self.last_truth = truth
                raise HardwareGlitch("injected fault: the camera dropped a frame")
            shown = tracks[:0] if injector.blank_frame() else tracks[injector.visible(len(truth))]
        else:
            shown = tracks
        to_px = scope.true_camera_to_sample.inverse()
        px_per_um = to_px.scale
        spot_px = None if spot is None else to_px.apply(spot[0])
        e = expected_electrons(
            self.settings,
            to_px.apply(shown.reshape(-1, 2)).reshape(shown.shape) if len(shown) else shown,
            px_per_um,
            exposure=self.exposure,
            spot_px=spot_px,
            spot_power=0.0 if spot is None else spot[1],
        )
        self.last_truth = truth
        self.last_exposure_truth = tracks.mean(axis=1)
        image = add_noise(self.settings, e, scope.camera_rng)
        if self.frame_delay > 0:
            scope.clock.sleep(self.frame_delay)  # on its way to the host
        return image, t


class SimScanner(Scanner):
    """Sweeps the shared sample with the TRUE flow model, where the TRUE drive map puts it."""

    def __init__(
        self,
        microscope: SimScope,
        *,
        calibration: Calibration | None = None,
        drive_limits=((-10.0, 10.0), (-10.0, 10.0)),
    ) -> None:
        self._scope = microscope
        self.drive_limits = (tuple(drive_limits[0]), tuple(drive_limits[1]))
        super().__init__(calibration=calibration, clock=microscope.clock)
        self.applied: list[ScanProgram] = []
        """Every program applied, in order."""
        self.start_trigger: str | None = None
        """As `NidaqScanner.start_trigger`: set, each program waits (armed) for the next
        rising edge of the camera's exposure output, which streams frames back to back
        (an edge every exposure time, from t = 0 on the rig clock)."""
        self.trigger_log: list[tuple[float, float]] = []
        """(armed, started) [s, rig clock] of each triggered program."""

    def actual_path(self, program: ScanProgram) -> np.ndarray:
        """Where the beam really sweeps [cx, cy, θ] in the sample for `program`."""
        believed = self.calibration
        assert believed is not None
        ends = self._scope.true_sample_to_drive.inverse().apply(
            believed.to_drive(program.endpoints)
        )
        c = ends.mean(axis=0)
        d = ends[1] - ends[0]
        return np.array([c[0], c[1], math.atan2(d[1], d[0])])

    def _do_apply(self, program: ScanProgram) -> None:
        injector = self._scope.injector
        if injector is not None and injector.scanner_error():
            raise HardwareGlitch("injected fault: the scanner refused the program")
        if self.start_trigger is not None:
            clock = self._scope.clock
            armed = clock.now()
            period = self._scope.camera.exposure
            edge = math.ceil(armed / period - 1e-9) * period
            clock.sleep_until(edge)  # armed: the sweep starts on the edge
            self.trigger_log.append((armed, clock.now()))
        self._scope.sample.start_scan(self.actual_path(program), program)
        self.applied.append(program)

    def _do_blank(self) -> None:
        self._scope.sample.stop_scan()

    def _do_park(self, drive: np.ndarray, power: float) -> None:
        sample = self._scope.sample
        sample.stop_scan()
        sample.spot = (self._scope.true_sample_to_drive.inverse().apply(drive), power)
