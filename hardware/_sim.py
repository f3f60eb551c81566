"""The simulated microscope: one sample state shared by a simulated camera and scanner.

The sample is advanced lazily, whenever a device looks at it: by the TRUE flow model's
full scan-by-scan trajectories (`tvflow.kernels.FlowModel`, table mode) while a program
runs, and by Brownian diffusion all the time, during scans too (in sub-steps of at most
`substep` seconds). The true model may differ from the controller's (velocity factor,
amplitude profile): that is the model mismatch a real sample has.

The scanner maps a program to drive volts with the calibration the rig *believes*, and the
beam lands where the TRUE drive map puts it; with an imperfect calibration the scan lands
off target, as in the lab. (The path length is taken from the program: the true model's
table is built for it once.) Beads are hard spheres (`excluded_volume`, the default): no two
centres come closer than the sum of their radii; contacts are resolved within every chunk
of a scan and after every Brownian kick (`tvflow.kernels.advance_with_contacts`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
from typing import Any

import numpy as np

from ._calibration import Affine2D, Calibration
from ._camera import Camera
from ._clock import ClockMode, RealClock, VirtualClock, make_clock
from ._errors import HardwareGlitch, HardwareValueError
from ._faults import FaultInjector, SimFaults
from ._program import ScanProgram
from ._render import SimCameraSettings, add_noise, expected_electrons
from ._scanner import Scanner
from ._validate import finite, points, positive


@dataclasses.dataclass(frozen=True)
class _ActiveScan:
    path: np.ndarray  # (3,) actual [cx, cy, θ] in the sample
    model: Any  # FlowModel, or None for a zero-power program
    frequency: float
    scan_count: int
    t_start: float
    t_end: float


class SimSample:
    """True bead positions [µm], advanced in time by flow and diffusion. Thread-safe.

    Args:
        positions: initial positions [µm], shape (N, 2).
        params: the TRUE `FlowParams` (velocity factor, amplitude, ...).
        diffusion: D [µm²/s].
        rng: random generator for the Brownian motion.
        clock: the rig's clock.
        substep: longest interval [s] between Brownian kicks during a scan.
        arch: Taichi arch for the true model.
        radii: bead radii [µm], shape (N,), for excluded volume; None: point particles.
    """

    def __init__(
        self,
        positions,
        *,
        params,
        diffusion: float,
        rng: np.random.Generator,
        clock,
        substep: float = 0.05,
        arch: str = "cpu",
        radii: np.ndarray | None = None,
    ) -> None:
        self._pos = points(positions, "positions").copy()
        self._contacts = None
        if radii is not None and len(self._pos) >= 2:
            from tvflow.kernels import ContactRule, resolve_contacts

            self._contacts = ContactRule(radii)
            self._pos = resolve_contacts(self._pos, self._contacts)
        self.params = params
        self.diffusion = finite(diffusion, "diffusion")
        if self.diffusion < 0:
            raise HardwareValueError(f"diffusion must be >= 0 µm²/s, got {diffusion!r}")
        self.substep = positive(substep, "substep")
        self._rng = rng
        self._clock = clock
        self._arch = arch
        self._t = clock.now()
        self._scan: _ActiveScan | None = None
        self._scans_done = 0
        self._models: dict[tuple, object] = {}
        self._lock = threading.RLock()
        self.spot: tuple[np.ndarray, float] | None = None
        """Parked laser spot (position µm (2,), power) or None."""
        self.scans_applied = 0
        """Total scans applied since construction."""

    @property
    def positions(self) -> np.ndarray:
        """True positions now [µm], shape (N, 2) (a copy)."""
        with self._lock:
            self.advance_to(self._clock.now())
            return self._pos.copy()

    @property
    def time(self) -> float:
        """The time the state was last advanced to [s]."""
        return self._t

    def model_for(self, program: ScanProgram):
        """The true FlowModel for a program's length, amplitude and power (cached)."""
        from tvflow.kernels import FlowModel

        key = (round(program.length, 6), program.amplitude, round(program.power, 9))
        if key not in self._models:
            p = dataclasses.replace(
                self.params,
                scan_length=program.length,
                amplitude=program.amplitude,
                peak_temperature_rise=self.params.peak_temperature_rise * max(program.power, 1e-9),
            )
            self._models[key] = FlowModel(p, arch=self._arch, mode="table")
        return self._models[key]

    def start_scan(self, path: np.ndarray, program: ScanProgram) -> None:
        """Start sweeping the actual `path` [cx, cy, θ] for `program` at the clock's now."""
        with self._lock:
            now = self._clock.now()
            self.advance_to(now)
            model = self.model_for(program) if program.power > 0 else None
            self._scan = _ActiveScan(
                np.asarray(path, dtype=np.float64),
                model,
                program.scan_frequency,
                program.scan_count,
                now,
                now + program.duration,
            )
            self._scans_done = 0
            self.spot = None

    def stop_scan(self) -> None:
        """Laser off now: the running scan (if any) ends where it is; the spot goes off."""
        with self._lock:
            self.advance_to(self._clock.now())
            self._scan = None
            self.spot = None

    def replace(self, positions, diffusion: float | None = None, radii=None) -> None:
        """Swap in other beads (e.g. a calibration slide) at the clock's now; `radii`
        [µm] (N,) for the new beads, None: point particles."""
        from tvflow.kernels import ContactRule

        with self._lock:
            self.advance_to(self._clock.now())
            self._pos = points(positions, "positions").copy()
            self._contacts = None if radii is None or len(self._pos) < 2 else ContactRule(radii)
            if diffusion is not None:
                self.diffusion = finite(diffusion, "diffusion")

    def advance_to(self, t: float) -> None:
        """Evolve the state to time t [s] (no-op for t <= the current time)."""
        with self._lock:
            while self._t < t:
                scan = self._scan
                if scan is None or self._t >= scan.t_end:
                    if scan is not None:
                        self._finish_scan(scan)
                    self._diffuse(t - self._t)
                    self._t = t
                    continue
                seg_end = min(t, scan.t_end, self._t + self.substep)
                if seg_end >= scan.t_end:
                    target = scan.scan_count
                else:
                    target = min(
                        scan.scan_count,
                        math.floor((seg_end - scan.t_start) * scan.frequency + 1e-9),
                    )
                self._diffuse(seg_end - self._t)
                self._flow(scan, target - self._scans_done)
                self._scans_done = max(self._scans_done, target)
                self._t = seg_end
            scan = self._scan
            if scan is not None and self._t >= scan.t_end:
                self._finish_scan(scan)

    def exposure_positions(self, t: float, exposure: float, samples: int) -> np.ndarray:
        """Advance to time t [s] and return the true positions over the exposure that ends
        then [µm], shape (N, K, 2): K = `samples` evenly spread over [t − exposure, t]
        while a scan runs during it (motion blur), else K = 1 (the positions at t). The
        part of the exposure the state has already passed holds its present positions."""
        with self._lock:
            start = max(self._t, t - exposure)
            scan = self._scan
            if samples <= 1 or scan is None or scan.t_end <= start or start >= t:
                self.advance_to(t)
                return self._pos[:, None, :].copy()
            frames = []
            for k in range(samples):
                self.advance_to(start + (k + 0.5) * (t - start) / samples)
                frames.append(self._pos.copy())
            self.advance_to(t)
            return np.stack(frames, axis=1)

    # -- internals -------------------------------------------------------------------
    def _finish_scan(self, scan: _ActiveScan) -> None:
        self._flow(scan, scan.scan_count - self._scans_done)
        self._scans_done = scan.scan_count
        self._scan = None

    def _flow(self, scan: _ActiveScan, scans: int) -> None:
        if scans <= 0 or scan.model is None or len(self._pos) == 0:
            return
        if self._contacts is not None:
            from tvflow.kernels import advance_with_contacts

            self._pos = advance_with_contacts(
                scan.model, self._pos, scan.path, scans, self._contacts
            )
        else:
            self._pos = scan.model.trajectories(self._pos, scan.path[None, :], scan_count=scans)[0]
        self.scans_applied += scans

    def _diffuse(self, dt: float) -> None:
        if dt > 0 and self.diffusion > 0 and len(self._pos):
            self._pos += self._rng.normal(
                0.0, math.sqrt(2.0 * self.diffusion * dt), size=self._pos.shape
            )
            if self._contacts is not None:
                from tvflow.kernels import resolve_contacts

                self._pos = resolve_contacts(self._pos, self._contacts)

    @property
    def radii(self) -> np.ndarray | None:
        """Bead radii [µm] (N,) of the hard spheres, None for point particles."""
        return None if self._contacts is None else self._contacts.radii


class SimCamera(Camera):
    """Renders the shared sample through the TRUE camera map, with seeded noise.

    On a real clock a snap takes the exposure time; on a virtual clock it is an instant
    snapshot (as the engine's simulated observation is), so the loop's timing is the
    decision plus the scan. Either way the frame integrates the exposure that ends at its
    time stamp: while a scan runs during it, beads are rendered at `motion_samples` times
    over it (motion blur).
    """

    timestamp_clock = "rig"

    def __init__(self, microscope: SimMicroscope, *, exposure: float = 0.01) -> None:
        self._scope = microscope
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
        sample = scope.sample
        with sample._lock:
            tracks = sample.exposure_positions(t, self.exposure, self.settings.motion_samples)
            truth = sample._pos.copy()
            spot = sample.spot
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
        return add_noise(self.settings, e, scope.camera_rng), t


class SimScanner(Scanner):
    """Sweeps the shared sample with the TRUE flow model, where the TRUE drive map puts it."""

    def __init__(
        self,
        microscope: SimMicroscope,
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


class SimMicroscope:
    """A simulated rig: sample, camera and scanner on one clock.

    Args:
        positions: initial bead positions [µm], shape (N, 2).
        params: the TRUE flow parameters (`FlowParams`); default: the paper's.
        diffusion: D [µm²/s] (0.01 for 3 µm beads in 60 % glycerol).
        seed: seeds the Brownian motion and, independently, the camera noise.
        clock: "virtual" (as fast as possible) or "real" (wall-clock time).
        camera: `SimCameraSettings`.
        camera_to_sample: TRUE px -> µm map; default: `pixel_size`, image centre at 0.
        sample_to_drive: TRUE µm -> V map; default 0.1 V/µm, rotated 1°, offset 0.05 V.
        field: half width of the usable drive square [V] (default 9 of the ±10 V range).
        calibration: what the rig software believes; default: the true maps (perfect).
        substep: longest interval [s] between Brownian kicks during a scan.
        arch: Taichi arch for the true model; None: the running one, else "cpu".
        faults: injected faults (`SimFaults`); None: none. Settable later (`faults`), e.g.
            after calibrating on a clean rig.
        excluded_volume: beads are hard spheres of `radius` [µm] (default 1.5, 3 µm
            beads); False: point particles.
        radius_sd: standard deviation of the radii [µm] (polydisperse, drawn once from
            the seed, clipped to ±50 %).
    """

    def __init__(
        self,
        positions,
        *,
        params=None,
        diffusion: float = 0.01,
        seed: int = 0,
        clock: str | RealClock | VirtualClock = "virtual",
        camera: SimCameraSettings | None = None,
        camera_to_sample: Affine2D | None = None,
        sample_to_drive: Affine2D | None = None,
        field: float = 9.0,
        calibration: Calibration | None = None,
        substep: float = 0.05,
        arch: str | None = None,
        exposure: float = 0.01,
        faults: SimFaults | None = None,
        excluded_volume: bool = True,
        radius: float = 1.5,
        radius_sd: float = 0.0,
    ) -> None:
        from tvflow.kernels import FlowParams

        self.params = params if params is not None else FlowParams()
        if not isinstance(self.params, FlowParams):
            raise HardwareValueError(f"params must be a FlowParams, got {type(params).__name__}")
        self.clock = make_clock(clock) if isinstance(clock, str) else clock
        self.camera_settings = camera or SimCameraSettings()
        h, w = self.camera_settings.shape
        ps = self.camera_settings.pixel_size
        self.true_camera_to_sample = camera_to_sample or Affine2D(
            ((ps, 0.0, -ps * (w - 1) / 2), (0.0, ps, -ps * (h - 1) / 2))
        )
        self.true_sample_to_drive = sample_to_drive or Affine2D.similarity(
            0.1, math.radians(1.0), (0.05, -0.05)
        )
        f = positive(field, "field")
        self.true_calibration = Calibration(
            self.true_camera_to_sample, self.true_sample_to_drive, (-f, -f), (f, f)
        )
        seq = np.random.SeedSequence(int(seed))
        motion, noise = seq.spawn(2)
        radius = positive(radius, "radius")
        radius_sd = finite(radius_sd, "radius_sd")
        if radius_sd < 0:
            raise HardwareValueError(f"radius_sd must be >= 0 µm, got {radius_sd!r}")
        from tvflow.kernels import bead_radii

        sizes = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5122]))
        radii = bead_radii(len(points(positions, "positions")), radius, radius_sd, sizes)
        self._fault_seed = int(np.random.SeedSequence([int(seed), 0xFA17]).generate_state(1)[0])
        self.injector: FaultInjector | None = None
        self.faults = faults
        self.camera_rng = np.random.default_rng(noise)
        self.sample = SimSample(
            positions,
            params=self.params,
            diffusion=diffusion,
            rng=np.random.default_rng(motion),
            clock=self.clock,
            substep=substep,
            arch=arch or _arch(),
            radii=radii if excluded_volume else None,
        )
        self.camera = SimCamera(self, exposure=exposure)
        self.scanner = SimScanner(self, calibration=calibration or self.true_calibration)

    @property
    def positions(self) -> np.ndarray:
        """True bead positions now [µm], shape (N, 2)."""
        return self.sample.positions

    @property
    def faults(self) -> SimFaults | None:
        """The injected faults (None: a clean rig)."""
        return None if self.injector is None else self.injector.faults

    @faults.setter
    def faults(self, faults: SimFaults | None) -> None:
        if faults is None or not faults.active:
            self.injector = None
        else:
            self.injector = FaultInjector(faults, seed=self._fault_seed)

    @property
    def fault_counts(self) -> dict[str, int]:
        """Injected faults so far, by `FaultKind` value."""
        if self.injector is None:
            return {}
        return dict(self.injector.counts)

    @contextlib.contextmanager
    def swapped_sample(self, positions, *, diffusion: float = 0.0):
        """Temporarily replace the beads (a calibration slide: fixed known points)."""
        sample = self.sample
        with sample._lock:
            sample.advance_to(self.clock.now())
            saved, saved_d, saved_r = sample._pos.copy(), sample.diffusion, sample.radii
        sample.replace(positions, diffusion)
        try:
            yield self
        finally:
            sample.replace(saved, saved_d, saved_r)

    def close(self) -> None:
        self.scanner.close()
        self.camera.close()

    def __enter__(self) -> SimMicroscope:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _arch() -> str:
    """The Taichi arch already running, else "cpu"."""
    from tvflow.kernels import init

    try:
        return init("cpu").arch
    except RuntimeError:  # already running on CUDA
        return "cuda"
