"""A simulated sample: a `tvflow.core.Plant`.

Positions are advanced by the kernels' full scan-by-scan trajectories under the TRUE flow
model, which may differ from the controller's (another velocity factor, the constant
amplitude). Brownian motion acts over the whole step, laser on or off, and the camera adds
detection noise.

Timeline of one step, starting at the observation (time t):

    decision (laser off, τ_d) → scan (duration d, with diffusion kicks in between chunks)
    → rest (laser off) until t + max(period, τ_d + d)

So the step lasts max(period, τ_d + d): a slow decision both delays the scan past the frame
and lets the particles diffuse away from the positions the decision was made on.

Pipelined, the next decision (τ_o) runs during the scan: the step lasts
max(period, τ_d + max(d, τ_o)), τ_d being only the check of the plan.

With a `latency` L > 0 (`[run] latency`), a frame shows the beads where they were L
before it reaches the controller (`Observation.positions_time`): the sample takes their
positions at that moment of the step before, splitting the scan chunk or the rest
running then at the nearest scan boundary (`tvflow.engine` latency compensation counts
the scans the same way). The true positions of the observation are those of now.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from tvflow.core import (
    ActOutcome,
    Observation,
    count,
    finite_real,
    flag,
    indices,
    points,
    scan_segments,
)

from ._latency import scans_done
from ._objective import min_pair_distance


@dataclass(frozen=True)
class PlantParams:
    """Stochastic and sampling settings of the simulated sample.

    Attributes:
        diffusion: D [µm²/s], the Brownian diffusion coefficient; 0 = deterministic.
        detection_noise: σ [µm], standard deviation per axis of the observed positions.
        diffusion_substeps: with D > 0, the scan is applied in this many chunks with a
            Gaussian diffusion kick after each, so diffusion also acts during the scan.
        frames_per_step: true positions sampled per scan (about evenly in scans) for the
            minimum pair distance and for viewers; 0 = start and end only.
        excluded_volume: beads are hard spheres: no two centres come closer than the sum
            of their radii (`tvflow.kernels.ContactRule`, resolved within every chunk of
            a scan and after every diffusion kick); False: point particles.
        radius: bead radius [µm] (3 µm beads).
        radius_sd: standard deviation of the radii [µm] (polydisperse beads, drawn once
            from the plant's seed, clipped to ±50 %); 0: all `radius`.
        stuck: indices of beads stuck to the glass (fault injection): they ignore the
            flow (`tvflow.kernels.PinnedFlow`) but still diffuse and still take part in
            excluded volume.
        stuck_fraction: instead of `stuck`, this fraction in [0, 1) of the beads,
            round(fraction · N) of them, drawn once from the plant's seed.
    """

    diffusion: float = 0.0
    detection_noise: float = 0.0
    diffusion_substeps: int = 4
    frames_per_step: int = 32
    excluded_volume: bool = True
    radius: float = 1.5
    radius_sd: float = 0.0
    stuck: tuple[int, ...] = ()
    stuck_fraction: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "stuck", indices("PlantParams.stuck", self.stuck))
        f = finite_real("PlantParams.stuck_fraction", self.stuck_fraction, lo=0, hi=1, hi_open=True)
        set_(self, "stuck_fraction", f)
        if self.stuck and f > 0:
            raise ValueError(
                f"PlantParams.stuck = {list(self.stuck)} and PlantParams.stuck_fraction = "
                f"{f:g} exclude each other: give one"
            )
        for name in ("diffusion", "detection_noise", "radius_sd"):
            v = finite_real(f"PlantParams.{name}", getattr(self, name), lo=0)
            object.__setattr__(self, name, v)
        v = finite_real("PlantParams.radius", self.radius, lo=0, lo_open=True)
        object.__setattr__(self, "radius", v)
        volume = flag("PlantParams.excluded_volume", self.excluded_volume)
        object.__setattr__(self, "excluded_volume", volume)
        for name, lo in (("diffusion_substeps", 1), ("frames_per_step", 0)):
            object.__setattr__(self, name, count(f"PlantParams.{name}", getattr(self, name), lo=lo))


class SimulatedSample:
    """Particles in a simulated chamber, moved by a true flow model and by diffusion; a
    `Plant` (`observe`, `act`, `now`, `sleep_until`).

    Args:
        model: the true `tvflow.kernels.FlowModel`.
        positions: initial positions [µm], shape (N, 2).
        period: the feedback period [s].
        params: diffusion, detection noise and sampling.
        rng: a numpy Generator (or seed) for diffusion and detection noise.
        latency: L [s], 0 <= L <= period: each observation shows the positions of L
            earlier (see the module docstring).
    """

    def __init__(
        self,
        model,
        positions,
        *,
        period: float,
        params: PlantParams | None = None,
        rng=None,
        latency: float = 0.0,
    ) -> None:
        p = points("positions", positions, max_abs=None, what="[x, y] positions in µm")
        self.model = model
        self.period = finite_real("period", period, lo=0, lo_open=True, unit="s")
        self.latency = finite_real("latency", latency, lo=0, hi=self.period, unit="s")
        self.params = params or PlantParams()
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        from tvflow.kernels import bead_radii

        # Drawn from a child stream: the diffusion and noise stream is left as it was.
        sizes = self.rng.spawn(1)[0] if self.params.radius_sd > 0 else None
        self.radii = bead_radii(len(p), self.params.radius, self.params.radius_sd, sizes)
        """Bead radii [µm], shape (N,)."""
        self.stuck = self._stuck(len(p))
        """Indices of the beads stuck to the glass (they ignore the flow, and contacts do
        not move them), sorted."""
        self.contacts = None
        if self.params.excluded_volume and len(p) >= 2:
            from tvflow.kernels import ContactRule, resolve_contacts

            self.contacts = ContactRule(self.radii, fixed=self.stuck)
            p = resolve_contacts(p, self.contacts)
        self._positions = p
        self._seen = p.copy()  # the positions the next frame shows (latency > 0)
        self._flow = model
        if self.stuck:
            from tvflow.kernels import PinnedFlow

            self._flow = PinnedFlow(model, self.stuck)
        self._peak = 0.0
        self.time = 0.0
        """Simulated time since the start [s]."""

    def _stuck(self, n: int) -> tuple[int, ...]:
        """`params.stuck` checked against the n beads, or `stuck_fraction`'s draw (from a
        child stream: the diffusion and noise stream is left as it was)."""
        if self.params.stuck_fraction > 0:
            from tvflow.kernels import choose_stuck

            return choose_stuck(n, self.params.stuck_fraction, self.rng.spawn(1)[0])
        return tuple(sorted(indices("run.stuck", self.params.stuck, size=n)))

    def true_positions(self) -> np.ndarray:
        """The true positions now [µm], shape (N, 2) (a copy)."""
        return self._positions.copy()

    def observed_positions(self) -> np.ndarray:
        """The camera's view: true positions (`latency` ago) plus detection noise [µm],
        shape (N, 2)."""
        seen = self._seen if self.latency > 0 else self._positions
        s = self.params.detection_noise
        if s == 0.0:
            return seen.copy()
        return seen + self.rng.normal(0.0, s, size=seen.shape)

    # -- the Plant protocol --------------------------------------------------------------
    def now(self) -> float:
        """Simulated time since the start [s]."""
        return self.time

    def observe(self) -> Observation:
        """One frame: observed positions (with detection noise) and the true ones."""
        true = self._positions.copy()
        if self.latency == 0:
            return Observation(positions=self.observed_positions(), true_positions=true)
        return Observation(
            positions=self.observed_positions(),
            true_positions=true,
            positions_time=self.time - self.latency,
        )

    def act(self, decision, *, decision_time: float = 0.0, during=None) -> ActOutcome:
        """`advance` by one decision's scan program (`scan_segments`: its `.segments`, or
        its `.path`, `.scan_count` and `.duration`).

        Args:
            decision: the decision to apply.
            decision_time: [s] charged before the scan (laser off).
            during: optional callable run while the scan runs (pipelined: the next
                step's decision); it returns the seconds it is charged, and the next frame
                waits for max(scan, that).
        """
        program = scan_segments(decision)
        if sum(s.scan_count for s in program) <= 0:
            program = ()  # nothing to scan: an idle step
        overlap = 0.0 if during is None else float(during())
        out = self.advance(
            None,
            scan_count=0,
            duration=0.0,
            decision_time=decision_time,
            overlap_time=overlap,
            segments=program,
        )
        scan = float(decision.duration) if program else 0.0
        return replace(out, busy=decision_time + max(scan, overlap))

    def sleep_until(self, t: float) -> None:
        """Rest (laser off, diffusing) until time `t` [s]; `act` already rests to the
        period, so this only acts when a caller waits longer."""
        if t > self.time + 1e-9 * max(1.0, abs(t)):
            rest = t - self.time
            if 0 < self.latency <= rest:  # the next frame is taken during this rest
                self._diffuse(rest - self.latency)
                self._seen = self._positions.copy()
                self._diffuse(self.latency)
            else:  # (a rest shorter than L keeps the frame taken in the step before)
                self._diffuse(t - self.time)
            self.time = float(t)

    def _diffuse(self, dt: float) -> None:
        D = self.params.diffusion
        if D > 0.0 and dt > 0.0:
            self._positions = self._positions + self.rng.normal(
                0.0, math.sqrt(2.0 * D * dt), size=self._positions.shape
            )
            if self.contacts is not None:
                from tvflow.kernels import resolve_contacts

                self._positions = resolve_contacts(self._positions, self.contacts)

    def _scan(self, path: np.ndarray, count: int) -> np.ndarray:
        """Apply `count` scans; return the true frames (N, K, 2), start and end included.

        Also raises `self._peak` to the heat spot's peak over a scan at those frames [K].
        """
        want = self.params.frames_per_step
        if self.contacts is not None:
            frames = self._scan_with_contacts(path, count, want)
        else:
            frames = self._scan_points(path, count, want)
        from ._temperature import peak_rise

        t = peak_rise(frames.reshape(-1, 2), path[None], self.model.params)
        self._peak = max(self._peak, float(np.max(t)) if t.size else 0.0)
        return frames

    def _scan_points(self, path: np.ndarray, count: int, want: int) -> np.ndarray:
        """`_scan` for point particles: the frames (N, K, 2)."""
        start = self._positions
        if want == 0:
            end = self._flow.trajectories(start, path[None], scan_count=count)[0]
            frames = np.stack([start, end], axis=1)
        else:
            k = max(1, count // want)
            end, hist = self._flow.trajectories(start, path[None], scan_count=count, record_every=k)
            end, frames = end[0], hist[0]
            if count % k:
                frames = np.concatenate([frames, end[:, None, :]], axis=1)
        self._positions = end
        return frames

    def _scan_with_contacts(self, path: np.ndarray, count: int, want: int) -> np.ndarray:
        """`_scan` for hard spheres: the frames (N, K, 2), contacts resolved in chunks."""
        from tvflow.kernels import advance_with_contacts

        start = self._positions
        if want == 0:
            end = advance_with_contacts(self._flow, start, path, count, self.contacts)
            frames = np.stack([start, end], axis=1)
        else:
            k = max(1, count // want)
            end, frames = advance_with_contacts(
                self._flow, start, path, count, self.contacts, record_every=k
            )
            if count % k:
                frames = np.concatenate([frames, end[:, None, :]], axis=1)
        self._positions = end
        return frames

    def advance(
        self,
        path,
        *,
        scan_count: int,
        duration: float,
        decision_time: float = 0.0,
        overlap_time: float = 0.0,
        segments=None,
    ) -> ActOutcome:
        """Run one step: wait for the decision, scan `path`, rest until the next frame.

        Args:
            path: [centre_x µm, centre_y µm, angle rad], shape (3,), or None for no scan.
            scan_count: scans to apply (ignored when `path` is None).
            duration: the scan duration [s], <= period (ignored when `path` is None).
            decision_time: how long the decision took [s]; the laser is off meanwhile.
            overlap_time: how long the computation running during the scan took [s]
                (pipelined: the next step's decision); the next frame waits for it.
            segments: a program of `ScanSegment`s (path, duration, scan_count) scanned one
                after another; replaces `path`, `scan_count` and `duration`.

        Returns:
            an `ActOutcome`: `applied` (a scan ran), `elapsed` max(period, decision time +
            max(scan duration, overlapping computation)) [s], `trajectory` the true
            positions during the step [µm] (N, K, 2) (frame 0 at the observation, the last
            at the end of the step), `min_pair_distance` over those frames [µm], and
            `peak_temperature_rise` [K] of any particle at those frames, each under the
            path scanned then (0 when no scan was applied).
        """
        decision_time = finite_real("decision_time", decision_time, lo=0, unit="s")
        overlap_time = finite_real("overlap_time", overlap_time, lo=0, unit="s")
        if segments is None:
            segments = [] if path is None or scan_count <= 0 else [(path, scan_count, duration)]
        else:
            segments = [(s.path, s.scan_count, s.duration) for s in segments]
        scan_time = sum(float(d) for _, _, d in segments)
        elapsed = max(self.period, decision_time + max(scan_time, overlap_time))
        self._peak = 0.0
        frames = [self._positions[:, None, :]]
        pieces = self._pieces(segments, decision_time, elapsed - decision_time - scan_time)
        self._run_pieces(pieces, frames, snap=elapsed - self.latency if self.latency else None)
        frames.append(self._positions[:, None, :])
        self.time += elapsed
        traj = np.concatenate(frames, axis=1)
        return ActOutcome(
            applied=bool(segments),
            elapsed=elapsed,
            trajectory=traj,
            min_pair_distance=float(np.min(min_pair_distance(np.swapaxes(traj, 0, 1)))),
            peak_temperature_rise=self._peak,
        )

    def _pieces(self, segments, decision_time: float, rest: float) -> list[tuple]:
        """The step as pieces (path or None, scans, seconds, segment start [s], segment
        scans, segment seconds, scans of the segment before the piece), in order: the
        decision's wait, each segment's diffusion chunks, the rest."""
        pieces: list[tuple] = [(None, 0, decision_time, 0.0, 0, 0.0, 0)]
        t = decision_time
        for seg_path, seg_count, seg_duration in segments:
            seg_path = np.asarray(seg_path, dtype=np.float64)
            d = float(seg_duration)
            chunks = self.params.diffusion_substeps if self.params.diffusion > 0 else 1
            before = 0
            for c in np.array_split(np.arange(seg_count), chunks):
                if len(c):
                    m = len(c)
                    pieces.append((seg_path, m, d * m / seg_count, t, seg_count, d, before))
                    before += m
            t += d
        pieces.append((None, 0, rest, t, 0, 0.0, 0))
        return pieces

    def _run_pieces(self, pieces, frames: list, *, snap: float | None) -> None:
        """Apply the pieces (scans, then their diffusion); with `snap` [s into the step],
        keep the positions at that moment (the nearest scan boundary within a scan) for
        the next frame."""
        t = 0.0
        for path, m, dt, seg_t, seg_n, seg_d, before in pieces:
            if snap is not None and t <= snap < t + dt:
                if path is None:
                    self._diffuse(snap - t)
                    self._seen = self._positions.copy()
                    self._diffuse(t + dt - snap)
                else:
                    m1 = min(m, max(0, scans_done(snap - seg_t, seg_d, seg_n) - before))
                    for part, keep in ((m1, True), (m - m1, False)):
                        if part:
                            frames.append(self._scan(path, part))
                            self._diffuse(seg_d * part / seg_n)
                        if keep:
                            self._seen = self._positions.copy()
                snap = None
            elif path is None:
                self._diffuse(dt)
            else:
                frames.append(self._scan(path, m))
                self._diffuse(dt)
            t += dt
        if snap is not None:  # at the step's very end (rounding)
            self._seen = self._positions.copy()
