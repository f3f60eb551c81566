"""`tvflow run` and `tvflow serve`: the [hardware] table, and end to end on the sim rig."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from hardware_fakes import FakeLabVIEW, ctrl_c_as_in_a_terminal
from tvflow import _cmd_run
from tvflow.hardware import HardwareValueError
from tvflow.hardware._config import hardware_config


def test_hardware_table_defaults_and_values():
    cfg = hardware_config(
        {
            "period": 0.5,
            "camera": "sim",
            "sim": {"shape": [256, 320]},
            "nidaq": {"x": "Dev2/ao0"},
            "decision_latency": "measured",
        }
    )
    assert cfg.period == 0.5 and cfg.sim.shape == (256, 320) and cfg.nidaq.x == "Dev2/ao0"
    assert cfg.decision_latency is None and cfg.calibration == "auto"
    assert hardware_config(None).clock == "virtual"


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"perod": 1.0}, "unknown key hardware.perod"),
        ({"sim": {"pixelsize": 0.1}}, "unknown key hardware.sim.pixelsize"),
        ({"period": "fast"}, "hardware.period must be a number"),
        ({"max_steps": 1.5}, "hardware.max_steps must be an integer"),
        ({"camera": "webcam"}, "hardware.camera must be one of"),
        ({"clock": "wall"}, "hardware.clock"),
        ({"sim": {"shape": [4, 4]}}, "hardware.sim.shape"),
        ({"sim": 3}, r"\[hardware.sim\] must be a table"),
        ({"decision_latency": -1}, "decision_latency"),
        ({"period": -1}, r"^hardware\.period must be > 0 s, got -1$"),
        ({"period": 0}, r"^hardware\.period must be > 0 s, got 0$"),
        ({"period": float("nan")}, r"^hardware\.period must be finite, got nan$"),
        ({"power": 1.5}, r"^hardware\.power must be in \[0, 1\], got 1\.5$"),
        ({"timeout": True}, r"hardware\.timeout must be a number, got True \(a boolean\)"),
        (
            {"labview": {"port": 99999}},
            r"hardware\.labview\.port must be an integer in \[0, 65535\]",
        ),
        ({"perod": 1.0}, r"unknown key hardware\.perod \(did you mean 'period'\?\)"),
        ({"sim": {"pixelsize": 0.1}}, r"did you mean 'pixel_size'\?"),
    ],
)
def test_hardware_table_errors_name_the_field(table, match):
    with pytest.raises(HardwareValueError, match=match):
        hardware_config(table)


def test_run_arguments():
    parser = argparse.ArgumentParser()
    _cmd_run.add_arguments(parser)
    args = parser.parse_args(["cfg.toml"])
    assert (args.config, args.hardware, args.record) == ("cfg.toml", "sim", None)
    args = parser.parse_args(["cfg.toml", "--hardware", "labview", "--max-steps", "3"])
    assert (args.hardware, args.max_steps) == ("labview", 3)
    with pytest.raises(SystemExit):
        parser.parse_args(["cfg.toml", "--hardware", "arduino"])


CONFIG = """
seed = 4
[flow]
velocity_factor = 3.0
[step]
duration = 0.5
[controller]
method = "best-of-batch"
durations = [0.125, 0.25, 0.5]
window = [-20.0, -20.0, 20.0, 20.0]
max_candidates = 256
batch = 256
[particles]
positions = [[-6.0, 3.0], [7.0, -4.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]
[run]
max_steps = 4
stop_rms = 0.0
diffusion = 0.01
true_velocity_factor = 2.4
[hardware]
calibration = "auto"
[hardware.sim]
shape = [320, 320]
"""


def test_tvflow_run_on_the_sim_rig(tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        CONFIG.replace(
            'calibration = "auto"',
            f'calibration = "auto"\nsave_calibration = "{tmp_path / "cal.json"}"',
        )
    )
    parser = argparse.ArgumentParser()
    _cmd_run.add_arguments(parser)
    args = parser.parse_args(
        [
            str(cfg),
            "--record",
            str(tmp_path / "run.jsonl"),
            "--json",
            str(tmp_path / "summary.json"),
            "--rrd",
            str(tmp_path / "run.rrd"),
        ]
    )
    assert _cmd_run.run(args) == 0
    assert (tmp_path / "run.rrd").stat().st_size > 0
    captured = capsys.readouterr()
    out = captured.out
    assert "step    3" in out and "max-steps after 4 steps" in out
    # the summary table, as simulate prints it
    assert "\ntvflow run rig\n" in out and "RMS distance to targets" in out
    # window ±20 µm plus l = 7.8 µm, on a 320 px camera calibrated over 3/4 of its ±26 µm
    # field: said before the first step
    assert "reaches outside the rig's safe field" in captured.err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] == 4 and len(summary["rms_history_um"]) == 5
    lines = (tmp_path / "run.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["type"] == "end"
    assert (tmp_path / "cal.json").exists()
    # The rig's recording replays: the same controller re-decides every step identically.
    from tvflow._cli import main

    rep = tmp_path / "replay.json"
    assert main(["replay", str(tmp_path / "run.jsonl"), "--json", str(rep), "--no-rerun"]) == 0
    replay = json.loads(rep.read_text())
    assert replay["replay_steps"] == replay["replay_matches"] == 4
    assert replay["model_residual_rms_um"] is not None


def test_tvflow_run_steers_to_the_scenario_goal_and_replays(tmp_path):
    """A goal beyond fixed targets (issue 20) on the rig: the pattern is placed freely
    (the pattern's 10 µm kept): first on the observed beads' centroid, then at every step
    either re-fitted there or the last placement held, while it costs at most 1.1× the
    best fit (for two beads d apart that is (d − 10)² / 2 µm²); the recording replays
    identically."""
    import numpy as np
    from tvflow._cli import main

    cfg = tmp_path / "goal.toml"
    text = CONFIG.replace('calibration = "auto"', 'calibration = "true"')
    cfg.write_text(text.replace("[run]", 'placement = "rigid"\n[run]'))
    record, out = tmp_path / "goal.jsonl", tmp_path / "goal.json"
    argv = ["run", str(cfg), "--quiet", "--no-rerun", "--record", str(record)]
    assert main([*argv, "--json", str(out)]) == 0
    placed = json.loads(out.read_text())["placement_history"]
    steps = [json.loads(s) for s in record.read_text().splitlines()[1:-1]]
    assert len(placed) == len(steps) == 4
    last = None
    for p, s in zip(placed, steps, strict=True):
        obs = np.array(s["observed_um"])
        pts = np.array(p["points_um"])
        assert np.hypot(*np.subtract(*pts)) == pytest.approx(10.0, abs=1e-9)
        if last is None or not np.allclose(p["centre_um"], last["centre_um"], atol=1e-12):
            np.testing.assert_allclose(p["centre_um"], obs.mean(axis=0), atol=1e-9)
        else:
            np.testing.assert_allclose(pts, last["points_um"], atol=1e-12)
            held = min(np.sum((obs - pts) ** 2), np.sum((obs - pts[::-1]) ** 2))
            best = (np.hypot(*np.subtract(*obs)) - 10.0) ** 2 / 2.0
            assert held <= 1.1 * best + 1e-9
        last = p
    rep = tmp_path / "replay.json"
    assert main(["replay", str(record), "--json", str(rep), "--no-rerun"]) == 0
    assert json.loads(rep.read_text())["replay_match_history"] == [True] * 4


def test_tvflow_run_rejects_unknown_hardware_keys(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(CONFIG.replace("[hardware]", "[hardware]\nlaser = 3"))
    parser = argparse.ArgumentParser()
    _cmd_run.add_arguments(parser)
    with pytest.raises(ValueError, match=r"unknown key hardware\.laser"):
        _cmd_run.run(parser.parse_args([str(cfg)]))


def test_tvflow_serve_end_to_end(tmp_path):
    cfg = tmp_path / "serve.toml"
    cfg.write_text(CONFIG)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tvflow",
            "serve",
            "--port",
            "0",
            "--scenario",
            str(cfg),
            "--rrd",
            str(tmp_path / "serve.rrd"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=ctrl_c_as_in_a_terminal,
    ) as proc:
        try:
            line = ""
            deadline = time.monotonic() + 120
            while "listening on" not in line and time.monotonic() < deadline:
                line = proc.stdout.readline()
                if not line and proc.poll() is not None:
                    pytest.fail(f"serve exited: {proc.stderr.read()}")
            address = line.split("listening on ")[1].split()[0]
            host, port = address.rsplit(":", 1)
            assert host == "127.0.0.1"
            with FakeLabVIEW((host, int(port)), timeout=60.0) as client:
                reply = client.ask(
                    {
                        "type": "positions",
                        "frame": 1,
                        "time": 0.0,
                        "positions": [[-6.0, 3.0], [7.0, -4.0]],
                    }
                )
                assert reply["type"] in ("scan", "idle") and reply["frame"] == 1
                client.send_body(b"junk")
                assert client.recv()["type"] == "error"
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
    assert proc.returncode == 0
    assert (tmp_path / "serve.rrd").stat().st_size > 0


def test_tvflow_run_nidaq_without_a_driver_fails_cleanly(tmp_path, capsys):
    from tvflow.hardware import Affine2D, Calibration

    cal = tmp_path / "cal.json"
    Calibration(Affine2D.similarity(0.162), Affine2D.similarity(0.1), (-5, -5), (5, 5)).save(cal)
    cfg = tmp_path / "nidaq.toml"
    cfg.write_text(CONFIG.replace('calibration = "auto"', f'calibration = "{cal}"'))
    from tvflow._cli import main

    rc = main(["run", str(cfg), "--hardware", "nidaq", "--no-rerun"])
    assert rc == 1
    assert "NI-DAQmx" in capsys.readouterr().err


def test_tvflow_run_nidaq_needs_a_calibration_file(tmp_path):
    cfg = tmp_path / "nidaq.toml"
    cfg.write_text(CONFIG)
    parser = argparse.ArgumentParser()
    _cmd_run.add_arguments(parser)
    with pytest.raises(ValueError, match="calibration file"):
        _cmd_run.run(parser.parse_args([str(cfg), "--hardware", "nidaq"]))


def test_the_sim_rig_takes_the_scenarios_bead_size_and_excluded_volume(monkeypatch):
    """`tvflow run --hardware sim` builds its microscope with the scenario's beads: their
    radius, spread and hard-sphere contacts (they were always the defaults)."""
    from types import SimpleNamespace

    import numpy as np
    import tvflow.hardware
    from tvflow import _rig_setup
    from tvflow.engine import scenario_from_dict

    seen: dict = {}
    monkeypatch.setattr(tvflow.hardware, "SimMicroscope", lambda *a, **k: seen.update(k))
    grid = {"rows": 2, "cols": 2, "spacing": 10.0, "centre": [0.0, 0.0]}
    sc = scenario_from_dict(
        {
            "particles": {"grid": grid, "radius": 2.5, "radius_sd": 0.2},
            "targets": {"grid": grid},
            "run": {"excluded_volume": False},
        }
    )
    sim = SimpleNamespace(
        seed=3, diffusion=None, shape=(64, 64), pixel_size=0.2, substep=0.01, frame_delay_s=0.0
    )
    hw = SimpleNamespace(sim=sim, clock=None, exposure=0.01)
    setup = SimpleNamespace(
        plant_seed=np.random.SeedSequence(1), positions=np.zeros((4, 2)), stuck=()
    )
    _rig_setup.sim_rig(sc, hw, setup)
    assert (seen["radius"], seen["radius_sd"], seen["excluded_volume"]) == (2.5, 0.2, False)
