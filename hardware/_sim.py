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

The pieces: `SimSample` (tvflow.hardware._sim_sample), `SimCamera` and `SimScanner`
(tvflow.hardware._sim_devices), and `SimMicroscope` here, which owns them.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np

from ._calibration import Affine2D, Calibration
from ._clock import RealClock, VirtualClock, make_clock
from ._errors import HardwareValueError
from ._faults import FaultInjector, SimFaults
from ._render import SimCameraSettings
from ._sim_devices import SimCamera, SimScanner
from ._sim_sample import SimSample
from ._validate import at_least, points, positive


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
        frame_delay: [s] each frame reaches the host this long after its exposure ends
            (an injected latency, `SimCamera`); 0: at once.
        stuck: indices of beads stuck to the glass (fault injection, `[run] stuck`;
            a scenario's `stuck_fraction` is drawn once by the engine's `loop_setup`):
            they ignore the flow, still diffuse and still take part in excluded volume.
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
        frame_delay: float = 0.0,
        stuck=(),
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
        radius_sd = at_least(radius_sd, "radius_sd", 0.0, unit="µm")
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
            stuck=stuck,
        )
        self.camera = SimCamera(self, exposure=exposure, frame_delay=frame_delay)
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
        saved, saved_d, saved_r = sample.state()
        saved_stuck = sample.stuck
        sample.replace(positions, diffusion)
        try:
            yield self
        finally:
            sample.replace(saved, saved_d, saved_r, stuck=saved_stuck)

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
