"""The controller protocol: what the loop, the pipeline and the planner call.

A controller is a subclass of `Controller`, built by `make_controller` from
`[controller] method` (see `_registry`): a built-in ("random-search", "best-of-batch",
"mpc") or a plug-in named "package.module:Class". The loop and the pipeline call only the
public methods below, and nothing branches on a method name: what differs between
controllers is a method or a class attribute of theirs.

A plug-in implements `propose`; the rest have working defaults::

    from tvflow.engine import Controller, Decision

    class Nudge(Controller):
        def propose(self, positions, targets, *, assignment=None) -> Decision:
            ...  # choose a path with self.model.trajectories, return a Decision
"""

from __future__ import annotations

import abc
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np
from tvflow.core import finite_real, indices
from tvflow.kernels import PinnedFlow

from ._decision import PAPER_CANDIDATES, ControllerParams, Decision
from ._objective import ObjectiveParams, objective
from ._registry import ControllerLookupError, resolve_controller


def pipeline_durations(durations, period: float, reserve: float) -> tuple[float, ...]:
    """Scan durations capped at T − reserve (None = the full period), in the given order."""
    top = period - reserve
    if top <= 0:
        raise ValueError(f"pipeline reserve {reserve:g} s leaves no scan time in {period:g} s")
    given = (period,) if durations is None else tuple(durations)
    return tuple(min(float(d), top) for d in given)


class Controller(abc.ABC):
    """The base of every controller: proposes a step, predicts it, refines a plan.

    Args:
        params: what the controller may do (`params.method` is its registry name).
        model: the controller's `tvflow.kernels.FlowModel` (its prediction of the
            sample). Online calibration replaces `self.model` between steps.
        objective: the objective weights (σ).
        period: the feedback period Δt [s]; the default scan duration.
        rng: a numpy Generator, or a seed for one (the controller's random stream).

    Class attributes:
        default_max_candidates: `ControllerParams.max_candidates` where the scenario leaves
            it out.
        options: the method-specific `ControllerParams` fields this controller reads
            (of "segments", "horizon", "max_temperature_rise"); setting one for a
            controller that does not read it is refused.
        hard_constraints: whether it keeps a goal's hard constraints (apart pairs,
            protected zones) given through a `set_constraints(Constraints)` method the
            `Runner` calls; a scenario with such constraints needs one that does.
    """

    default_max_candidates: ClassVar[int] = PAPER_CANDIDATES
    options: ClassVar[frozenset[str]] = frozenset()
    hard_constraints: ClassVar[bool] = False

    def __init__(
        self,
        params: ControllerParams,
        *,
        model,
        objective: ObjectiveParams,
        period: float,
        rng=None,
    ) -> None:
        if not isinstance(params, ControllerParams):
            raise ValueError(f"params must be a ControllerParams, got {type(params).__name__}")
        if not isinstance(objective, ObjectiveParams):
            raise ValueError(
                f"objective must be an ObjectiveParams, got {type(objective).__name__}"
            )
        self.params = params
        self._stuck: tuple[int, ...] = ()
        self.model = model
        self.objective = objective
        self.period = finite_real("period", period, lo=0, lo_open=True, unit="s")
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    @property
    def model(self):
        """The controller's `FlowModel`; with stuck beads (`set_stuck`) a
        `tvflow.kernels.PinnedFlow` over it that holds them in place. Setting it (online
        calibration does) keeps the pins."""
        return self._model

    @model.setter
    def model(self, model) -> None:
        if isinstance(model, PinnedFlow):
            model = model.base
        self._model = PinnedFlow(model, self._stuck) if self._stuck else model

    @property
    def stuck(self) -> tuple[int, ...]:
        """Indices of the beads this controller treats as stuck (obstacles), sorted."""
        return self._stuck

    def set_stuck(self, stuck) -> None:
        """Beads found stuck (the loop's stuck-bead detector): from now on the model's
        predictions hold them where they are (they stay in the repulsion term, apart
        pairs and contacts as obstacles; the loop gives each the goal to stay)."""
        self._stuck = tuple(sorted(indices("stuck", stuck)))
        self.model = self._model

    @property
    def method(self) -> str:
        """The registry name (or "module:Class") this controller was built from."""
        return self.params.method

    # ------------------------------------------------------------------ the step
    @abc.abstractmethod
    def propose(self, positions, targets, *, assignment=None, deadline=None) -> Decision:
        """Choose the scan program for one step.

        Args:
            positions: observed particle positions [µm], shape (N, 2).
            targets: target positions [µm], shape (N, 2).
            assignment: particle i goes to ``targets[assignment[i]]``; None = the
                controller assigns (e.g. `tvflow.engine.assign`).
            deadline: a `time.perf_counter()` instant [s] by which to return the best
                plan so far, or None. A controller whose `propose` does not take
                ``deadline=`` is called without it (and does its fixed work). Further
                options are keyword-only.

        Returns:
            The `Decision`: its predicted positions in the order of `positions`; a
            stalled one (path None) applies no scan.
        """

    def predicted_trajectory(
        self, positions, decision: Decision, *, record_every: int
    ) -> np.ndarray:
        """The model's trajectory through every segment of `decision` [µm], shape (N, K, 2).

        Frame 0 is `positions`; frames are `record_every` scans apart within a segment.
        Stalled decisions give the positions as a single frame.
        """
        p = np.asarray(positions, dtype=np.float64)
        if decision.path is None:
            return p[:, None, :].copy()
        frames = [p[:, None, :]]
        q = p
        for seg in decision.segments:
            _, hist = self.model.trajectories(
                q, seg.path[None], scan_count=seg.scan_count, record_every=record_every
            )
            frames.append(hist[0][:, 1:])
            q = hist[0][:, -1]
        return np.concatenate(frames, axis=1)

    def accepts(self, sigma: float, sigma_now: float) -> bool:
        """The acceptance rule of a predicted σ against σ now (default: any decrease)."""
        return sigma < sigma_now

    # ------------------------------------------------------------------ pipelining
    def refine_plan(
        self, positions, goal, plan: Decision, *, sigma_now: float, pipeline, rng
    ) -> Decision | None:
        """`plan`, made during the last scan for predicted positions, fitted to the
        observed `positions`; None when nothing acceptable remains (the step stalls).

        The default re-predicts the plan's program from `positions` and keeps it if
        `accepts` its σ. `decision_ms` is set by the caller. A subclass whose
        `refine_plan` takes a ``deadline=`` keyword (a `time.perf_counter()` instant, or
        None) gets the check's deadline: the frame plus the pipeline's reserve where
        decisions are charged their measured time.

        Args:
            positions: observed positions [µm], shape (N, 2).
            goal: each particle's assigned target [µm], shape (N, 2).
            plan: a non-stalled `Decision` of this controller.
            sigma_now: σ at `positions`.
            pipeline: the loop's `PipelineParams` (neighbourhood sizes).
            rng: a numpy Generator for any random perturbation.
        """
        x = np.asarray(positions, dtype=np.float64)
        for seg in plan.segments:
            x = self.model.trajectories(x, seg.path[None], scan_count=seg.scan_count)[0]
        sigma = float(objective(x[None], goal, self.objective)[0])
        if not self.accepts(sigma, sigma_now):
            return None
        return replace(
            plan,
            predicted_positions=x,
            predicted_objective=sigma,
            current_objective=sigma_now,
            candidates_evaluated=1,
        )

    @classmethod
    def pipelined_params(
        cls, params: ControllerParams, *, period: float, reserve: float
    ) -> tuple[ControllerParams, float]:
        """(params, scan time [s]) for a pipelined loop with `reserve` s kept for the
        plan's check: by default every scan duration is capped at T − reserve and the
        controller keeps the period T."""
        durations = pipeline_durations(params.durations, period, reserve)
        return replace(params, durations=durations), period


def controller_class(method: str) -> type[Controller]:
    """The `Controller` subclass for `method` (a registered name or "module:Class").

    Raises:
        ControllerLookupError: (a ValueError) unknown name, module not found, attribute
            missing, or not a `Controller` subclass; one line naming the method.
    """
    factory: Any = resolve_controller(method)
    if not (isinstance(factory, type) and issubclass(factory, Controller)):
        raise ControllerLookupError(
            f"controller.method {method!r}: {getattr(factory, '__name__', factory)!r} is not "
            "a tvflow.engine.Controller subclass"
        )
    return factory


def make_controller(
    params: ControllerParams, *, model, objective: ObjectiveParams, period: float, rng=None
) -> Controller:
    """The controller for `params.method` (see `Controller` for the arguments)."""
    cls = controller_class(params.method)
    return cls(params, model=model, objective=objective, period=period, rng=rng)
