"""Online estimation of the velocity factor v from every step's observed displacements.

Each step with a scan gives, for every particle i, the observed position after the step
y_i, the model's prediction p_i = Φ_{v₀}(x_i) from the observed start x_i at the model's
velocity factor v₀, and its sensitivity s_i = ∂Φ/∂v at v₀. Linearised about v₀,

    y_i = p_i + s_i (v − v₀) + u Δt + e_i,      e_i ~ N(0, R I₂),

with R = 2 D Δt + 2 σ² per axis (diffusion over the whole step, detection noise at both
frames) and u an optional slow stage drift [µm/s]. The estimator is recursive least
squares with exponential forgetting over time (equivalently, a Kalman filter whose
parameter covariance grows by the factor e^{Δt/τ} per step): the state θ = (v[, u_x, u_y])
and its covariance P are updated in closed form after each step.

Robustness:
- particles that are not finite (lost), masked out (stale, merged), or whose innovation
  is beyond `gate` standard deviations of its predicted spread are left out of the update;
- only particles the scan moved measurably (predicted displacement >= `min_displacement`,
  default one measurement standard deviation √R) inform v; the others can still inform the
  drift;
- a step without a scan, or without one usable particle, carries no information: θ is
  kept and P only grows by the forgetting (never beyond the prior).

Every step re-linearises about the current estimate (the caller predicts at the model's
current v), so a large initial mismatch converges as a recursive Gauss–Newton fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import finite_real

DEFAULT_DIFFUSION = 0.01
"""D [µm²/s] assumed when the caller does not know it (3 µm beads in 60 % glycerol)."""
DEFAULT_DETECTION_NOISE = 0.02
"""σ [µm] of a detected position, per axis, assumed when unknown."""


ROBUST_MIN = 3
"""Usable particles from which a step is gated on its own robust fit."""
ROBUST_ITERATIONS = 4
"""Reweighting passes of that fit."""
ROBUST_SCALE = 1.5
"""Tukey's biweight cut-off, in units of the gate."""


def _positive(name: str, value, *, allow_none: bool = False, allow_zero: bool = False):
    if value is None and allow_none:
        return None
    return finite_real(f"VelocityEstimator {name}", value, lo=0, lo_open=not allow_zero)


@dataclass(frozen=True)
class EstimatorUpdate:
    """What one `VelocityEstimator.update` did.

    Attributes:
        velocity_factor: the estimate after the update.
        sd: its standard deviation.
        used: particles that informed the update.
        rejected: finite, valid particles left out by the outlier gate.
        informative: whether the step changed the estimate (a scan and >= 1 usable particle).
    """

    velocity_factor: float
    sd: float
    used: int
    rejected: int
    informative: bool


class VelocityEstimator:
    """Recursive least squares with forgetting for v (and optionally a stage drift).

    Args:
        initial: the starting estimate v₀ (> 0).
        prior_sd: standard deviation of v₀; default half of it.
        forgetting_time: τ [s]; past steps weigh e^{−age/τ}. None = never forget.
        drift: also estimate a constant-velocity stage drift u [µm/s].
        drift_prior_sd: standard deviation of the drift prior [µm/s].
        diffusion: D [µm²/s] of the particles.
        detection_noise: σ [µm] of each observed position, per axis.
        gate: outlier gate in standard deviations of each particle's innovation.
        min_displacement: [µm] a particle informs v only if the model predicts it moves at
            least this far; None = one measurement standard deviation √R.
        bounds: (lo, hi) the estimate is clamped to; default (v₀/50, 50 v₀).
    """

    def __init__(
        self,
        initial: float,
        *,
        prior_sd: float | None = None,
        forgetting_time: float | None = None,
        drift: bool = False,
        drift_prior_sd: float = 0.1,
        diffusion: float = DEFAULT_DIFFUSION,
        detection_noise: float = DEFAULT_DETECTION_NOISE,
        gate: float = 4.0,
        min_displacement: float | None = None,
        bounds: tuple[float, float] | None = None,
    ) -> None:
        v0 = _positive("initial", initial)
        sd0 = _positive("prior_sd", prior_sd, allow_none=True)
        self.forgetting_time = _positive("forgetting_time", forgetting_time, allow_none=True)
        self.diffusion = _positive("diffusion", diffusion, allow_zero=True)
        self.detection_noise = _positive("detection_noise", detection_noise, allow_zero=True)
        self.gate = _positive("gate", gate)
        self.min_displacement = _positive(
            "min_displacement", min_displacement, allow_none=True, allow_zero=True
        )
        self.drift = bool(drift)
        lo, hi = bounds if bounds is not None else (v0 / 50.0, v0 * 50.0)
        if not (0 < lo <= v0 <= hi):
            raise ValueError(
                f"VelocityEstimator bounds must hold 0 < lo <= {v0} <= hi, got {bounds}"
            )
        self.bounds = (float(lo), float(hi))
        k = 3 if self.drift else 1
        self._theta = np.zeros(k)
        self._theta[0] = v0
        p0 = np.zeros((k, k))
        p0[0, 0] = (0.5 * v0 if sd0 is None else sd0) ** 2
        if self.drift:
            d = _positive("drift_prior_sd", drift_prior_sd) ** 2
            p0[1, 1] = p0[2, 2] = d
        self._prior = p0
        self._P = p0.copy()
        self.steps = 0
        """Updates with information so far."""

    # ------------------------------------------------------------------ state
    @property
    def velocity_factor(self) -> float:
        """The current estimate of v."""
        return float(self._theta[0])

    @property
    def sd(self) -> float:
        """Standard deviation of the estimate of v."""
        return float(math.sqrt(max(self._P[0, 0], 0.0)))

    @property
    def drift_velocity(self) -> np.ndarray | None:
        """Estimated stage drift [µm/s], shape (2,), or None when not estimated."""
        return self._theta[1:].copy() if self.drift else None

    def measurement_variance(self, elapsed: float) -> float:
        """R [µm²] per axis for a step lasting `elapsed` seconds: 2 D Δt + 2 σ²."""
        return 2.0 * self.diffusion * elapsed + 2.0 * self.detection_noise**2

    def snapshot(self) -> tuple:
        """The state, for `restore` (an iterated update re-linearises from it)."""
        return self._theta.copy(), self._P.copy(), self.steps

    def restore(self, state: tuple) -> None:
        """Return to a `snapshot`."""
        theta, P, steps = state
        self._theta, self._P, self.steps = theta.copy(), P.copy(), steps

    # ------------------------------------------------------------------ update
    def _forget(self, elapsed: float) -> None:
        if self.forgetting_time is not None and elapsed > 0:
            self._P = self._P * math.exp(elapsed / self.forgetting_time)
            # Never less certain than before any data.
            if self._P[0, 0] > self._prior[0, 0]:
                self._P = self._P * (self._prior[0, 0] / self._P[0, 0])

    def skip(self, elapsed: float) -> EstimatorUpdate:
        """A step without information (no scan): only forgetting acts."""
        self._forget(_positive("elapsed", elapsed, allow_zero=True))
        return EstimatorUpdate(self.velocity_factor, self.sd, 0, 0, False)

    def update(
        self,
        *,
        start,
        observed,
        predicted,
        sensitivity,
        model_velocity_factor: float,
        elapsed: float,
        valid=None,
    ) -> EstimatorUpdate:
        """Fold in one step.

        Args:
            start: observed positions the prediction started from [µm], shape (N, 2).
            observed: observed positions after the step [µm], shape (N, 2); NaN = lost.
            predicted: the model's prediction from `start` at `model_velocity_factor`
                [µm], shape (N, 2).
            sensitivity: ∂(predicted)/∂v [µm], shape (N, 2).
            model_velocity_factor: v₀, the velocity factor of `predicted`.
            elapsed: time between the two observations [s] (diffusion acts over all of it).
            valid: optional (N,) bool mask; False leaves a particle out (stale, merged).
        """
        dt = _positive("elapsed", elapsed, allow_zero=True)
        v_lin = _positive("model_velocity_factor", model_velocity_factor)
        x0 = np.asarray(start, dtype=np.float64)
        y = np.asarray(observed, dtype=np.float64)
        p = np.asarray(predicted, dtype=np.float64)
        s = np.asarray(sensitivity, dtype=np.float64)
        n = len(x0)
        for name, a in (("start", x0), ("observed", y), ("predicted", p), ("sensitivity", s)):
            if a.shape != (n, 2):
                raise ValueError(f"{name} must have shape ({n}, 2), got {a.shape}")
        ok = np.isfinite(x0).all(1) & np.isfinite(y).all(1) & np.isfinite(p).all(1)
        ok &= np.isfinite(s).all(1)
        if valid is not None:
            mask = np.asarray(valid, dtype=bool)
            if mask.shape != (n,):
                raise ValueError(f"valid must have shape ({n},), got {mask.shape}")
            ok &= mask
        self._forget(dt)
        R = self.measurement_variance(dt)
        if R <= 0:
            R = 1e-12
        threshold = math.sqrt(R) if self.min_displacement is None else self.min_displacement
        moved = np.zeros(n, dtype=bool)
        moved[ok] = np.hypot(*(p[ok] - x0[ok]).T) >= threshold
        use = ok & (moved | self.drift)
        if not use.any():
            return EstimatorUpdate(self.velocity_factor, self.sd, 0, 0, False)
        k = len(self._theta)
        # Measurement rows, two per particle: H θ with H = [s_i, Δt I₂].
        H = np.zeros((n, 2, k))
        H[:, :, 0] = np.where(moved[:, None], s, 0.0)
        if self.drift:
            H[:, 0, 1] = H[:, 1, 2] = dt
        # Innovation against the current estimate (θ, not v₀).
        z = y - p + s * v_lin  # = s v + u Δt + e  (particles not moved: s taken as 0)
        z = np.where(moved[:, None], z, y - p)
        nu = z - H @ self._theta
        keep = self._gate(H, z, nu, use, R)
        rejected = int(use.sum() - keep.sum())
        if not keep.any() or (not self.drift and not (keep & moved).any()):
            return EstimatorUpdate(self.velocity_factor, self.sd, 0, rejected, False)
        Hk = H[keep].reshape(-1, k)
        zk = z[keep].reshape(-1)
        info = np.linalg.inv(self._P) + Hk.T @ Hk / R
        P_new = np.linalg.inv(info)
        P_new = 0.5 * (P_new + P_new.T)
        theta = self._theta + P_new @ (Hk.T @ (zk - Hk @ self._theta)) / R
        theta[0] = min(max(theta[0], self.bounds[0]), self.bounds[1])
        self._theta = theta
        self._P = P_new
        self.steps += 1
        return EstimatorUpdate(self.velocity_factor, self.sd, int(keep.sum()), rejected, True)

    def _gate(self, H, z, nu, use, R: float) -> np.ndarray:
        """Particles consistent with this step: outliers are judged against the others.

        With at least `ROBUST_MIN` usable particles, the step is fitted on its own (no
        prior: a real change of the rig moves every particle and must not be gated out)
        by iteratively reweighted least squares (Tukey's biweight), and a particle whose
        residual exceeds `gate` √R is dropped. With fewer, each innovation is judged
        against its predicted spread S_i = H_i P H_iᵀ + R I.
        """
        idx = np.flatnonzero(use)
        g2 = self.gate**2
        if len(idx) >= ROBUST_MIN:
            A = H[idx]
            b = z[idx]
            k = A.shape[2]
            w = np.ones(len(idx))
            theta = self._theta.copy()
            for _ in range(ROBUST_ITERATIONS):
                Aw = (A * w[:, None, None]).reshape(-1, k)
                M = Aw.T @ A.reshape(-1, k) + 1e-9 * np.eye(k)
                theta = np.linalg.solve(M, Aw.T @ b.reshape(-1))
                r2 = np.sum((b - A @ theta) ** 2, axis=1) / R
                w = np.clip(1.0 - r2 / (ROBUST_SCALE**2 * g2), 0.0, None) ** 2
                if not w.any():
                    break
            r2 = np.sum((b - A @ theta) ** 2, axis=1) / R
            keep = np.zeros(len(use), dtype=bool)
            keep[idx] = r2 <= g2
            return keep
        S = H @ self._P @ np.swapaxes(H, 1, 2) + R * np.eye(2)
        d2 = np.full(len(use), np.inf)
        d2[idx] = np.einsum("ni,nij,nj->n", nu[idx], np.linalg.inv(S[idx]), nu[idx])
        # χ² with 2 degrees of freedom: P(d² > g²) for a Gaussian 2-vector is e^{−g²/2}.
        return use & (d2 <= g2)
