"""Sweeps and tuning on a local Ray with 2 workers (one Ray for the whole module).

The reference for every row is the same run made directly: the hand-edited scenario file
run with `simulate_scenario` as `tvflow simulate` runs it, and once through the
`tvflow simulate --json` command itself.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the sweep extra (ray[tune]) is not installed")

from sweep_scenarios import TINY  # noqa: E402
from tvflow._cli import main  # noqa: E402
from tvflow.engine import load_scenario, simulate_scenario  # noqa: E402
from tvflow.studies import WALL_CLOCK_FIELDS, load_sweep, load_tune, run_sweep, run_tune  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray, 2 CPUs, quiet, shared by the tests of this module."""
    ray.init(
        num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING
    )
    yield
    ray.shutdown()


def direct_summary(tmp_path: Path, p: float, seed: int) -> dict:
    """The run `tvflow simulate` makes of the hand-edited scenario file."""
    path = tmp_path / f"tiny-{p}.toml"
    path.write_text(TINY.replace("required_improvement = 0.02", f"required_improvement = {p}"))
    scenario = load_scenario(path)
    result = simulate_scenario(scenario, seed=seed)
    return result.to_dict()


def without_wall_clock(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in WALL_CLOCK_FIELDS}


def test_sweep_rows_equal_direct_runs_and_a_bad_value_is_an_error_row(
    local_ray, tmp_path, monkeypatch, capsys
):
    cache = tmp_path / "cache"  # fresh: both workers build the same step map at once
    monkeypatch.setenv("TVFLOW_CACHE_DIR", str(cache))
    (tmp_path / "tiny.toml").write_text(TINY)
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'scenario = "tiny.toml"\nseeds = [0, 3]\n[grid]\n'
        '"controller.required_improvement" = [0.02, -1.0, 0.05]\n'
    )
    out, csv_out = tmp_path / "out.json", tmp_path / "out.csv"
    code = main(["sweep", str(sweep), "--json", str(out), "--csv", str(csv_out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "Traceback" not in captured.err
    assert "6/6 finished, 2 failed" in captured.err  # progress: finished, running, left, ETA
    assert "left" in captured.err and "ETA" in captured.err

    doc = json.loads(out.read_text())
    assert set(doc) == {"rows", "aggregate"}
    rows = doc["rows"]
    assert [(r["seed"], r["overrides"]["controller.required_improvement"]) for r in rows] == [
        (0, 0.02),
        (3, 0.02),
        (0, -1.0),
        (3, -1.0),
        (0, 0.05),
        (3, 0.05),
    ]
    for row in rows[2:4]:
        assert set(row) == {"seed", "overrides", "error"}
        assert "controller.required_improvement" in row["error"]
        assert "-1" in row["error"]
    for row in rows[:2] + rows[4:]:
        assert set(row) == {"seed", "overrides", "summary"}
        p = row["overrides"]["controller.required_improvement"]
        ref = direct_summary(tmp_path, p, row["seed"])
        assert without_wall_clock(row["summary"]) == without_wall_clock(json.loads(json.dumps(ref)))
        assert set(row["summary"]) == set(ref)

    agg = doc["aggregate"]
    assert [a["overrides"] for a in agg] == [
        {"controller.required_improvement": v} for v in (0.02, -1.0, 0.05)
    ]
    assert [(a["runs"], a["errors"]) for a in agg] == [(2, 0), (2, 2), (2, 0)]
    steps = sorted(r["summary"]["steps"] for r in rows[:2])
    assert agg[0]["steps_median"] == sum(steps) / 2
    assert "converged_fraction" in agg[0] and "steady_rms_um_median" in agg[0]
    assert len(csv_out.read_text().splitlines()) == 1 + 6
    # the aggregated table went to standard output
    assert "steps_median" in captured.out and "0.05" in captured.out

    # The shared step-map cache: whole maps only, no temporary file left behind.
    names = [p.name for p in (cache / "stepmaps").iterdir()]
    assert names and all(n.startswith("stepmap-") and ".tmp" not in n for n in names)

    # One row against the command itself: `tvflow simulate FILE --seed 3 --json OUT`.
    ref_json = tmp_path / "simulate.json"
    subprocess.run(
        [
            *(sys.executable, "-m", "tvflow", "simulate", str(tmp_path / "tiny-0.05.toml")),
            *("--seed", "3", "--json", str(ref_json), "--no-rerun"),
        ],
        check=True,
        capture_output=True,
    )
    assert without_wall_clock(rows[5]["summary"]) == without_wall_clock(
        json.loads(ref_json.read_text())
    )


def test_ctrl_c_keeps_the_finished_rows(local_ray, tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('scenario = "tiny.toml"\nseeds = 6\n')
    spec = load_sweep(sweep)

    def ctrl_c_after_the_first(progress):
        if progress.finished >= 1:
            raise KeyboardInterrupt

    result = run_sweep(spec, workers=1, on_progress=ctrl_c_after_the_first, progress_every_s=0.1)
    assert result.interrupted
    assert 1 <= len(result.rows) < 6
    seeds = [r["seed"] for r in result.rows]
    assert seeds == sorted(seeds) and all("summary" in r for r in result.rows)
    assert result.to_dict()["rows"] == result.rows


def test_tune_finds_the_best_of_its_trials(local_ray, tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    path = tmp_path / "tune.toml"
    path.write_text(
        'scenario = "tiny.toml"\nseeds = [1]\nmetric = "final_rms_um_median"\ntrials = 2\n'
        "[search]\n"
        '"controller.required_improvement" = { type = "float", low = 0.01, high = 0.2 }\n'
    )
    seen = []
    result = run_tune(load_tune(path), on_trial=seen.append)
    assert len(result.trials) == 2 and len(seen) == 2
    p = result.best["controller.required_improvement"]
    assert 0.01 <= p <= 0.2
    assert result.best_value == min(t["metric"] for t in result.trials)
    # The reported metric is the direct run's: one seed, so the median is its final RMS.
    ref = direct_summary(tmp_path, p, 1)
    assert result.best_value == pytest.approx(ref["final_rms_um"], rel=1e-12)
