"""Record and replay: `tvflow simulate --record` then `tvflow replay` re-decides every step
identically with the recorded controller, and the model residual is what the truth says."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tvflow.engine import parse_scenario
from tvflow.engine._recording import RecordedRun, RecordError, scenario_to_dict

SCENARIO = """
name = "two"
seed = 3
[flow]
velocity_factor = 9.0
[step]
duration = 0.5
[controller]
method = "{method}"
durations = [0.5, 0.25]
window = [-30.0, -30.0, 30.0, 30.0]
max_candidates = 200
batch = 64
[particles]
random = {{ count = 3, window = [-20.0, -20.0, 20.0, 20.0], min_distance = 6.0 }}
[targets]
grid = {{ rows = 1, cols = 3, spacing = 10.0 }}
[run]
max_steps = 5
stop_rms = 0.0
diffusion = {D}
detection_noise = {noise}
true_velocity_factor = 4.5
[model]
mode = "table"
"""


def _main(argv):
    from tvflow._cli import main

    return main(argv)


def _write(tmp_path, name="s.toml", **kw):
    kw = {"method": "random-search", "D": 0.01, "noise": 0.02, **kw}
    f = tmp_path / name
    f.write_text(SCENARIO.format(**kw))
    return f


def test_scenario_round_trips_through_its_dict():
    from tvflow.engine import scenario_from_dict

    sc = parse_scenario(SCENARIO.format(method="best-of-batch", D=0.01, noise=0.0), name="two")
    back = scenario_from_dict(scenario_to_dict(sc), name="two")
    for field in ("seed", "flow", "true_flow", "period", "objective", "controller"):
        assert getattr(back, field) == getattr(sc, field), field
    for field in ("particles", "targets", "run", "plant", "mode"):
        assert repr(getattr(back, field)) == repr(getattr(sc, field)), field


def test_replay_of_a_simulated_run_reproduces_every_decision(tmp_path, capsys):
    f = _write(tmp_path)
    run, out = tmp_path / "run.jsonl", tmp_path / "replay.json"
    sim = tmp_path / "sim.json"
    assert _main(["simulate", str(f), "--record", str(run), "--json", str(sim), "--no-rerun"]) == 0
    lines = [json.loads(x) for x in run.read_text().splitlines()]
    assert [x["type"] for x in lines] == ["header"] + ["step"] * 5 + ["end"]
    header = lines[0]
    assert header["seed"] == 3 and header["mode"] == "table" and header["rng"] == "sequential"
    assert header["flow"]["velocity_factor"] == 9.0 and header["velocity_factor"] == 9.0
    assert header["true_flow"]["velocity_factor"] == 4.5
    assert header["controller"]["max_candidates"] == 200
    for step in lines[1:-1]:
        segs = step["decision"]["segments"]
        assert len(segs) <= 1 and len(step["observed_um"]) == 3
        if segs:
            assert set(segs[0]) == {"centre", "angle", "length", "duration", "scan_count"}
            assert segs[0]["length"] == pytest.approx(15.54)
    assert lines[-1]["steps"] == 5
    capsys.readouterr()

    assert _main(["replay", str(run), "--json", str(out), "--no-rerun"]) == 0
    assert "5 of 5 decisions identical" in capsys.readouterr().out
    rep = json.loads(out.read_text())
    assert rep["replay_steps"] == 5 and rep["replay_matches"] == 5
    assert rep["replay_match_history"] == [True] * 5
    simulated = json.loads(sim.read_text())
    # the same decisions, so the same paths and durations as the simulated run
    assert rep["duration_history_s"] == simulated["duration_history_s"]
    assert rep["steps"] == 5 and rep["stop_reason"] == "end-of-record"

    # The model (v = 9) overshoots the plant (v = 4.5): residual = observed at k+1 minus the
    # recorded prediction; the replay's model predicts exactly what was recorded.
    recorded = RecordedRun.read(run)
    res = []
    for k in range(5):
        if recorded.applied[k]:
            res.append(recorded.next_observed[k] - recorded.predicted[k])
    want = float(np.sqrt(np.mean(np.sum(np.concatenate(res) ** 2, axis=1))))
    assert rep["model_residual_rms_um"] == pytest.approx(want, rel=1e-9)
    assert want > 0.5  # half the velocity: far more than diffusion and noise


def test_replay_of_a_run_with_a_goal_steers_to_the_same_goal(tmp_path, capsys):
    """A goal beyond fixed targets (issue 20: a rigid pattern) is in the recorded
    scenario, and the replay steers to it again: every decision and placement identical."""
    text = SCENARIO.format(method="best-of-batch", D=0.01, noise=0.02)
    text = text.replace("[run]", 'placement = "rigid"\n[run]')
    f = tmp_path / "goal.toml"
    f.write_text(text)
    run, out = tmp_path / "run.jsonl", tmp_path / "replay.json"
    assert _main(["simulate", str(f), "--record", str(run), "--no-rerun"]) == 0
    header = json.loads(run.read_text().splitlines()[0])
    assert header["scenario"]["targets"]["placement"] == "rigid"
    capsys.readouterr()
    assert _main(["replay", str(run), "--json", str(out), "--no-rerun"]) == 0
    rep = json.loads(out.read_text())
    assert rep["replay_match_history"] == [True] * 5
    assert (
        rep["placement_history"]
        == json.loads(run.read_text().splitlines()[-1])["placement_history"]
    )


def test_replay_with_the_true_model_has_no_residual(tmp_path, capsys):
    # No diffusion, no noise: the plant moves exactly as a v = 4.5 model predicts.
    f = _write(tmp_path, D=0.0, noise=0.0)
    run = tmp_path / "run.jsonl"
    assert _main(["simulate", str(f), "--record", str(run), "--no-rerun"]) == 0
    truth = _write(tmp_path, "truth.toml", D=0.0, noise=0.0, method="random-search").read_text()
    truth_file = tmp_path / "truth.toml"
    truth_file.write_text(truth.replace("velocity_factor = 9.0", "velocity_factor = 4.5"))
    out = tmp_path / "replay.json"
    argv = ["replay", str(run), "--scenario", str(truth_file), "--json", str(out), "--no-rerun"]
    assert _main(argv) == 0
    rep = json.loads(out.read_text())
    assert rep["model_residual_rms_um"] < 1e-9
    assert rep["replay_steps"] == 5
    assert "(scenario two)" in capsys.readouterr().out


def test_bad_recordings_are_clear_errors(tmp_path, capsys):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"type": "step"}\n')
    with pytest.raises(RecordError, match="not a tvflow run recording"):
        RecordedRun.read(bad)
    assert _main(["replay", str(bad)]) == 2
    assert "not a tvflow run recording" in capsys.readouterr().err
    assert _main(["replay", str(tmp_path / "missing.jsonl")]) == 2
    assert "cannot read the recording" in capsys.readouterr().err
