"""Stuck beads: found from the per-bead residuals, then kept as obstacles.

A bead stuck to the glass does not follow the flow. The loop finds it from what the
online calibration already computes every step (`StepResiduals`: the observed end of a
step against the model's prediction from the observed start), or, where calibration is
off, from the same scan-by-scan prediction (`ScanPredictor`) at the model's v.

**The rule.** For bead i and one step, d = predicted − start is the displacement the model
predicted and a = (observed − start) · d / |d| how far the bead really went along it. The
noise of a is s = √R per axis, R = 2 D Δt + 2 σ² (diffusion over the step, detection noise
at both frames; floored at `NOISE_FLOOR`). A step *informs* about bead i when |d| is at
least `StuckParams.min_motion` and s, the bead was detected at both frames and, at both, no
other bead lay within `StuckParams.contact_margin` of contact (a bead pushed into a
neighbour is blocked by contact, not stuck). Over bead i's last `window` informative steps,
it is stuck when all of these hold:

- the log-likelihood ratio of "stuck" (a ~ N(0, s²)) against "free" (a ~ N(ρ |d|, s²),
  ρ = `free_ratio`) is at least `evidence`: Σ (ρ² d² − 2 ρ a |d|) / (2 s²);
- together the steps covered less than `fraction` of Σ|d| along d;
- at least `min_strong` of them were strong (|d| ≥ 3 s), and each strong one covered less
  than `step_fraction` of its |d|.

A free bead under a model that is 20 % too fast makes a ≈ 0.8 |d|: its log-likelihood
ratio falls with every step (the mean term is (ρ² − 2 ρ · 0.8) d² / 2 s² < 0), so neither
model error nor noise marks it; a stuck bead pushed by a few micrometres gains tens per
step and is found after its second strong step.

**What follows.** A stuck bead stays stuck for the rest of the run. The controller's model
holds it in place (`Controller.set_stuck`: a `tvflow.kernels.PinnedFlow`), so it is an
obstacle for the repulsion term, apart pairs and contacts; its goal is where it is (the
loop hands the controller its observed position in place of a target), so it is out of
the objective as a moving bead; the RMS of the loop (stop test, records) is over the free
beads. The targets are reassigned among the free beads by `assign_free`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from tvflow.core import BEAD_RADIUS_DEFAULT, count, finite_real, flag

from ._objective import rms_distance

NOISE_FLOOR = 0.02
"""Smallest noise scale s [µm] of one step's along-prediction displacement (a noiseless
simulation still has round-off and chunking between the plant and the model)."""

BLOCKED_COST = 1e9
"""[µm²] added to the cost of a target within contact of a stuck bead: the free beads
take such a target only when no other is left."""


@dataclass(frozen=True)
class StuckParams:
    """How the loop finds stuck beads (`[run] detect_stuck`, see the module docstring).

    Attributes:
        enabled: look for stuck beads at all.
        window: a bead's informative steps kept (the most recent ones).
        evidence: the least log-likelihood ratio, stuck against free (a bead that
            covers `free_ratio` of its predicted displacement), over the window.
        free_ratio: ρ, the least share of |d| a free bead covers (the model may be
            too fast by 1/ρ before a free bead looks stuck).
        fraction: the most of Σ|d| the window's steps of a stuck bead cover along d.
        step_fraction: the most of |d| each strong step (|d| ≥ 3 s) of it covers.
        min_strong: strong steps the window needs.
        min_motion: [µm] the least predicted displacement |d| of an informative step
            (and at least one noise standard deviation s).
        contact_margin: [µm] a bead whose surface gap to another is below this at the
            start or the end of a step is not judged on that step.
        radius: bead radius [µm] (contact distances; targets within 2 r of a stuck bead
            count as blocked).
        diffusion: D [µm²/s] for the noise scale.
        detection_noise: σ [µm] for the noise scale.
    """

    enabled: bool = True
    window: int = 6
    evidence: float = 25.0
    free_ratio: float = 0.5
    fraction: float = 0.25
    step_fraction: float = 0.5
    min_strong: int = 2
    min_motion: float = 0.3
    contact_margin: float = 0.5
    radius: float = BEAD_RADIUS_DEFAULT
    diffusion: float = 0.01
    detection_noise: float = 0.02

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "enabled", flag("StuckParams.enabled", self.enabled))
        set_(self, "window", count("StuckParams.window", self.window, lo=1, hi=50))
        set_(self, "min_strong", count("StuckParams.min_strong", self.min_strong, lo=1, hi=50))
        for name in ("free_ratio", "fraction", "step_fraction"):
            v = finite_real(f"StuckParams.{name}", getattr(self, name), lo=0, hi=1, lo_open=True)
            set_(self, name, v)
        for name in ("evidence", "min_motion", "contact_margin", "diffusion", "detection_noise"):
            set_(self, name, finite_real(f"StuckParams.{name}", getattr(self, name), lo=0))
        set_(self, "radius", finite_real("StuckParams.radius", self.radius, lo=0, lo_open=True))

    def noise(self, elapsed: float) -> float:
        """s [µm]: the standard deviation of one step's displacement along a direction."""
        r = 2.0 * self.diffusion * max(elapsed, 0.0) + 2.0 * self.detection_noise**2
        return max(math.sqrt(r), NOISE_FLOOR)


@dataclass(frozen=True)
class StuckBead:
    """A bead found stuck: its index and the step whose observation revealed it."""

    particle: int
    step: int

    def to_dict(self) -> dict:
        """{"particle": i, "step": s} (the `stuck_particles` entries of `--json`)."""
        return {"particle": int(self.particle), "step": int(self.step)}


def _clear(positions: np.ndarray, gap: float) -> np.ndarray:
    """(N,) True where bead i's centre is farther than `gap` from every other's."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 2:
        return np.ones(len(p), dtype=bool)
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    d = np.where(np.isfinite(d), d, np.inf)
    return d.min(axis=1) > gap


def along_prediction(start, predicted, observed) -> tuple[np.ndarray, np.ndarray]:
    """(|d|, a) per bead [µm], (N,) each: the predicted displacement's length and the
    observed displacement's component along it (NaN where any input is not finite)."""
    d = np.asarray(predicted, dtype=np.float64) - np.asarray(start, dtype=np.float64)
    o = np.asarray(observed, dtype=np.float64) - np.asarray(start, dtype=np.float64)
    length = np.linalg.norm(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.sum(o * d, axis=1) / length
    return length, a


class StuckDetector:
    """Finds stuck beads after every step (a `Runner` hook; see the module docstring).

    Args:
        params: `StuckParams`.

    Attributes:
        found: the stuck beads in the order found (`StuckBead`).
    """

    def __init__(self, params: StuckParams | None = None) -> None:
        self.params = params or StuckParams()
        self.found: list[StuckBead] = []
        self._history: dict[int, deque] = {}
        self._predictor = None
        self._predictor_model = None

    @property
    def stuck(self) -> tuple[int, ...]:
        """Indices of the beads found stuck, sorted."""
        return tuple(sorted(b.particle for b in self.found))

    def mask(self, n: int) -> np.ndarray:
        """(n,) bool, True for the stuck beads."""
        m = np.zeros(n, dtype=bool)
        m[[i for i in self.stuck if i < n]] = True
        return m

    # ------------------------------------------------------------------ the hook
    def after_observe(self, runner, observation, last_record) -> None:
        """`Runner` hook: judge the step that led to `observation`; newly stuck beads are
        handed to the controller (`set_stuck`)."""
        if not self.params.enabled or last_record is None or not last_record.applied:
            return
        res = self._residuals(runner, observation, last_record)
        if res is None:
            return
        start, predicted, observed, valid, elapsed = res
        new = self.judge(start, predicted, observed, valid, elapsed, step=last_record.step + 1)
        if new:
            set_stuck = getattr(runner.controller, "set_stuck", None)
            if set_stuck is not None:
                set_stuck(self.stuck)

    def _residuals(self, runner, observation, last_record):
        """(start, predicted, observed, valid, elapsed) of the last step: the online
        calibration's, else the same scan-by-scan prediction at the model's v."""
        cal = runner.calibration
        got = getattr(cal, "residuals", None) if getattr(cal, "online", False) else None
        if got is not None:
            return got.start, got.predicted, got.observed, got.valid, got.elapsed
        from .calibration import ScanPredictor, scan_program

        start = np.asarray(last_record.observed, dtype=np.float64)
        end = np.asarray(observation.positions, dtype=np.float64)
        program = scan_program(last_record.decision)
        if start.shape != end.shape or not program:
            return None
        model = getattr(runner.controller, "model", None)
        if model is None:
            return None
        model = getattr(model, "base", model)  # the flow, without the pins of stuck beads
        if self._predictor is None or self._predictor_model is not model:
            self._predictor, self._predictor_model = ScanPredictor(model), model
        predicted, _ = self._predictor.predict(
            start, program=program, velocity_factor=model.params.velocity_factor
        )
        valid = np.ones(len(start), dtype=bool)
        for fresh in (last_record.fresh, observation.fresh):
            if fresh is not None:
                valid &= np.asarray(fresh, dtype=bool)
        return start, predicted, end, valid, float(last_record.elapsed)

    # ------------------------------------------------------------------ the rule
    def judge(self, start, predicted, observed, valid, elapsed: float, *, step: int) -> list[int]:
        """Fold one step in (positions (N, 2) [µm], `valid` (N,) bool, `elapsed` [s]);
        returns the beads newly found stuck at `step`."""
        p = self.params
        s = p.noise(float(elapsed))
        length, along = along_prediction(start, predicted, observed)
        gap = 2.0 * p.radius + p.contact_margin
        judged = np.asarray(valid, dtype=bool) & np.isfinite(length) & np.isfinite(along)
        judged &= length >= max(p.min_motion, s)
        judged &= _clear(start, gap) & _clear(observed, gap)
        stuck = set(self.stuck)
        new: list[int] = []
        for i in (int(k) for k in np.flatnonzero(judged)):
            if i in stuck:
                continue
            h = self._history.setdefault(i, deque(maxlen=p.window))
            h.append((float(length[i]), float(along[i]), s))
            if self._is_stuck(h):
                self.found.append(StuckBead(i, int(step)))
                new.append(i)
        return new

    def _is_stuck(self, history) -> bool:
        """The rule of the module docstring over one bead's informative steps."""
        p = self.params
        d, a, s = (np.array(col) for col in zip(*history, strict=True))
        strong = d >= 3.0 * s
        if strong.sum() < p.min_strong or not (a[strong] < p.step_fraction * d[strong]).all():
            return False
        if not a.sum() < p.fraction * d.sum():
            return False
        rho = p.free_ratio
        # log N(a; 0, s²) − log N(a; ρ|d|, s²), summed over the window
        llr = float(np.sum(((rho * d) ** 2 - 2.0 * rho * a * d) / (2.0 * s**2)))
        return llr >= p.evidence

    def summary_extra(self) -> dict:
        """`stuck_particles`: [{"particle": i, "step": s}, ...] in the order found."""
        return {"stuck_particles": [b.to_dict() for b in self.found]}


# ---------------------------------------------------------------------- after the find
def assign_free(positions, targets, stuck, *, contact: float = 2.0 * BEAD_RADIUS_DEFAULT):
    """Particle → target with stuck beads (a permutation of range(N), N = M).

    The free beads take the targets that minimise their summed squared distances
    (rectangular Hungarian, `scipy.optimize.linear_sum_assignment`); a target within
    `contact` [µm] of a stuck bead is blocked (it costs `BLOCKED_COST` more), so it is
    taken last. With more targets than free beads the ones left over stay empty: the
    stuck beads are given them (nearest first, again by Hungarian), and the loop steers a
    stuck bead to where it is, not to its target.

    Args:
        positions: (N, 2) [µm]; targets: (N, 2) [µm]; stuck: indices of stuck beads.
    """
    from scipy.optimize import linear_sum_assignment

    from ._assignment import squared_distance_matrix

    p = np.asarray(positions, dtype=np.float64)
    t = np.asarray(targets, dtype=np.float64)
    if p.shape != t.shape:
        raise ValueError(f"need as many targets as particles, got {len(t)} for {len(p)}")
    n = len(p)
    mask = np.zeros(n, dtype=bool)
    mask[list(stuck)] = True
    free, held = np.flatnonzero(~mask), np.flatnonzero(mask)
    out = np.full(n, -1, dtype=np.intp)
    cost = squared_distance_matrix(p, t)
    if len(held):
        blocked = np.any(squared_distance_matrix(p[held], t) < contact**2, axis=0)
        cost = cost + BLOCKED_COST * np.asarray(blocked, dtype=np.float64)[None, :]
    rows, cols = linear_sum_assignment(cost[free])
    out[free[rows]] = cols
    left = np.setdiff1d(np.arange(n), cols)
    if len(held):
        rows, cols = linear_sum_assignment(cost[np.ix_(held, left)])
        out[held[rows]] = left[cols]
    return out


def steered_targets(targets, assignment, observed, stuck) -> np.ndarray:
    """The targets handed to the controller [µm] (M, 2): each stuck bead's (empty)
    target replaced by its observed position, so that its goal is to stay."""
    t = np.array(targets, dtype=np.float64)
    idx = [int(i) for i in stuck]
    if idx:
        t[np.asarray(assignment)[idx]] = np.asarray(observed, dtype=np.float64)[idx]
    return t


def free_rms(positions, goal, stuck) -> float:
    """RMS distance [µm] of the free beads (all but `stuck`) to their goals (N, 2)."""
    p = np.asarray(positions, dtype=np.float64)
    keep = np.ones(len(p), dtype=bool)
    keep[list(stuck)] = False
    if not keep.any():
        return math.nan
    return float(rms_distance(p[keep], np.asarray(goal, dtype=np.float64)[keep]))
