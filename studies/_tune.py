"""Tuning controller settings: Ray Tune with the Optuna searcher, over declared ranges.

Each trial runs the base scenario with the trial's settings for every seed (one after
another, in the trial's process, Taichi pinned to the trial's threads), aggregates the
summaries as a sweep does, and reports the named metric. Ray and Optuna are imported
inside `run_tune`.

Schema (every key checked, unknown ones refused with a "did you mean")::

    scenario = "grid3x3-approach"   # a built-in name, or a path relative to this file
    seeds = 3                       # a count (seeds 0..2) or a list
    metric = "steps_to_converge_median"  # an aggregate column: <field>_<statistic> or
                                    # converged_fraction (fields as in a sweep's [metrics])
    direction = "min"               # or "max"; default "min"
    trials = 20                     # default; `tvflow tune --trials N` overrides
    search_seed = 0                 # the Optuna sampler's seed
    [search]                        # dotted scenario fields -> ranges
    "controller.required_improvement" = { type = "float", low = 0.01, high = 0.1 }
    "controller.batch" = { type = "int", low = 64, high = 1024, log = true }
    "controller.distance_cap_factor" = { type = "log", low = 0.3, high = 3.0 }
    "controller.method" = { type = "choice", values = ["random-search", "best-of-batch"] }
    [metrics]
    steady_steps = 10               # k of steady_rms_um
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tvflow.core import count, did_you_mean, flag

from ._sweep import (
    BOOL_FIELDS,
    DEFAULT_FIELDS,
    DEFAULT_STEADY_STEPS,
    SCALAR_FIELDS,
    STATISTICS,
    BaseScenario,
    SweepError,
    SweepMetrics,
    aggregate_rows,
    check_dotted_key,
    check_keys,
    read_toml,
    scenario_document,
    seed_list,
)

PARAM_TYPES = ("float", "int", "log", "choice")
"""float: uniform; int: uniform integers; log: log-uniform float; choice: one of values.
float and int also take ``log = true``."""


@dataclass(frozen=True)
class TuneParam:
    """One searched setting: a dotted scenario key and its range."""

    key: str
    type: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    values: tuple = ()


@dataclass(frozen=True)
class TuneSpec:
    """A validated tune file."""

    source: str
    base: BaseScenario
    seeds: tuple[int, ...]
    metric: str
    params: tuple[TuneParam, ...]
    direction: str = "min"
    trials: int = 20
    search_seed: int = 0
    steady_steps: int = DEFAULT_STEADY_STEPS

    def metrics(self) -> SweepMetrics:
        """The aggregate each trial computes: the default columns and the tuned one."""
        name, stat = split_metric(self.metric)
        fields = tuple(dict.fromkeys((*DEFAULT_FIELDS, name)))
        stats = tuple(dict.fromkeys(("median", stat))) if stat != "fraction" else ("median",)
        return SweepMetrics(fields, stats, self.steady_steps)


@dataclass
class TuneResult:
    """The best trial and every trial's settings and score.

    Attributes:
        best: the best trial's settings, dotted key -> value.
        best_aggregate: its aggregate over the seeds (a sweep's aggregate entry).
        trials: one ``{"overrides", "metric", "errors"}`` per finished trial.
    """

    spec: TuneSpec
    best: dict
    best_aggregate: dict
    trials: list[dict] = field(default_factory=list)

    @property
    def best_value(self) -> float | None:
        return self.best_aggregate.get(self.spec.metric)


def split_metric(metric: str) -> tuple[str, str]:
    """("steps", "median") from "steps_median"; ValueError if it names no column."""
    for stat in (*STATISTICS, "fraction"):
        if metric.endswith(f"_{stat}"):
            name = metric[: -len(stat) - 1]
            if (name in BOOL_FIELDS) == (stat == "fraction") and name in SCALAR_FIELDS:
                return name, stat
    raise ValueError(metric)


def _metric_names() -> list[str]:
    names = [f"{f}_fraction" for f in BOOL_FIELDS]
    names += [f"{f}_{s}" for f in SCALAR_FIELDS if f not in BOOL_FIELDS for s in STATISTICS]
    return names


def _param(key: str, value, source: str) -> TuneParam:
    where = f"[search] {key!r}"
    if not isinstance(value, dict):
        raise SweepError(
            f"{source}: {where} must be an inline table such as "
            f'{{ type = "float", low = 0.01, high = 0.1 }}, got {value!r}'
        )
    check_keys(value, {"type", "low", "high", "log", "values"}, f"search.{key}", source)
    kind = value.get("type")
    if kind not in PARAM_TYPES:
        hint = did_you_mean(kind, PARAM_TYPES)
        raise SweepError(
            f"{source}: {where}.type must be one of {', '.join(PARAM_TYPES)}, got {kind!r}{hint}"
        )
    if kind == "choice":
        values = value.get("values")
        if not isinstance(values, list) or not values:
            raise SweepError(f"{source}: {where}.values must be a non-empty list, got {values!r}")
        extra = {"low", "high", "log"} & set(value)
        if extra:
            raise SweepError(f"{source}: {where}: a choice takes values, not {sorted(extra)}")
        return TuneParam(key, kind, values=tuple(values))
    if "values" in value:
        raise SweepError(f"{source}: {where}: a {kind} range takes low and high, not values")
    bounds: list[float] = []
    for b in ("low", "high"):
        v = value.get(b)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if kind == "int":
            ok = ok and isinstance(v, int)
        if not ok:
            what = "an integer" if kind == "int" else "a finite number"
            raise SweepError(f"{source}: {where}.{b} must be {what}, got {v!r}")
        bounds.append(float(v))  # type: ignore[arg-type]
    low, high = bounds
    log = value.get("log", kind == "log")
    log = flag(f"{source}: {where}.log", log, error=SweepError)
    if not low < high:
        raise SweepError(f"{source}: {where} needs low < high, got low = {low}, high = {high}")
    if log and low <= 0:
        raise SweepError(f"{source}: {where}: a log range needs low > 0, got {low}")
    return TuneParam(key, kind, low, high, log)


def tune_from_dict(data: dict, *, source: str = "<tune>", relative_to: Path | None = None):
    """Validate a parsed tune document."""
    allowed = {"scenario", "seeds", "metric", "direction", "trials", "search_seed", "search"}
    check_keys(data, allowed | {"metrics"}, "", source)
    for key in ("scenario", "seeds", "metric", "search"):
        if key not in data:
            raise SweepError(f"{source}: {key!r} is required")
    base = scenario_document(
        data["scenario"], relative_to=relative_to or Path.cwd(), source=source, field="scenario"
    )
    seeds = seed_list(data["seeds"], source)
    metric = data["metric"]
    try:
        split_metric(str(metric))
    except ValueError:
        names = _metric_names()
        hint = did_you_mean(metric, names)
        raise SweepError(
            f"{source}: metric = {metric!r} is not an aggregate column{hint}; "
            f"use <field>_<statistic> with a field of {', '.join(SCALAR_FIELDS)} and a "
            f"statistic of {', '.join(STATISTICS)}, or converged_fraction"
        ) from None
    direction = data.get("direction", "min")
    if direction not in ("min", "max"):
        raise SweepError(f"{source}: direction must be 'min' or 'max', got {direction!r}")
    ints = {}
    for key, default, lo in (("trials", 20, 1), ("search_seed", 0, 0)):
        ints[key] = count(f"{source}: {key}", data.get(key, default), lo=lo, error=SweepError)
    search = data["search"]
    if not isinstance(search, dict) or not search:
        raise SweepError(f"{source}: [search] must be a table of at least one range")
    params = []
    for key, value in search.items():
        check_dotted_key(key, source=source, where="search")
        params.append(_param(key, value, source))
    metrics_t = data.get("metrics", {})
    if not isinstance(metrics_t, dict):
        raise SweepError(f"{source}: metrics must be a table ([metrics]), got {metrics_t!r}")
    check_keys(metrics_t, {"steady_steps"}, "metrics", source)
    k = metrics_t.get("steady_steps", DEFAULT_STEADY_STEPS)
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise SweepError(f"{source}: metrics.steady_steps must be an integer >= 1, got {k!r}")
    return TuneSpec(
        source=source,
        base=base,
        seeds=seeds,
        metric=str(metric),
        params=tuple(params),
        direction=direction,
        trials=ints["trials"],
        search_seed=ints["search_seed"],
        steady_steps=k,
    )


def load_tune(path: str | Path) -> TuneSpec:
    """A validated tune spec from a TOML file (the base scenario resolves beside it)."""
    data, source = read_toml(path)
    return tune_from_dict(data, source=source, relative_to=Path(path).resolve().parent)


# ------------------------------------------------------------------ running
def _space(params: tuple[TuneParam, ...]) -> dict:
    from ray import tune

    space = {}
    for i, p in enumerate(params):
        name = f"p{i}"
        if p.type == "choice":
            space[name] = tune.choice(list(p.values))
        elif p.type == "int":
            # Tune's integer ranges exclude the upper bound.
            space[name] = (tune.lograndint if p.log else tune.randint)(int(p.low), int(p.high) + 1)
        else:
            space[name] = (tune.loguniform if p.log else tune.uniform)(p.low, p.high)
    return space


def _overrides(config: dict, params: tuple[TuneParam, ...]) -> dict:
    out = {}
    for i, p in enumerate(params):
        v = config[f"p{i}"]
        out[p.key] = int(v) if p.type == "int" else (float(v) if p.type != "choice" else v)
    return out


def _penalty(direction: str) -> float:
    return math.inf if direction == "min" else -math.inf


def _trial(config, *, spec, cpu_threads, arch, mode, cache_dir):
    """One trial: every seed with the trial's settings, then report the aggregate."""
    from ray import tune
    from tvflow.kernels import init

    from ._sweep_run import close_worker_runtime, run_one

    if cache_dir is not None:
        os.environ["TVFLOW_CACHE_DIR"] = cache_dir
    overrides = _overrides(config, spec.params)
    init(arch, cpu_threads=cpu_threads)
    try:
        rows = [run_one(spec.base, overrides, s, arch=arch, mode=mode) for s in spec.seeds]
    finally:
        close_worker_runtime()  # writes the compiled kernels to Taichi's offline cache
    agg = aggregate_rows(rows, spec.metrics())[0]
    value = agg.get(spec.metric)
    report = {k: v for k, v in agg.items() if k != "overrides" and v is not None}
    report[spec.metric] = _penalty(spec.direction) if value is None else float(value)
    report["first_error"] = next((r["error"] for r in rows if "error" in r), "")
    tune.report(report)


def run_tune(
    spec: TuneSpec,
    *,
    address: str | None = None,
    workers: int | None = None,
    trials: int | None = None,
    cpu_threads: int | None = None,
    arch: str = "cpu",
    mode: str | None = None,
    on_trial: Callable[[dict], None] | None = None,
) -> TuneResult:
    """Search `spec.params` with Optuna (TPE) under Ray Tune; return the best trial.

    Args:
        spec: the validated tune spec.
        address: a Ray cluster; None = a local Ray with `workers` CPUs (or the Ray already
            running in this process).
        workers: trials in parallel; None = one per Ray CPU.
        trials: how many trials; None = `spec.trials`.
        cpu_threads: Taichi threads per trial; None = cores / workers locally, else 1.
        on_trial: called with each finished trial's ``{"overrides", "metric", "errors"}``.
    """
    # The classic console output, which verbose=0 silences (the new one prints a banner).
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    # JSON and CSV results only: the TensorBoard logger complains about an infinite score.
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    import optuna
    from ray import tune

    from ._sweep_run import ray_session, task_threads

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    trials = count("trials", spec.trials if trials is None else trials, lo=1)
    with ray_session(address=address, workers=workers) as session:
        concurrent = min(trials, workers or session.cpus)
        cpu_threads, task_cpus = task_threads(session, address, cpu_threads, concurrent=concurrent)
        trainable = tune.with_resources(
            tune.with_parameters(
                _trial,
                spec=spec,
                cpu_threads=cpu_threads,
                arch=arch,
                mode=mode,
                cache_dir=os.environ.get("TVFLOW_CACHE_DIR"),
            ),
            {"cpu": task_cpus},
        )
        storage = tempfile.mkdtemp(prefix="tvflow-tune-")
        try:
            results = _tuner(spec, trainable, trials, concurrent, storage, on_trial).fit()
        finally:
            shutil.rmtree(storage, ignore_errors=True)
    done = _finished(spec, results)
    sign = 1.0 if spec.direction == "min" else -1.0
    best = min(done, key=lambda t: sign * t["metric"])
    agg = {k: v for k, v in best["aggregate"].items() if not _is_tune_key(k)}
    trials_out = [{k: t[k] for k in ("overrides", "metric", "errors")} for t in done]
    return TuneResult(spec=spec, best=best["overrides"], best_aggregate=agg, trials=trials_out)


def _tuner(spec: TuneSpec, trainable, trials: int, concurrent: int, storage: str, on_trial):
    """The Ray Tune `Tuner`: Optuna's TPE (seeded) over `spec.params`, `trials` samples,
    `concurrent` at once, JSON and CSV results under `storage`."""
    from ray import tune
    from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback
    from ray.tune.search.optuna import OptunaSearch

    callbacks: list[Any] = [JsonLoggerCallback(), CSVLoggerCallback()]
    if on_trial:
        callbacks.append(_TrialCallback(spec, on_trial))
    return tune.Tuner(
        trainable,
        param_space=_space(spec.params),
        tune_config=tune.TuneConfig(
            metric=spec.metric,
            mode=spec.direction,
            search_alg=OptunaSearch(seed=spec.search_seed),
            num_samples=trials,
            max_concurrent_trials=concurrent,
        ),
        run_config=tune.RunConfig(
            name="tvflow-tune", storage_path=storage, verbose=0, callbacks=callbacks
        ),
    )


def _finished(spec: TuneSpec, results) -> list[dict]:
    """The trials that reported the metric: overrides, metric, errors and aggregate."""
    done = []
    for r in (results[i] for i in range(len(results))):
        if r.metrics and spec.metric in r.metrics:
            done.append(
                {
                    "overrides": _overrides(r.config or {}, spec.params),
                    "metric": r.metrics[spec.metric],
                    "errors": int(r.metrics.get("errors", 0)),
                    "aggregate": r.metrics,
                }
            )
    if not done:
        raise RuntimeError("no trial finished")
    return done


_TUNE_KEYS = {
    "timestamp",
    "done",
    "training_iteration",
    "trial_id",
    "date",
    "time_this_iter_s",
    "time_total_s",
    "pid",
    "hostname",
    "node_ip",
    "config",
    "time_since_restore",
    "iterations_since_restore",
    "checkpoint_dir_name",
}


def _is_tune_key(key: str) -> bool:
    return key in _TUNE_KEYS or key.startswith("config/")


class _TrialCallback:
    """Tells the caller about each finished trial (a `ray.tune.Callback`, built lazily)."""

    def __new__(cls, spec: TuneSpec, on_trial: Callable[[dict], None]):
        from ray.tune import Callback

        class TrialDone(Callback):
            def on_trial_result(self, iteration, trials, trial, result, **info):
                with contextlib.suppress(Exception):
                    on_trial(
                        {
                            "overrides": _overrides(trial.config, spec.params),
                            "metric": result.get(spec.metric),
                            "errors": int(result.get("errors", 0)),
                        }
                    )

        return TrialDone()


# ------------------------------------------------------------------ output
def toml_value(value) -> str:
    """A TOML literal for a JSON-like value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(float(f"{value:.6g}"))
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"no TOML literal for {value!r}")


def scenario_snippet(settings: dict) -> str:
    """Dotted settings as scenario TOML, one table per section, ready to paste."""
    tables: dict[str, list[str]] = {}
    for key, value in settings.items():
        *table, name = key.split(".")
        tables.setdefault(".".join(table), []).append(f"{name} = {toml_value(value)}")
    return "\n\n".join(f"[{t}]\n" + "\n".join(lines) for t, lines in tables.items())
