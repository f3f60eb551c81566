"""`tvflow serve` as a lab starts it: refusals with exit 2, and a guarded, fenced server."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import pytest
from hardware_fakes import FakeLabVIEW, ctrl_c_as_in_a_terminal
from tvflow._cli import main

TOKEN = "lab-token-0123456789"


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--host", "0.0.0.0"], "not loopback"),
        (["--host", ""], "empty host"),
        (["--host", "10.1.2.3"], "needs a shared token"),
        (["--port", "99999"], "--port must be an integer in [0, 65535], got 99999"),
        (["--client-timeout", "-1"], "--client-timeout must be > 0"),
        (["--client-timeout", "nan"], "--client-timeout must be finite"),
        (["--max-connections", "0"], "--max-connections must be an integer >= 1"),
        (["--decision-budget", "0"], "--decision-budget must be > 0"),
        (["--token", ""], "--token must not be empty"),
        (["--token", "a", "--token-file", "b"], "not both"),
        (["--token-file", "/nonexistent/token"], "cannot read the token file"),
    ],
)
def test_serve_refuses_to_start_with_exit_2(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written, not even a recording
    assert main(["serve", *(argv if "--port" in argv else ["--port", "0", *argv])]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_an_empty_token_file_and_an_empty_config_host_exit_2(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "token.txt").write_text("\n\n")
    assert main(["serve", "--port", "0", "--token-file", "token.txt"]) == 2
    assert "is empty" in capsys.readouterr().err
    cfg = tmp_path / "lab.toml"
    cfg.write_text(SCENARIO + '[hardware.labview]\nhost = ""\n')
    assert main(["serve", "--port", "0", "--scenario", str(cfg)]) == 2
    assert "empty" in capsys.readouterr().err


SCENARIO = """
seed = 4
[flow]
velocity_factor = 3.0
[step]
duration = 0.5
[model]
mode = "table"
[controller]
method = "best-of-batch"
durations = [0.125, 0.25]
window = [-1000.0, -1000.0, 1000.0, 1000.0]
max_candidates = 64
batch = 64
[particles]
positions = [[-6.0, 3.0], [7.0, -4.0]]
[targets]
positions = [[0.0, 0.0], [10.0, 0.0]]
"""


def test_serve_with_a_token_file_and_a_safe_field_end_to_end(tmp_path):
    pytest.importorskip("tvflow.engine")
    (tmp_path / "token.txt").write_text(TOKEN + "\n")
    cfg = tmp_path / "lab.toml"
    cfg.write_text(SCENARIO + "[hardware]\nsafe_field = [-50.0, -50.0, 50.0, 50.0]\n")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "tvflow", "serve", "--port", "0", "--scenario", str(cfg)]
    cmd += ["--token-file", str(tmp_path / "token.txt"), "--rrd", str(tmp_path / "s.rrd")]
    with subprocess.Popen(
        cmd,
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
            host, port = line.split("listening on ")[1].split()[0].rsplit(":", 1)
            with FakeLabVIEW((host, int(port)), timeout=60.0) as intruder:
                reply = intruder.ask({"type": "heartbeat", "token": "guess"})
                assert reply["type"] == "error" and "authentication" in reply["message"]
                assert intruder.recv() is None
            with FakeLabVIEW((host, int(port)), timeout=60.0) as lab:
                lab.send({"type": "heartbeat", "token": TOKEN})
                pts = [[-30.0, 20.0], [35.0, -25.0]]
                for _ in range(60):  # the warm-up (kernel compilation) may still run
                    reply = lab.ask({"type": "positions", "frame": -1, "positions": pts})
                    if reply["type"] != "error":
                        break
                    assert "budget" in reply["message"] or "busy" in reply["message"], reply
                    time.sleep(0.5)
                for k in range(4):
                    reply = lab.ask({"type": "positions", "frame": k, "positions": pts})
                    assert reply.get("frame") == k and reply["type"] in ("scan", "idle"), reply
                    if reply["type"] == "scan":
                        half, a = 0.5 * reply["length"], reply["angle"]
                        for s in (-half, half):
                            x = reply["centre"][0] + s * math.cos(a)
                            y = reply["centre"][1] + s * math.sin(a)
                            assert abs(x) <= 50.0 and abs(y) <= 50.0, reply
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
    assert proc.returncode == 0
