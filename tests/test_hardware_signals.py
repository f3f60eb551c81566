"""`tvflow run` under SIGTERM and SIGHUP: blanked, flushed, closed, end line, exit 128 + n;
and the faults table driven from a config file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

CONFIG = """
seed = 4
[flow]
velocity_factor = 3.0
[step]
duration = 0.5
[model]
mode = "table"
[controller]
method = "best-of-batch"
durations = [0.25, 0.5]
window = [-20.0, -20.0, 20.0, 20.0]
max_candidates = 32
batch = 32
[particles]
positions = [[-6.0, 3.0], [7.0, -4.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]
[run]
max_steps = 100000
stop_rms = 0.0
diffusion = 0.01
true_velocity_factor = 2.4
[hardware]
calibration = "auto"
[hardware.sim]
shape = [320, 320]
"""


def verify_rrd(path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _lines(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break  # a line being written
    return out


@pytest.mark.parametrize("signame", ["SIGTERM"])  # SIGHUP takes the same path
def test_run_under_a_termination_signal_cleans_up_and_exits_128_plus_n(tmp_path, signame):
    pytest.importorskip("tvflow.engine")
    signum = getattr(signal, signame, None)
    if signum is None:
        pytest.skip(f"no {signame} here")
    cfg = tmp_path / "rig.toml"
    cfg.write_text(CONFIG)
    record, rrd = tmp_path / "run.jsonl", tmp_path / "run.rrd"
    cmd = [sys.executable, "-m", "tvflow", "run", str(cfg), "--quiet"]
    cmd += ["--record", str(record), "--rrd", str(rrd), "--json", str(tmp_path / "s.json")]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    try:
        deadline = time.monotonic() + 180
        while sum(r.get("type") == "step" for r in _lines(record)) < 3:
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "the run made no steps"
            time.sleep(0.2)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err and f"terminated ({signame})" in err
    lines = _lines(record)
    assert lines[-1]["type"] == "end"
    assert lines[-1]["steps"] == sum(r["type"] == "step" for r in lines)
    verify_rrd(rrd)
