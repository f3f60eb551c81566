"""The controller's model follows the rig: `OnlineCalibration` glues a `VelocityEstimator`
to a controller.

After every step it predicts, scan by scan, where the chosen path should have moved the
observed particles at the current estimate v̂ and at v̂ (1 + δ) (two evaluations of one
path: milliseconds), folds the observed positions into the estimator, and, when v̂ has
moved by more than `tolerance` (relative) from the controller model's v, hands the
controller a model at v̂ (`FlowModel.with_velocity_factor` where the kernels offer it,
which shares the per-scan table and rebuilds step maps cheaply; else a new model).

In a loop whose decisions are charged their measured wall time (`tvflow run`, `serve`),
the step maps of the new model are built in the background (`MapBuilds`): the controller
keeps deciding on the model it has and gets the new one at the first observation after
its maps are ready. With a fixed decision time, and called outside a `Runner`, the new
model is built and handed over at once, so that a seed reproduces the run.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

import numpy as np
from tvflow.core import finite_real, flag, member

from .._map_builds import MapBuilds
from ._estimator import (
    DEFAULT_DETECTION_NOISE,
    DEFAULT_DIFFUSION,
    EstimatorUpdate,
    VelocityEstimator,
)
from ._predictor import ScanPredictor, model_with_velocity_factor, scan_program


class CalibrateMode(str, enum.Enum):
    """`[model] calibrate`: whether the model's velocity factor follows the rig."""

    ONLINE = "online"
    """Estimate v every step and let the controller's model follow it."""
    OFF = "off"
    """Keep the configured v."""


@dataclass(frozen=True)
class CalibrationParams:
    """The `[model]` keys of online calibration.

    Attributes:
        calibrate: a `CalibrateMode` value, "online" or "off"; None = the command's
            default (`resolve`): "online" for `tvflow run` and `serve`, "off" for
            `tvflow simulate` and the library.
        initial_velocity_factor: the model's v at the start; None = `[flow]` velocity_factor.
        forgetting_time: τ [s] of the estimator's exponential forgetting; None = never.
        tolerance: the controller's model is replaced when the estimate moves by more than
            this fraction from its v.
        estimate_drift: also estimate a slow stage drift (reported, not compensated).
        gate: outlier gate [standard deviations].
    """

    calibrate: str | None = None
    initial_velocity_factor: float | None = None
    forgetting_time: float | None = None
    tolerance: float = 0.02
    estimate_drift: bool = False
    gate: float = 4.0

    def __post_init__(self) -> None:
        if self.calibrate is not None:
            mode = member("CalibrationParams.calibrate", self.calibrate, CalibrateMode)
            object.__setattr__(self, "calibrate", mode.value)
        for name in ("initial_velocity_factor", "forgetting_time", "tolerance", "gate"):
            v = getattr(self, name)
            if v is None and name in ("initial_velocity_factor", "forgetting_time"):
                continue
            v = finite_real(f"CalibrationParams.{name}", v, lo=0, lo_open=True)
            object.__setattr__(self, name, v)
        drift = flag("CalibrationParams.estimate_drift", self.estimate_drift)
        object.__setattr__(self, "estimate_drift", drift)

    def resolve(self, default: str) -> CalibrationParams:
        """These parameters with `calibrate` set to `default` where it is None."""
        return self if self.calibrate is not None else replace(self, calibrate=default)

    @property
    def online(self) -> bool:
        """Whether v is estimated (None counts as off)."""
        return self.calibrate == CalibrateMode.ONLINE.value


@dataclass(frozen=True, eq=False)
class StepResiduals:
    """One step's per-bead residuals, as the calibration computed them: what a bead did
    against what the model predicted from the same start.

    Attributes:
        start: observed positions at the step's start [µm], shape (N, 2).
        predicted: the model's prediction from `start` at `velocity_factor` [µm], (N, 2)
            (NaN rows where `start` was not finite).
        observed: observed positions at the step's end [µm], (N, 2).
        valid: beads freshly detected at both frames, (N,) bool.
        elapsed: the step's duration [s].
        velocity_factor: the v of `predicted`.
    """

    start: np.ndarray
    predicted: np.ndarray
    observed: np.ndarray
    valid: np.ndarray
    elapsed: float
    velocity_factor: float

    @property
    def residuals(self) -> np.ndarray:
        """observed − predicted [µm], (N, 2)."""
        return self.observed - self.predicted


ITERATIONS = 4
"""Most linearisations of one step's update (iterated extended Kalman filter)."""
ITERATION_TOLERANCE = 0.005
"""A step's update has settled when re-linearising moves v̂ by less than this fraction."""

LINEARISATION_GRID = 0.0025
"""The estimator re-linearises about v̂ rounded to this relative grid, so that the per-v
models of `ScanPredictor` are reused once the estimate settles (the linearisation point
enters the update exactly, so rounding costs nothing but curvature)."""


def _quantised(v: float) -> float:
    return float(math.exp(round(math.log(v) / LINEARISATION_GRID) * LINEARISATION_GRID))


class OnlineCalibration:
    """Estimates v from each step and keeps the controller's model near the estimate.

    Args:
        controller: an engine `Controller` (anything with a `.model` attribute that
            `propose` reads).
        params: `CalibrationParams` (online or off; off only records the model's v).
        diffusion: D [µm²/s] for the measurement noise.
        detection_noise: σ [µm] for the measurement noise.
        builds: the `MapBuilds` that hands the controller its new models; None = one
            that builds step maps (tests pass one with a fake builder).
    """

    def __init__(
        self,
        controller,
        params: CalibrationParams,
        *,
        diffusion: float = DEFAULT_DIFFUSION,
        detection_noise: float = DEFAULT_DETECTION_NOISE,
        builds: MapBuilds | None = None,
    ) -> None:
        self.controller = controller
        self.params = params
        v0 = params.initial_velocity_factor
        if v0 is not None and v0 != controller.model.params.velocity_factor:
            controller.model = model_with_velocity_factor(controller.model, v0)
        v0 = controller.model.params.velocity_factor
        self.estimator = VelocityEstimator(
            v0,
            forgetting_time=params.forgetting_time,
            drift=params.estimate_drift,
            diffusion=diffusion,
            detection_noise=detection_noise,
            gate=params.gate,
        )
        self.predictor = ScanPredictor(controller.model)
        self.rebuilds = 0
        """How often a new model was asked for (`builds` hands it over)."""
        self.builds = builds if builds is not None else MapBuilds(controller)
        self.background = False
        """Whether new models' maps are built in the background (set from the `Runner`:
        its decisions charged their measured time)."""
        self.last: EstimatorUpdate | None = None
        self.residuals: StepResiduals | None = None
        """The per-bead residuals of the last step folded in (None after a step
        without a scan): what `StuckDetector` reads."""

    @property
    def online(self) -> bool:
        """Whether v is estimated."""
        return self.params.online

    def after_observe(self, runner, observation, last_record) -> None:
        """`Runner` hook: fold in the step that led to this observation.

        The step's start is the record's observed positions, its end this observation's;
        beads not freshly detected at either frame, and beads the runner has found stuck
        (`Runner.stuck_beads`), are left out; a step that applied no scan only lets the
        estimator forget. First, a model whose maps were built in the background since the
        last observation is handed to the controller.
        """
        self.residuals = None
        self.background = _measured(runner)
        self.builds.poll()
        if last_record is None or not self.params.online:
            return
        elapsed = float(last_record.elapsed)
        if not getattr(last_record, "applied", True):
            self.last = self.estimator.skip(elapsed)
            return
        valid = None
        for fresh in (getattr(last_record, "fresh", None), getattr(observation, "fresh", None)):
            if fresh is not None:
                f = np.asarray(fresh, dtype=bool)
                valid = f if valid is None else valid & f
        start = np.asarray(last_record.observed, dtype=np.float64)
        end = np.asarray(observation.positions, dtype=np.float64)
        if start.shape != end.shape:
            self.last = self.estimator.skip(elapsed)
            return
        stuck = [i for i in getattr(runner, "stuck_beads", ()) if i < len(start)]
        if stuck:  # found stuck (`StuckDetector`): they do not follow the flow
            valid = np.ones(len(start), dtype=bool) if valid is None else valid.copy()
            valid[stuck] = False
        self.after_step(start, last_record.decision, end, elapsed=elapsed, valid=valid)

    @property
    def velocity_factor(self) -> float:
        """The current estimate (the model's v when calibration is off)."""
        if not self.params.online:
            return float(self.controller.model.params.velocity_factor)
        return self.estimator.velocity_factor

    @property
    def sd(self) -> float:
        """Standard deviation of the estimate (NaN when off)."""
        return self.estimator.sd if self.params.online else math.nan

    def after_step(
        self, start, decision, observed, *, elapsed: float, valid=None
    ) -> EstimatorUpdate | None:
        """Fold one step in: `start` observed before it, `observed` after (both (N, 2)).

        Returns the estimator's update (None when calibration is off).
        """
        if not self.params.online:
            return None
        est = self.estimator
        program = scan_program(decision)
        if not program:
            self.last = est.skip(elapsed)
            return self.last
        # Iterated update: re-linearise this step about the new estimate until it settles,
        # so that a large first correction carries no curvature bias into the history.
        state = est.snapshot()
        v = _quantised(est.velocity_factor)
        for _ in range(ITERATIONS):
            predicted, sens = self.predictor.predict(start, program=program, velocity_factor=v)
            est.restore(state)
            self.last = est.update(
                start=start,
                observed=observed,
                predicted=predicted,
                sensitivity=sens,
                model_velocity_factor=v,
                elapsed=elapsed,
                valid=valid,
            )
            self.residuals = StepResiduals(
                np.asarray(start, dtype=np.float64),
                predicted,
                np.asarray(observed, dtype=np.float64),
                np.ones(len(predicted), dtype=bool) if valid is None else np.asarray(valid, bool),
                float(elapsed),
                v,
            )
            v_new = _quantised(est.velocity_factor)
            if abs(v_new - v) <= ITERATION_TOLERANCE * v:
                break
            v = v_new
        self._follow()
        return self.last

    def _follow(self) -> None:
        model = self.builds.target  # the model in use, or the newest being built
        v_model = model.params.velocity_factor
        v = self.estimator.velocity_factor
        if abs(v - v_model) > self.params.tolerance * v_model:
            new = model_with_velocity_factor(model, v)
            self.builds.request(new, background=self.background)
            self.rebuilds += 1


def _measured(runner) -> bool:
    """Whether `runner` charges decisions their measured wall time (real time)."""
    from .._run_params import MEASURED

    params = getattr(runner, "params", None)
    return getattr(params, "decision_time", None) == MEASURED
