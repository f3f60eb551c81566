"""Sweep files: a base scenario, seeds and a grid of overrides, expanded into runs.

A run is exactly "scenario + overrides + seed": the overrides are applied to the base
scenario's TOML document (a dict) before `scenario_from_dict` validates it, so a run in a
sweep is the run `tvflow simulate FILE --seed S` makes of the same document. Values are
not checked here: a bad one fails its own run, which becomes an error row.

Schema (every key checked, unknown ones refused with a "did you mean")::

    scenario = "grid3x3-approach"   # a built-in name, or a path relative to this file
    seeds = 4                       # a count (seeds 0..3) or a list, e.g. [1, 2, 7]
    [grid]                          # dotted scenario fields -> lists of values
    "controller.required_improvement" = [0.02, 0.05]
    "step.duration" = [0.2, 1.67]
    [metrics]                       # optional
    fields = ["converged", "steps", "wall_time_s", "steady_rms_um"]
    statistics = ["median"]         # for numeric fields; true/false fields give a fraction
    steady_steps = 10               # k of steady_rms_um
"""

from __future__ import annotations

import copy
import itertools
import math
import statistics
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from tvflow.core import count, did_you_mean
from tvflow.engine import LAYOUT_FIELDS, SCENARIO_FIELDS, builtin_scenarios

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


class SweepError(ValueError):
    """A sweep or tune file is invalid; the message names the file and the field."""


WALL_CLOCK_FIELDS: tuple[str, ...] = (
    "decision_ms_history",
    "decision_ms_median",
    "decision_ms_max",
    "detection_ms_median",
    "wall_time_s",
)
"""Summary keys that measure this machine's wall clock, not the run.

They differ between two runs of the same scenario and seed; every other key of the
`tvflow simulate --json` summary is identical, whichever process, worker count or node
made the run (unless the scenario sets ``run.decision_time = "measured"``, which feeds the
wall clock back into the simulation).
"""

SCALAR_FIELDS: tuple[str, ...] = (
    "converged",
    "steps",
    "stalled_steps",
    "final_rms_um",
    "min_pair_distance_um",
    "min_pair_distance_observed_um",
    "decision_ms_median",
    "decision_ms_max",
    "candidates_median",
    "detection_ms_median",
    "overruns",
    "glitches",
    "warning_count",
    "sim_time_s",
    "wall_time_s",
    "steady_rms_um",
    "steps_to_converge",
)
"""Fields a sweep can aggregate: scalar summary keys, plus two derived ones:
`steady_rms_um`, the root mean square of the last `steady_steps` entries of
`rms_history_um` [µm], and `steps_to_converge`, `steps` for a run that converged and +∞ for
one that did not (so that a median or max over it is +∞, shown as null, where too many
runs failed to converge, and a tuner cannot win by stalling early)."""

BOOL_FIELDS: tuple[str, ...] = ("converged",)
STATISTICS: tuple[str, ...] = ("median", "mean", "min", "max")
DEFAULT_FIELDS: tuple[str, ...] = ("converged", "steps", "wall_time_s", "steady_rms_um")
DEFAULT_STEADY_STEPS = 10


@dataclass(frozen=True)
class SweepMetrics:
    """What the aggregate table shows: one column per field and statistic.

    A true/false field gives ``<field>_fraction`` (the fraction of runs where it is true);
    a numeric one gives ``<field>_<statistic>`` for each statistic, over the runs that
    finished (error rows excluded; null values skipped).
    """

    fields: tuple[str, ...] = DEFAULT_FIELDS
    statistics: tuple[str, ...] = ("median",)
    steady_steps: int = DEFAULT_STEADY_STEPS


@dataclass(frozen=True)
class BaseScenario:
    """The base scenario's TOML document, and how `tvflow simulate` would name it."""

    document: dict
    source: str
    name: str


@dataclass(frozen=True)
class SweepRun:
    """One run: the grid combination (dotted key -> value) and the seed."""

    overrides: dict
    seed: int


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file."""

    source: str
    base: BaseScenario
    seeds: tuple[int, ...]
    grid: dict = field(default_factory=dict)
    metrics: SweepMetrics = SweepMetrics()

    def combinations(self) -> list[dict]:
        """Every combination of the grid's values, first key slowest (one {} if no grid)."""
        keys = list(self.grid)
        return [
            dict(zip(keys, values, strict=True))
            for values in itertools.product(*self.grid.values())
        ]

    def runs(self) -> list[SweepRun]:
        """Every combination for every seed, combination-major, in a fixed order."""
        return [SweepRun(dict(c), s) for c in self.combinations() for s in self.seeds]


# ------------------------------------------------------------------ reading helpers
def _fail(source: str, message: str) -> SweepError:
    return SweepError(f"{source}: {message}")


def check_keys(table: dict, allowed, where: str, source: str) -> None:
    """Refuse unknown keys of `table`, with a "did you mean"."""
    for key in table:
        if key not in allowed:
            hint = did_you_mean(key, allowed)
            place = f"[{where}]" if where else "the top level"
            raise _fail(
                source,
                f"unknown key {key!r} in {place}{hint}; allowed: {', '.join(sorted(allowed))}",
            )


def read_toml(path: str | Path) -> tuple[dict, str]:
    """(document, source label) of a TOML file; syntax errors name the line."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such file {str(p)!r}")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8")), str(p)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{p}: TOML syntax error: {exc}") from None


def scenario_document(value, *, relative_to: Path, source: str, field: str) -> BaseScenario:
    """The base scenario's document: a built-in name, or a path relative to `relative_to`."""
    if not isinstance(value, str) or not value:
        raise _fail(source, f"{field} must be a built-in scenario name or a path, got {value!r}")
    path = Path(value)
    if not path.is_absolute():
        path = relative_to / path
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise _fail(source, f"{field}: no scenario file {str(path)!r}")
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise _fail(source, f"{field}: {path}: TOML syntax error: {exc}") from None
        return BaseScenario(doc, str(path), path.stem)
    names = builtin_scenarios()
    if value not in names:
        hint = did_you_mean(value, names)
        raise _fail(
            source,
            f"{field} = {value!r} is neither a .toml file nor a built-in scenario{hint} "
            f"(built-ins: {', '.join(names)})",
        )
    res = resources.files("tvflow.engine") / "scenarios" / f"{value}.toml"
    return BaseScenario(tomllib.loads(res.read_text(encoding="utf-8")), f"{value}.toml", value)


def check_dotted_key(key: str, *, source: str, where: str) -> None:
    """A dotted key must name a scenario field: "section.key" or "section.layout.key"."""
    parts = key.split(".")

    def refuse(bad: str, allowed, what: str) -> SweepError:
        hint = did_you_mean(bad, allowed)
        return _fail(
            source,
            f"[{where}] {key!r}: {what} {bad!r} is not a scenario field{hint}; "
            f"allowed: {', '.join(sorted(allowed))}",
        )

    if key in ("seed", "name", "description"):
        hint = " (give the seeds with `seeds`)" if key == "seed" else ""
        raise _fail(source, f"[{where}] {key!r} cannot be swept{hint}")
    if len(parts) < 2 or not all(parts):
        raise _fail(
            source,
            f"[{where}] {key!r} must be a dotted scenario field such as "
            f"'controller.required_improvement' (sections: {', '.join(sorted(SCENARIO_FIELDS))})",
        )
    section, name, rest = parts[0], parts[1], parts[2:]
    if section not in SCENARIO_FIELDS:
        raise refuse(section, SCENARIO_FIELDS, "section")
    if name not in SCENARIO_FIELDS[section]:
        raise refuse(name, SCENARIO_FIELDS[section], f"key of [{section}]")
    layout = LAYOUT_FIELDS.get(name) if section in ("particles", "targets") else None
    if rest:
        if layout is None or len(rest) != 1:
            raise _fail(source, f"[{where}] {key!r}: {section}.{name} has no sub-fields")
        if rest[0] not in layout:
            raise refuse(rest[0], layout, f"key of {section}.{name}")


def apply_overrides(document: dict, overrides: dict) -> dict:
    """A deep copy of the scenario `document` with each dotted key set to its value."""
    out = copy.deepcopy(document)
    for key, value in overrides.items():
        node = out
        *parents, last = key.split(".")
        for part in parents:
            child = node.get(part)
            if not isinstance(child, dict):
                child = {}
                node[part] = child
            node = child
        node[last] = copy.deepcopy(value)
    return out


def seed_list(value, source: str) -> tuple[int, ...]:
    def is_int(v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    if is_int(value):
        if value < 1:
            raise _fail(source, f"seeds must be a count >= 1 or a list of seeds, got {value!r}")
        return tuple(range(value))
    if isinstance(value, list) and value:
        for i, s in enumerate(value):
            count(f"{source}: seeds[{i}]", s, lo=0, error=SweepError)
        if len(set(value)) != len(value):
            raise _fail(source, f"seeds has repeated values: {value!r}")
        return tuple(value)
    raise _fail(source, f"seeds must be a count >= 1 or a non-empty list of seeds, got {value!r}")


def read_metrics(table, source: str) -> SweepMetrics:
    """The [metrics] table."""
    if not isinstance(table, dict):
        raise _fail(source, f"metrics must be a table ([metrics]), got {table!r}")
    check_keys(table, {"fields", "statistics", "steady_steps"}, "metrics", source)
    names = {"fields": SCALAR_FIELDS, "statistics": STATISTICS}
    chosen: dict[str, tuple[str, ...]] = {}
    for key, allowed in names.items():
        value = table.get(key, list(getattr(SweepMetrics(), key)))
        if not isinstance(value, list) or not value:
            raise _fail(source, f"metrics.{key} must be a non-empty list of names, got {value!r}")
        for i, v in enumerate(value):
            if v not in allowed:
                hint = did_you_mean(v, allowed)
                raise _fail(
                    source,
                    f"metrics.{key}[{i}] = {v!r} is unknown{hint}; allowed: {', '.join(allowed)}",
                )
        chosen[key] = tuple(value)
    k = table.get("steady_steps", DEFAULT_STEADY_STEPS)
    k = count(f"{source}: metrics.steady_steps", k, lo=1, error=SweepError)
    return SweepMetrics(chosen["fields"], chosen["statistics"], k)


def sweep_from_dict(data: dict, *, source: str = "<sweep>", relative_to: Path | None = None):
    """Validate a parsed sweep document; `relative_to` anchors a relative scenario path."""
    if not isinstance(data, dict):
        raise _fail(source, "a sweep must be a table")
    check_keys(data, {"scenario", "seeds", "grid", "metrics"}, "", source)
    for key in ("scenario", "seeds"):
        if key not in data:
            raise _fail(source, f"{key!r} is required")
    base = scenario_document(
        data["scenario"], relative_to=relative_to or Path.cwd(), source=source, field="scenario"
    )
    seeds = seed_list(data["seeds"], source)
    grid_t = data.get("grid", {})
    if not isinstance(grid_t, dict):
        raise _fail(source, f"grid must be a table ([grid]), got {grid_t!r}")
    grid: dict[str, list] = {}
    for key, values in grid_t.items():
        if isinstance(values, dict):
            raise _fail(
                source,
                f"[grid] {key!r} is a table; quote dotted keys, e.g. "
                f'"controller.required_improvement" = [0.02, 0.05]',
            )
        check_dotted_key(key, source=source, where="grid")
        if not isinstance(values, list) or not values:
            raise _fail(
                source, f"[grid] {key!r} must be a non-empty list of values, got {values!r}"
            )
        grid[key] = list(values)
    metrics = read_metrics(data.get("metrics", {}), source)
    return SweepSpec(source=source, base=base, seeds=seeds, grid=grid, metrics=metrics)


def load_sweep(path: str | Path) -> SweepSpec:
    """A validated sweep from a TOML file (the base scenario resolves beside it)."""
    data, source = read_toml(path)
    return sweep_from_dict(data, source=source, relative_to=Path(path).resolve().parent)


def parse_sweep(text: str, *, source: str = "<string>", relative_to: Path | None = None):
    """A validated sweep from TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{source}: TOML syntax error: {exc}") from None
    return sweep_from_dict(data, source=source, relative_to=relative_to)


# ------------------------------------------------------------------ aggregation
def run_value(summary: dict, name: str, *, steady_steps: int = DEFAULT_STEADY_STEPS):
    """One field of a run's summary; `steady_rms_um` is derived from `rms_history_um`."""
    if name == "steps_to_converge":
        return summary.get("steps") if summary.get("converged") else math.inf
    if name == "steady_rms_um":
        tail = [x for x in summary.get("rms_history_um", [])[-steady_steps:] if x is not None]
        return math.sqrt(sum(x * x for x in tail) / len(tail)) if tail else None
    return summary.get(name)


def _stat(values: list[float], name: str) -> float | None:
    if not values:
        return None
    if name == "median":
        return float(statistics.median(values))
    if name == "mean":
        return float(statistics.fmean(values))
    return float(min(values) if name == "min" else max(values))


def aggregate_rows(rows: list[dict], metrics: SweepMetrics = SweepMetrics()) -> list[dict]:
    """One entry per override combination, in order of first appearance.

    Each is ``{"overrides", "runs", "errors", <field>_fraction | <field>_<statistic>...}``;
    the statistics are over the runs that finished (error rows only count in "errors").
    """
    groups: dict[str, list[dict]] = {}
    for row in rows:
        groups.setdefault(repr(sorted(row["overrides"].items())), []).append(row)
    out = []
    for members in groups.values():
        ok = [r["summary"] for r in members if "summary" in r]
        entry: dict = {
            "overrides": dict(members[0]["overrides"]),
            "runs": len(members),
            "errors": len(members) - len(ok),
        }
        for name in metrics.fields:
            vals = [run_value(s, name, steady_steps=metrics.steady_steps) for s in ok]
            vals = [v for v in vals if v is not None]
            if name in BOOL_FIELDS:
                entry[f"{name}_fraction"] = sum(map(bool, vals)) / len(vals) if vals else None
                continue
            for stat in metrics.statistics:
                value = _stat([float(v) for v in vals], stat)
                finite = value is not None and math.isfinite(value)
                entry[f"{name}_{stat}"] = value if finite else None
        out.append(entry)
    return out
