"""Controllers as plug-ins: a class of one's own on PYTHONPATH runs with `tvflow simulate`
through `method = "module:Class"`; the registry; one-line errors for bad references."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tvflow.engine import (
    Controller,
    ControllerParams,
    Decision,
    ObjectiveParams,
    ScenarioError,
    make_controller,
    parse_scenario,
    register_controller,
)

EXAMPLE = Path(__file__).resolve().parent.parent / "docs" / "examples" / "my_controller.py"

SCENARIO = """
name = "plug-in"
seed = 1
[flow]
velocity_factor = 9.0
[step]
duration = 0.2
[controller]
method = "my_controller:FewPaths"
[particles]
positions = [[-12.0, 0.0], [12.0, 4.0]]
[targets]
positions = [[-6.0, 0.0], [6.0, 4.0]]
[run]
max_steps = 12
stop_rms = 1.0
[model]
mode = "exact"
"""


def test_a_controller_from_pythonpath_runs_with_tvflow_simulate(tmp_path):
    """The docs' example, copied to a folder on PYTHONPATH, drives `tvflow simulate`: every
    step is its decision, its scans move the beads toward the targets."""
    shutil.copy(EXAMPLE, tmp_path / "my_controller.py")
    (tmp_path / "plug-in.toml").write_text(SCENARIO, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    out = tmp_path / "summary.json"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "tvflow",
            "simulate",
            "plug-in.toml",
            "--json",
            str(out),
            "--no-rerun",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr
    s = json.loads(out.read_text(encoding="utf-8"))
    assert s["method"] == "my_controller:FewPaths"
    assert s["converged"] and s["stop_reason"] == "converged" and s["final_rms_um"] <= 1.0
    # FewPaths evaluates exactly 64 paths per step and scans a full period when it moves.
    assert set(s["candidates_history"]) == {64}
    applied = [segs for segs in s["segments_history"] if segs]
    assert applied and all(seg["duration"] == pytest.approx(0.2) for (seg,) in applied)
    rms = s["rms_history_um"]
    start_rms = float(np.sqrt(np.mean(np.sum(np.array([[6.0, 0.0], [6.0, 0.0]]) ** 2, 1))))
    assert rms[0] == pytest.approx(start_rms, rel=1e-9) and rms[-1] <= 1.0


def test_the_example_uses_public_names_only():
    text = EXAMPLE.read_text(encoding="utf-8")
    assert "tvflow.engine._" not in text and "from tvflow.engine import" in text


@pytest.mark.parametrize(
    ("method", "message"),
    [
        ("no_such_module_xyz:Thing", "module 'no_such_module_xyz' not found"),
        ("json:NoSuchThing", "module 'json' has no attribute 'NoSuchThing'"),
        ("json:dumps", "'dumps' is not a tvflow.engine.Controller subclass"),
        ("mcp", "did you mean 'mpc'"),
    ],
)
def test_a_bad_method_is_one_line_naming_it(method, message):
    with pytest.raises(ScenarioError, match=message) as err:
        parse_scenario(f'[controller]\nmethod = "{method}"\n')
    assert "\n" not in str(err.value) and "controller.method" in str(err.value)


class _Still(Controller):
    """Never scans (a registry test double)."""

    def propose(self, positions, targets, *, assignment=None) -> Decision:
        p = np.asarray(positions, dtype=float)
        return Decision(
            path=None,
            duration=0.0,
            scan_count=0,
            predicted_objective=0.0,
            current_objective=0.0,
            candidates_evaluated=0,
            decision_ms=0.0,
            predicted_positions=p,
        )


class _Model:
    params = None


def test_register_controller_makes_a_name_and_keeps_the_built_ins():
    register_controller("still-test", _Still)
    params = ControllerParams(method="still-test")
    ctl = make_controller(params, model=_Model(), objective=ObjectiveParams(), period=0.1)
    assert isinstance(ctl, _Still) and ctl.method == "still-test"
    assert params.max_candidates == Controller.default_max_candidates
    with pytest.raises(ValueError, match="applies to method 'mpc' only"):
        ControllerParams(method="still-test", horizon=2)
    with pytest.raises(ValueError, match="built in"):
        register_controller("mpc", _Still)
    with pytest.raises(ValueError, match="without ':'"):
        register_controller("a:b", _Still)


def test_a_sweep_run_takes_a_plug_in_method(tmp_path, monkeypatch):
    """A sweep's grid may name a plug-in: its run (no Ray here: `run_one`, what each worker
    calls) is the plug-in's run, with the row's summary naming it."""
    from tvflow.studies import parse_sweep, run_one

    shutil.copy(EXAMPLE, tmp_path / "my_controller.py")
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "base.toml").write_text(SCENARIO.replace("max_steps = 12", "max_steps = 2"))
    spec = parse_sweep(
        'scenario = "base.toml"\nseeds = 1\n[grid]\n'
        '"controller.method" = ["my_controller:FewPaths", "random-search"]\n',
        relative_to=tmp_path,
    )
    rows = [run_one(spec.base, run.overrides, run.seed) for run in spec.runs()]
    assert [r.get("error") for r in rows] == [None, None]
    assert [r["summary"]["method"] for r in rows] == ["my_controller:FewPaths", "random-search"]
    assert set(rows[0]["summary"]["candidates_history"]) == {64}
