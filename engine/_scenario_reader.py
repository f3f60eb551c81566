"""The scenario file's schema and its typed reader: the keys each section accepts, the
layouts of [particles] and [targets], and `ScenarioReader`, which checks one parsed TOML
document value by value with errors that name the field (`_scenario` builds the
`Scenario` with it)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields

import numpy as np
from tvflow.core import (
    COORDINATE_LIMIT_UM,
    GOAL_OBJECTIVE_KEYS,
    GOAL_TARGET_KEYS,
    GOAL_TOP_KEYS,
    GoalSpecError,
    LayoutRing,
    TvflowValueError,
    ValidationError,
    count,
    did_you_mean,
    finite_real,
    flag,
    grid_positions,
    indices,
    member,
    ring_layout,
)
from tvflow.kernels import FlowParams

from ._decision import ControllerParams
from ._objective import ObjectiveParams


class ScenarioError(TvflowValueError):
    """A scenario file or mapping is invalid; the message names the file and the field."""


@dataclass(frozen=True)
class LayoutRandom:
    """Positions uniform in a window [µm], at least `min_distance` [µm] apart."""

    count: int
    window: tuple[float, float, float, float]
    min_distance: float = 0.0


@dataclass(frozen=True)
class LayoutGrid:
    """A rows × cols grid, `spacing` [µm] centre to centre, centred on `centre` [µm]."""

    rows: int
    cols: int
    spacing: float
    centre: tuple[float, float] = (0.0, 0.0)

    def positions(self) -> np.ndarray:
        """Grid points [µm], shape (rows · cols, 2), row by row."""
        return grid_positions(self.rows, self.cols, self.spacing, self.centre)


RANDOM_PLACEMENT_TRIES = 10_000
"""Rejection-sampling attempts per particle for `LayoutRandom.min_distance`."""

MAX_PARTICLE_COUNT = 1000
"""Most particles (or targets) a scenario may lay out: far above any experiment, far below
where a decision's memory and the assignment's time run away."""


def layout_positions(layout, rng: np.random.Generator) -> np.ndarray:
    """Concrete positions [µm], shape (N, 2), for a layout (random ones drawn from `rng`)."""
    if isinstance(layout, (LayoutGrid, LayoutRing)):
        return layout.positions()
    if isinstance(layout, LayoutRandom):
        x0, y0, x1, y1 = layout.window
        out: list[np.ndarray] = []
        for i in range(layout.count):
            for _ in range(RANDOM_PLACEMENT_TRIES):
                p = rng.uniform((x0, y0), (x1, y1))
                if all(np.hypot(*(p - q)) >= layout.min_distance for q in out):
                    out.append(p)
                    break
            else:
                raise ScenarioError(
                    f"cannot place particle {i} at least {layout.min_distance:g} µm from the "
                    f"others in the window {list(layout.window)}"
                )
        return np.array(out).reshape(-1, 2)
    return np.array(layout, dtype=np.float64)


def layout_count(layout) -> int:
    """How many positions a layout holds."""
    if isinstance(layout, LayoutGrid):
        return layout.rows * layout.cols
    if isinstance(layout, (LayoutRandom, LayoutRing)):
        return layout.count
    return len(layout)


# ------------------------------------------------------------------ schema helpers
# The keys each [section] of a scenario file accepts (sweeps and tuning check their dotted
# field names against these).
SCENARIO_FIELDS = {
    "flow": {f.name for f in fields(FlowParams)},
    "step": {"duration"},
    "objective": {f.name for f in fields(ObjectiveParams)} | GOAL_OBJECTIVE_KEYS,
    "controller": {f.name for f in fields(ControllerParams)},
    "particles": {"positions", "random", "grid", "ring", "radius", "radius_sd"},
    "targets": {"positions", "random", "grid", "ring", "assign"} | GOAL_TARGET_KEYS,
    "run": {
        "max_steps",
        "stop_rms",
        "max_stalled_steps",
        "diffusion",
        "true_velocity_factor",
        "true_amplitude",
        "detection_noise",
        "decision_time",
        "diffusion_substeps",
        "frames_per_step",
        "excluded_volume",
        "stuck",
        "stuck_fraction",
        "detect_stuck",
        "record_every",
        "pipeline",
        "pipeline_tolerance",
        "pipeline_reserve",
        "latency",
    },
    "model": {
        "mode",
        "calibrate",
        "initial_velocity_factor",
        "forgetting_time",
        "calibration_tolerance",
        "estimate_drift",
        "contacts",
    },
}
TOP_FIELDS = {"seed", "name", "description", *SCENARIO_FIELDS, *GOAL_TOP_KEYS}
# The sub-keys of a `random = {...}` or `grid = {...}` layout of [particles]/[targets].
LAYOUT_FIELDS = {
    "random": {"count", "window", "min_distance"},
    "grid": {"rows", "cols", "spacing", "centre"},
}


class ScenarioReader:
    """Typed, named access to one parsed TOML document."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {message}")

    def keys(self, table: dict, allowed: set[str], where: str) -> None:
        for key in table:
            if key not in allowed:
                hint = did_you_mean(key, allowed)
                place = f"[{where}]" if where else "the top level"
                raise self.fail(
                    f"unknown key {key!r} in {place}{hint}; allowed: {', '.join(sorted(allowed))}"
                )

    def table(self, data: dict, key: str) -> dict:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(f"{key} must be a table ([{key}]), got {value!r}")
        return value

    def validated(self, check, *args, **kwargs):
        """`check(*args, **kwargs)`, a `tvflow.core` validator or reader; its error (which
        names the field: a `ValidationError` or `GoalSpecError`) as this file's
        `ScenarioError`."""
        try:
            return check(*args, **kwargs)
        except (ValidationError, GoalSpecError) as exc:
            raise self.fail(str(exc)) from None

    def number(
        self, value, field: str, *, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False
    ) -> float:
        return self.validated(
            finite_real, field, value, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open
        )

    def integer(self, value, field: str, *, lo: int = 0, hi: int | None = None) -> int:
        return self.validated(count, field, value, lo=lo, hi=hi)

    def indices(self, value, field: str, *, size: int | None = None) -> tuple[int, ...]:
        """Distinct particle indices in [0, size) (`tvflow.core.indices`)."""
        return self.validated(indices, field, value, size=size)

    def boolean(self, value, field: str) -> bool:
        return self.validated(flag, field, value)

    def choice(self, value, enum_type, field: str) -> str:
        """The value of the `enum_type` member that `value` names (a "did you mean" else)."""
        return self.validated(member, field, value, enum_type).value

    def string(self, value, field: str) -> str:
        if not isinstance(value, str):
            raise self.fail(f"{field} must be a string, got {value!r}")
        return value

    def vector(self, value, field: str, length: int) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != length:
            raise self.fail(f"{field} must be a list of {length} numbers, got {value!r}")
        return tuple(self.number(v, f"{field}[{i}]") for i, v in enumerate(value))

    def place(self, value, field: str, length: int) -> tuple[float, ...]:
        """A vector of coordinates [µm], each within ±`COORDINATE_LIMIT_UM`."""
        lim = COORDINATE_LIMIT_UM
        if not isinstance(value, list) or len(value) != length:
            raise self.fail(f"{field} must be a list of {length} numbers, got {value!r}")
        return tuple(self.number(v, f"{field}[{i}]", lo=-lim, hi=lim) for i, v in enumerate(value))

    def window(self, value, field: str) -> tuple[float, float, float, float]:
        w = self.place(value, field, 4)
        if not (w[0] < w[2] and w[1] < w[3]):
            raise self.fail(
                f"{field} cannot contain a path: it needs xmin < xmax and ymin < ymax "
                f"([xmin, ymin, xmax, ymax] in µm), got {list(w)}"
            )
        return w  # type: ignore[return-value]

    def build(self, cls, kwargs: dict, section: str):
        """cls(**kwargs), with its validation message renamed to the scenario field."""
        try:
            return cls(**kwargs)
        except ValueError as exc:
            msg = re.sub(rf"\b{cls.__name__}\.", f"{section}.", str(exc))
            raise self.fail(msg) from None

    def layout(self, table: dict, where: str, *, optional: bool = False):
        self.keys(table, SCENARIO_FIELDS[where], where)
        given = [k for k in ("positions", "random", "grid", "ring") if k in table]
        if optional and not given:
            return None
        if len(given) != 1:
            raise self.fail(
                f"[{where}] needs exactly one of positions, random, grid or ring, got "
                f"{', '.join(given) or 'none'}"
            )
        kind = given[0]
        value = table[kind]
        field = f"{where}.{kind}"
        if kind == "positions":
            if not isinstance(value, list) or not value:
                raise self.fail(f"{field} must be a non-empty list of [x, y] pairs in µm")
            if len(value) > MAX_PARTICLE_COUNT:
                raise self.fail(f"{field} has {len(value)} points (at most {MAX_PARTICLE_COUNT})")
            pts = np.array([self.place(p, f"{field}[{i}]", 2) for i, p in enumerate(value)])
            return pts
        if not isinstance(value, dict):
            raise self.fail(f"{field} must be an inline table, got {value!r}")
        if kind == "ring":
            return self.validated(ring_layout, value, field)
        self.keys(value, LAYOUT_FIELDS[kind], field)
        if kind == "random":
            for key in ("count", "window"):
                if key not in value:
                    raise self.fail(f"{field}.{key} is required")
            return LayoutRandom(
                count=self.integer(value["count"], f"{field}.count", lo=1, hi=MAX_PARTICLE_COUNT),
                window=self.window(value["window"], f"{field}.window"),
                min_distance=self.number(
                    value.get("min_distance", 0.0), f"{field}.min_distance", lo=0.0
                ),
            )
        for key in ("rows", "cols", "spacing"):
            if key not in value:
                raise self.fail(f"{field}.{key} is required")
        cx, cy = self.place(value.get("centre", [0.0, 0.0]), f"{field}.centre", 2)
        rows = self.integer(value["rows"], f"{field}.rows", lo=1, hi=MAX_PARTICLE_COUNT)
        cols = self.integer(value["cols"], f"{field}.cols", lo=1, hi=MAX_PARTICLE_COUNT)
        if rows * cols > MAX_PARTICLE_COUNT:
            raise self.fail(
                f"{field} has {rows} x {cols} = {rows * cols} points (at most {MAX_PARTICLE_COUNT})"
            )
        return LayoutGrid(
            rows=rows,
            cols=cols,
            spacing=self.number(value["spacing"], f"{field}.spacing", lo=0.0, lo_open=True),
            centre=(cx, cy),
        )
