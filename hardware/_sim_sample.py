"""The simulated microscope's sample: true bead positions, advanced lazily in time.

Whenever a device looks at it, the sample is advanced by the TRUE flow model's full
scan-by-scan trajectories (`tvflow.kernels.FlowModel`, table mode) while a program runs,
and by Brownian diffusion all the time, during scans too (in sub-steps of at most
`substep` seconds). Beads are hard spheres when radii are given: contacts are resolved
within every chunk of a scan and after every Brownian kick
(`tvflow.kernels.advance_with_contacts`). `tvflow.hardware._sim` puts a camera and a
scanner on it.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

import numpy as np
from tvflow.core import indices

from ._errors import HardwareValueError
from ._program import ScanProgram
from ._validate import at_least, finite, points, positive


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
        stuck: indices of beads stuck to the glass (fault injection): the flow leaves
            them in place (`tvflow.kernels.PinnedFlow`); they still diffuse and still
            take part in excluded volume.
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
        stuck=(),
    ) -> None:
        self._pos = points(positions, "positions").copy()
        self.stuck = self._checked_stuck(stuck)
        """Indices of the beads stuck to the glass (contacts do not move them), sorted."""
        self._contacts = None
        if radii is not None and len(self._pos) >= 2:
            from tvflow.kernels import ContactRule, resolve_contacts

            self._contacts = ContactRule(radii, fixed=self.stuck)
            self._pos = resolve_contacts(self._pos, self._contacts)
        self.params = params
        self.diffusion = at_least(diffusion, "diffusion", 0.0, unit="µm²/s")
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

    def _checked_stuck(self, stuck) -> tuple[int, ...]:
        return tuple(sorted(indices("stuck", stuck, size=len(self._pos), error=HardwareValueError)))

    def replace(self, positions, diffusion: float | None = None, radii=None, stuck=()) -> None:
        """Swap in other beads (e.g. a calibration slide) at the clock's now; `radii`
        [µm] (N,) for the new beads, None: point particles; `stuck` their stuck ones."""
        from tvflow.kernels import ContactRule

        with self._lock:
            self.advance_to(self._clock.now())
            self._pos = points(positions, "positions").copy()
            self.stuck = self._checked_stuck(stuck)
            self._contacts = (
                None
                if radii is None or len(self._pos) < 2
                else ContactRule(radii, fixed=self.stuck)
            )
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

    def exposure(
        self, t: float, exposure: float, samples: int
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, float] | None]:
        """What one camera frame that ends at time t [s] sees, taken at once (locked):
        the exposure's tracks [µm] (N, K, 2) as `exposure_positions`, the true positions
        at t [µm] (N, 2) and the parked spot (position µm (2,), power) or None."""
        with self._lock:
            tracks = self.exposure_positions(t, exposure, samples)
            return tracks, self._pos.copy(), self.spot

    def state(self) -> tuple[np.ndarray, float, np.ndarray | None]:
        """Advance to the clock's now and return what `replace` takes back, at once
        (locked): positions [µm] (N, 2) (a copy), diffusion [µm²/s] and radii [µm] (N,)
        or None."""
        with self._lock:
            self.advance_to(self._clock.now())
            return self._pos.copy(), self.diffusion, self.radii

    # -- internals -------------------------------------------------------------------
    def _finish_scan(self, scan: _ActiveScan) -> None:
        self._flow(scan, scan.scan_count - self._scans_done)
        self._scans_done = scan.scan_count
        self._scan = None

    def _flow(self, scan: _ActiveScan, scans: int) -> None:
        if scans <= 0 or scan.model is None or len(self._pos) == 0:
            return
        model = scan.model
        if self.stuck:
            from tvflow.kernels import PinnedFlow

            model = PinnedFlow(model, self.stuck)
        if self._contacts is not None:
            from tvflow.kernels import advance_with_contacts

            self._pos = advance_with_contacts(model, self._pos, scan.path, scans, self._contacts)
        else:
            self._pos = model.trajectories(self._pos, scan.path[None, :], scan_count=scans)[0]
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
