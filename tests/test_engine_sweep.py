"""Sweep and tune files: schema, expansion, overrides, aggregation (no Ray needed)."""

from __future__ import annotations

import math
import statistics
import sys
from pathlib import Path

import pytest
from tvflow.engine import load_scenario, scenario_from_dict
from tvflow.studies import (
    SweepError,
    SweepMetrics,
    aggregate_rows,
    apply_overrides,
    load_sweep,
    load_tune,
    parse_sweep,
    scenario_snippet,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def sweep_file(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_grid_expands_every_combination_for_every_seed(tmp_path):
    spec = parse_sweep(
        """
        scenario = "grid3x3-approach"
        seeds = 3
        [grid]
        "controller.required_improvement" = [0.02, 0.05]
        "step.duration" = [0.2, 1.67, 3.35]
        """
    )
    runs = spec.runs()
    assert len(runs) == 2 * 3 * 3
    assert {r.seed for r in runs} == {0, 1, 2}
    combos = {tuple(sorted(r.overrides.items())) for r in runs}
    assert len(combos) == 6
    # combination-major, seed-minor, first key slowest: a fixed order
    assert [r.seed for r in runs[:3]] == [0, 1, 2]
    assert runs[0].overrides == {"controller.required_improvement": 0.02, "step.duration": 0.2}
    assert runs[3].overrides == {"controller.required_improvement": 0.02, "step.duration": 1.67}
    assert runs[-1].overrides == {"controller.required_improvement": 0.05, "step.duration": 3.35}


def test_seeds_as_a_list_and_no_grid(tmp_path):
    spec = parse_sweep('scenario = "grid3x3-approach"\nseeds = [4, 9]')
    assert [(r.seed, r.overrides) for r in spec.runs()] == [(4, {}), (9, {})]


def test_overrides_equal_the_hand_edited_scenario(tmp_path):
    """scenario + overrides = the file a user would have written by hand."""
    spec = parse_sweep('scenario = "grid3x3-repulsion"\nseeds = 1')
    doc = apply_overrides(
        spec.base.document,
        {
            "controller.required_improvement": 0.07,
            "targets.grid.spacing": 12.5,
            "run.diffusion": 0.01,  # a key the built-in does not set
        },
    )
    got = scenario_from_dict(doc, source="x", name=spec.base.name)
    base = load_scenario("grid3x3-repulsion")
    assert got.controller.required_improvement == 0.07
    assert got.targets.spacing == 12.5
    assert got.plant.diffusion == 0.01
    assert got.controller.durations == base.controller.durations
    assert got.name == "grid3x3-repulsion"
    # the base document is untouched
    assert "diffusion" not in spec.base.document.get("run", {})


def test_base_scenario_path_is_relative_to_the_sweep_file(tmp_path):
    sub = tmp_path / "cfg"
    sub.mkdir()
    text = (
        Path(__file__).parents[1] / "engine" / "scenarios" / "grid3x3-approach.toml"
    ).read_text()
    (sub / "mine.toml").write_text(text.replace('name = "grid3x3-approach"\n', ""))
    spec = load_sweep(sweep_file(sub, 'scenario = "mine.toml"\nseeds = 2'))
    assert spec.base.name == "mine"
    assert spec.base.source == str(sub / "mine.toml")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('scenario = "grid3x3-aproach"\nseeds = 2', "did you mean 'grid3x3-approach'"),
        ('scenario = "missing.toml"\nseeds = 2', "no scenario file"),
        ('senario = "grid3x3-approach"\nseeds = 2', "did you mean 'scenario'"),
        ('scenario = "grid3x3-approach"', "'seeds' is required"),
        ('scenario = "grid3x3-approach"\nseeds = 0', "seeds must be a count >= 1"),
        ('scenario = "grid3x3-approach"\nseeds = [1, -2]', r"seeds\[1\] must be an integer >= 0"),
        (
            'scenario = "grid3x3-approach"\nseeds = [1, 2.5]',
            r"seeds\[1\] must be an integer, got 2\.5$",
        ),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n[metrics]\nsteady_steps = 0',
            r"metrics\.steady_steps must be an integer >= 1, got 0$",
        ),
        ('scenario = "grid3x3-approach"\nseeds = [1, 1]', "repeated"),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n'
            '[grid]\n"controller.required_improvment" = [0.1]',
            "did you mean 'required_improvement'",
        ),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n[grid]\n"controler.batch" = [8]',
            r"section 'controler' is not a scenario field \(did you mean 'controller'\?\)",
        ),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n[grid]\n"targets.grid.spacng" = [8.0]',
            "did you mean 'spacing'",
        ),
        ('scenario = "grid3x3-approach"\nseeds = 1\n[grid]\nseed = [1, 2]', "give the seeds"),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n[grid]\n"controller.batch" = []',
            "non-empty list",
        ),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n[grid]\ncontroller.batch = [8]',
            "quote dotted keys",
        ),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n[metrics]\nfields = ["step"]',
            "did you mean 'steps'",
        ),
        (
            'scenario = "grid3x3-approach"\nseeds = 1\n[metrics]\nstatistics = ["mode"]',
            r"metrics.statistics\[0\] = 'mode' is unknown",
        ),
        ('scenario = "grid3x3-approach"\nseeds = 1\n[grid', "TOML syntax error"),
    ],
)
def test_sweep_file_errors_name_the_file_and_the_field(tmp_path, text, message):
    path = sweep_file(tmp_path, text)
    with pytest.raises(SweepError, match=message) as err:
        load_sweep(path)
    assert str(err.value).startswith(f"{path}: ")


def test_bad_values_are_not_rejected_at_expansion():
    spec = parse_sweep(
        'scenario = "grid3x3-approach"\nseeds = 1\n[grid]\n'
        '"controller.required_improvement" = [0.05, -1.0]'
    )
    assert len(spec.runs()) == 2  # the bad value fails its own run (an error row)


def _row(seed, p, **summary):
    return {"seed": seed, "overrides": {"p": p}, "summary": summary}


def test_aggregate_against_hand_computed_values():
    rows = [
        _row(0, 1, converged=True, steps=10, wall_time_s=1.0, rms_history_um=[9.0, 3.0, 4.0]),
        _row(1, 1, converged=False, steps=30, wall_time_s=2.0, rms_history_um=[9.0, 6.0, 8.0]),
        _row(2, 1, converged=True, steps=12, wall_time_s=4.0, rms_history_um=[9.0, 1.0, 1.0]),
        {"seed": 3, "overrides": {"p": 1}, "error": "ScenarioError: bad"},
        {"seed": 0, "overrides": {"p": 2}, "error": "ScenarioError: bad"},
    ]
    agg = aggregate_rows(rows, SweepMetrics(steady_steps=2))
    assert [a["overrides"] for a in agg] == [{"p": 1}, {"p": 2}]
    a, b = agg
    assert (a["runs"], a["errors"]) == (4, 1)
    assert a["converged_fraction"] == pytest.approx(2 / 3)
    assert a["steps_median"] == 12
    assert a["wall_time_s_median"] == 2.0
    steady = [math.sqrt((3**2 + 4**2) / 2), math.sqrt((6**2 + 8**2) / 2), 1.0]
    assert a["steady_rms_um_median"] == pytest.approx(statistics.median(steady))
    assert (b["runs"], b["errors"]) == (1, 1)
    assert b["converged_fraction"] is None and b["steps_median"] is None


def test_aggregate_other_statistics():
    rows = [_row(s, 0, final_rms_um=v) for s, v in enumerate([1.0, 2.0, 6.0])]
    [a] = aggregate_rows(rows, SweepMetrics(("final_rms_um",), ("mean", "min", "max")))
    assert (a["final_rms_um_mean"], a["final_rms_um_min"], a["final_rms_um_max"]) == (3, 1, 6)


TUNE = """
scenario = "grid3x3-approach"
seeds = 2
metric = "steps_median"
trials = 4
[search]
"controller.required_improvement" = { type = "float", low = 0.01, high = 0.1 }
"controller.batch" = { type = "int", low = 64, high = 1024, log = true }
"controller.distance_cap_factor" = { type = "log", low = 0.3, high = 3.0 }
"controller.method" = { type = "choice", values = ["random-search", "best-of-batch"] }
"""


def test_tune_file(tmp_path):
    spec = load_tune(sweep_file(tmp_path, TUNE))
    assert spec.metric == "steps_median" and spec.direction == "min" and spec.trials == 4
    kinds = {p.key: (p.type, p.log) for p in spec.params}
    assert kinds == {
        "controller.required_improvement": ("float", False),
        "controller.batch": ("int", True),
        "controller.distance_cap_factor": ("log", True),
        "controller.method": ("choice", False),
    }


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('metric = "steps_median"', 'metric = "step_median"', "did you mean 'steps_median'"),
        ('metric = "steps_median"', 'metric = "converged_median"', "not an aggregate column"),
        ('type = "float"', 'type = "flaot"', "did you mean 'float'"),
        ("low = 0.01, high = 0.1", "low = 0.1, high = 0.01", "needs low < high"),
        ("low = 0.3, high = 3.0", "low = 0.0, high = 3.0", "log range needs low > 0"),
        ("low = 64, high = 1024", "low = 64.5, high = 1024", "low must be an integer"),
        ('"controller.method"', '"controller.metod"', "did you mean 'method'"),
        ("trials = 4", "trials = 0", "trials must be an integer >= 1"),
    ],
)
def test_tune_file_errors(tmp_path, old, new, message):
    assert old in TUNE
    path = sweep_file(tmp_path, TUNE.replace(old, new, 1))
    with pytest.raises(SweepError, match=message) as err:
        load_tune(path)
    assert str(err.value).startswith(f"{path}: ")


def test_snippet_is_toml_that_sets_the_settings():
    best = {
        "controller.required_improvement": 0.0345678912,
        "controller.batch": 256,
        "controller.method": "best-of-batch",
        "controller.distance_cap": True,
        "step.duration": 1.67,
    }
    doc = tomllib.loads(scenario_snippet(best))
    assert doc == {
        "controller": {
            "required_improvement": pytest.approx(0.0345679, rel=1e-6),
            "batch": 256,
            "method": "best-of-batch",
            "distance_cap": True,
        },
        "step": {"duration": 1.67},
    }


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.toml"], "no such file"),
        (["BAD", "--workers", "0"], "--workers must be an integer >= 1, got 0"),
        (["BAD"], "did you mean 'scenario'"),
        (["GOOD", "--json", "no/such/folder/out.json"], "--json no/such/folder/out.json"),
    ],
)
def test_sweep_command_usage_errors_exit_2_before_any_run(tmp_path, capsys, args, message):
    from tvflow._cli import main

    bad = sweep_file(tmp_path, 'senario = "grid3x3-approach"\nseeds = 2', "bad.toml")
    good = sweep_file(tmp_path, 'scenario = "grid3x3-approach"\nseeds = 2', "good.toml")
    args = [{"BAD": str(bad), "GOOD": str(good)}.get(a, a) for a in args]
    assert main(["sweep", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tvflow sweep: error: ") and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_tune_command_usage_error_exits_2(tmp_path, capsys):
    from tvflow._cli import main

    path = sweep_file(tmp_path, TUNE.replace("steps_median", "step_median"))
    assert main(["tune", str(path)]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'steps_median'" in err and "Traceback" not in err
    good = sweep_file(tmp_path, TUNE, "good.toml")
    assert main(["tune", str(good), "--trials", "0"]) == 2
    err = capsys.readouterr().err
    assert "--trials must be an integer >= 1, got 0" in err and "Traceback" not in err


def test_an_unreachable_cluster_fails_fast_with_one_line(tmp_path, capsys):
    from tvflow._cli import main

    good = sweep_file(tmp_path, 'scenario = "grid3x3-approach"\nseeds = 2')
    code = main(["sweep", str(good), "--address", "127.0.0.1:1"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "tvflow sweep: error: cannot connect to Ray at '127.0.0.1:1'" in err
    assert "Traceback" not in err
