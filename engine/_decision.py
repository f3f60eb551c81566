"""Controller parameters and the decision a controller returns."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import ScanSegment, count, finite_real, flag, frozen_array, plain

from ._deadline import deadline_setting
from ._registry import controller_names, resolve_controller

DEFAULT_METHOD = "mpc"
"""The method a scenario gets when its [controller] table names none: best of a batch of
paths × a dose ladder, refined by Levenberg–Marquardt on the step map's Jacobian, several
paths per period, a horizon when greedy stalls (`ModelPredictive`). The others built in:
"best-of-batch" (greedy: the best of `max_candidates` × every duration, if σ drops) and
"random-search" (the paper's: the first candidate improving σ by the fraction p)."""

METHOD_OPTIONS = ("segments", "horizon", "max_temperature_rise")
"""`ControllerParams` fields that only some controllers read (their `Controller.options`)."""

MPC_PATHS = 2048
"""Default `max_candidates` of "mpc": candidate paths per segment (each at every dose)."""

PAPER_CANDIDATES = 20000
"""Default `max_candidates` of "random-search" and "best-of-batch"."""


MAX_CANDIDATES = 10_000_000
"""The largest per-step candidate budget (`max_candidates`, and `batch`): at about 0.2 µs
per candidate in "map" mode (2 CPU cores) 10⁷ candidates take seconds per step, so a larger
budget is a typo, not a search."""


def _number(name: str, value, *, lo: float, hi: float = math.inf, lo_open=False) -> float:
    return finite_real(f"ControllerParams.{name}", value, lo=lo, hi=hi, lo_open=lo_open)


def _count(name: str, value, *, lo: int = 1, hi: int | None = MAX_CANDIDATES) -> int:
    return count(f"ControllerParams.{name}", value, lo=lo, hi=hi)


def _optional_count(name: str, value, hi: int) -> int | None:
    if value is None:
        return None
    return count(f"ControllerParams.{name}", value, lo=1, hi=hi)


SEGMENTS_MAX = 16
"""Largest `segments` a scenario may ask for (paths per period; "mpc" plans up to 16 under
a temperature limit)."""

HORIZON_MAX = 4
"""Largest `horizon` a scenario may ask for (steps of lookahead)."""


@dataclass(frozen=True)
class ControllerParams:
    """What a controller may do and how hard it searches.

    Attributes:
        method: the controller: a registered name ("mpc", "best-of-batch",
            "random-search", or one added with `register_controller`) or a plug-in
            "package.module:Class" (a `Controller` subclass on `PYTHONPATH`).
        required_improvement: p, the fraction by which random search must lower σ
            (σ_pred <= (1 − p) σ_now); also sets the distance cap. 0 < p <= 1.
        durations: scan durations [s] a step may use, each in (0, period]; None means
            the full period (the paper). The laser scans for the chosen one and then waits
            for the rest of the period. Best-of-batch tries every candidate path at every
            duration; random search draws each candidate's duration uniformly from the
            list (durations that round to the same scan count count once).
        window: (xmin, ymin, xmax, ymax) [µm], where scan-path centres are sampled
            uniformly (the angle is uniform in [0, 2π)).
        max_candidates: the per-step budget of candidate paths evaluated by the model
            ("mpc": paths per segment, each tried at every dose of its ladder); None =
            the controller's `default_max_candidates` (`PAPER_CANDIDATES`; "mpc":
            `MPC_PATHS`).
        batch: candidates drawn and evaluated together (data-parallel).
        min_path_distance: [µm] every particle must be at least this far from the scan
            segment (paper Fig. S4); 0 = no constraint.
        distance_cap: if true, the nearest particle must be within
            ``distance_cap_factor · (v B Δt / p)^{1/2} L^{−1/2}`` of the segment
            (the action-at-a-distance bound, paper eq. 9).
        distance_cap_factor: the factor above (> 0).
        repulsion_frames: with repulsion in σ, also evaluate V_LJ at this many evenly
            spaced frames of each predicted trajectory and use the largest, so that
            particles may not pass through each other during a scan. 0 (the paper) looks at
            the final positions only. Frames need scan-by-scan trajectories (slow in "map"
            mode).
        deadline: when a decision must return: "auto" (the loop's deadline, from the
            period and the scan, when decisions are charged their measured wall time;
            none when they are charged a fixed time), "off" (never: `max_candidates` and
            `batch` alone), or seconds from the start of each decision. Under a deadline,
            `max_candidates` and `batch` stay caps (see `tvflow.engine` `WorkBudget`).
    """

    method: str = "random-search"
    required_improvement: float = 0.05
    durations: tuple[float, ...] | None = None
    window: tuple[float, float, float, float] = (-88.8, -88.8, 88.8, 88.8)
    max_candidates: int | None = None
    batch: int = 1024
    min_path_distance: float = 0.0
    distance_cap: bool = False
    distance_cap_factor: float = 1.0
    repulsion_frames: int = 0
    segments: int | None = None
    horizon: int | None = None
    max_temperature_rise: float | None = None
    deadline: float | str = "auto"

    def __post_init__(self) -> None:
        cls = resolve_controller(self.method)  # one-line errors naming the method
        set_ = object.__setattr__
        set_(
            self,
            "required_improvement",
            _number(
                "required_improvement", self.required_improvement, lo=0.0, hi=1.0, lo_open=True
            ),
        )
        if self.durations is not None:
            if isinstance(self.durations, (str, bytes)) or not hasattr(self.durations, "__len__"):
                raise ValueError(
                    "ControllerParams.durations must be a list of seconds, "
                    f"got {plain(self.durations)}"
                )
            if len(self.durations) == 0:
                raise ValueError("ControllerParams.durations must not be empty")
            durs = tuple(
                _number(f"durations[{i}]", d, lo=0.0, lo_open=True)
                for i, d in enumerate(self.durations)
            )
            set_(self, "durations", durs)
        if isinstance(self.window, (str, bytes)) or len(self.window) != 4:
            raise ValueError(
                "ControllerParams.window must be [xmin, ymin, xmax, ymax] in µm, "
                f"got {plain(self.window)}"
            )
        win = tuple(_number(f"window[{i}]", w, lo=-math.inf) for i, w in enumerate(self.window))
        if not (win[0] < win[2] and win[1] < win[3]):
            raise ValueError(
                "ControllerParams.window cannot contain a path: it needs xmin < xmax and "
                f"ymin < ymax, got {list(win)}"
            )
        set_(self, "window", win)
        if self.max_candidates is None:
            set_(self, "max_candidates", getattr(cls, "default_max_candidates", PAPER_CANDIDATES))
        set_(self, "max_candidates", _count("max_candidates", self.max_candidates))
        set_(self, "segments", _optional_count("segments", self.segments, SEGMENTS_MAX))
        set_(self, "horizon", _optional_count("horizon", self.horizon, HORIZON_MAX))
        for name in METHOD_OPTIONS:
            if getattr(self, name) is not None and name not in getattr(cls, "options", ()):
                takers = [
                    repr(m)
                    for m in controller_names()
                    if name in getattr(resolve_controller(m), "options", ())
                ]
                raise ValueError(
                    f"ControllerParams.{name} applies to method {' or '.join(takers)} only, "
                    f"got method {self.method!r}"
                )
        if self.max_temperature_rise is not None:
            set_(
                self,
                "max_temperature_rise",
                _number("max_temperature_rise", self.max_temperature_rise, lo=0.0, lo_open=True),
            )
        set_(self, "batch", _count("batch", self.batch))
        set_(
            self,
            "repulsion_frames",
            _count("repulsion_frames", self.repulsion_frames, lo=0, hi=None),
        )
        set_(
            self, "min_path_distance", _number("min_path_distance", self.min_path_distance, lo=0.0)
        )
        set_(self, "distance_cap", flag("ControllerParams.distance_cap", self.distance_cap))
        set_(self, "deadline", deadline_setting(self.deadline))
        set_(
            self,
            "distance_cap_factor",
            _number("distance_cap_factor", self.distance_cap_factor, lo=0.0, lo_open=True),
        )


CANDIDATE_SAMPLE = 256
"""How many evaluated candidate paths a `Decision` keeps for drawing."""


@dataclass(frozen=True, eq=False)
class Decision:
    """What a controller proposes for one step.

    Attributes:
        path: the scan path [centre_x µm, centre_y µm, angle rad], shape (3,); None when
            the controller found nothing acceptable (the step is stalled, no scan).
        duration: how long the laser scans [s]; 0 when stalled.
        scan_count: scans applied, round(f · duration); 0 when stalled.
        predicted_objective: σ predicted after the scan (σ_now when stalled).
        current_objective: σ at the positions the decision was made on.
        candidates_evaluated: candidate (path, duration) outcomes the model computed.
        decision_ms: wall time of the decision [ms].
        predicted_positions: predicted particle positions after the scan [µm], shape
            (N, 2), in the order of the positions given (the given positions when stalled).
        path_distance: distance from the scan segment to the nearest particle [µm]
            (NaN when stalled).
        accepted_index: position of the chosen candidate in sampling order (None when
            stalled).
        candidate_paths: a sample of the evaluated candidate paths, the first ones in
            sampling order (at most `CANDIDATE_SAMPLE`), shape (k, 3); for viewers.
        segments: the scan program, one `ScanSegment` per path, applied in order; for
            one path, ``(ScanSegment(path, duration, scan_count),)``; () when stalled.
            `path` is the first segment's, `duration` and `scan_count` the totals.
        stall_reason: when stalled, one line saying why and what to change; else None.
        peak_temperature_rise: the largest temperature rise [K] the model predicts at any
            particle during the step (NaN where not computed).
    """

    path: np.ndarray | None
    duration: float
    scan_count: int
    predicted_objective: float
    current_objective: float
    candidates_evaluated: int
    decision_ms: float
    predicted_positions: np.ndarray
    path_distance: float = math.nan
    accepted_index: int | None = None
    candidate_paths: np.ndarray | None = None
    segments: tuple[ScanSegment, ...] = ()
    stall_reason: str | None = None
    peak_temperature_rise: float = math.nan

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", frozen_array(self.path))
        segs = tuple(self.segments)
        if not segs and self.path is not None:
            segs = (ScanSegment(self.path, self.duration, self.scan_count),)
        object.__setattr__(self, "segments", segs)
        object.__setattr__(self, "candidate_paths", frozen_array(self.candidate_paths))
        object.__setattr__(self, "predicted_positions", frozen_array(self.predicted_positions))

    @classmethod
    def idle(
        cls,
        positions,
        sigma: float,
        *,
        decision_ms: float,
        evaluated: int = 0,
        candidate_paths=None,
        stall_reason: str | None = None,
    ) -> Decision:
        """A stalled decision: no scan, σ stays `sigma`, the particles are predicted where
        they are (`positions` [µm], (N, 2)); after `evaluated` candidate outcomes in
        `decision_ms` [ms], with one line on why (`stall_reason`) where known."""
        return cls(
            path=None,
            duration=0.0,
            scan_count=0,
            predicted_objective=sigma,
            current_objective=sigma,
            candidates_evaluated=evaluated,
            decision_ms=decision_ms,
            predicted_positions=positions,
            candidate_paths=candidate_paths,
            stall_reason=stall_reason,
        )

    @property
    def stalled(self) -> bool:
        """True when no scan is applied this step."""
        return self.path is None
