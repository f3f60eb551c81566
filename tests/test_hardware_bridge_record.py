"""A served session is a run like any other: `tvflow serve --record S.jsonl --json S.json`
driven by a fake LabVIEW client, then SIGTERM: both files are written and closed, and
`tvflow replay S.jsonl` re-decides every served frame identically."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hardware_fakes import FakeLabVIEW

FRAMES = 20

SCENARIO = """
seed = 11
[flow]
velocity_factor = 3.0
[step]
duration = 0.5
[model]
mode = "table"
[controller]
method = "best-of-batch"
durations = [0.125, 0.25]
window = [-40.0, -40.0, 40.0, 40.0]
max_candidates = 64
batch = 64
"""
"""No [targets]: the client sends them, as LabVIEW does."""

TARGETS = [[0.0, 0.0], [10.0, 0.0]]


def _listening(proc) -> tuple[str, int]:
    line = ""
    deadline = time.monotonic() + 180
    while "listening on" not in line:
        if time.monotonic() > deadline:
            pytest.fail("serve did not start listening in time")
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            pytest.fail(f"serve exited: {proc.stderr.read()}")
    host, port = line.split("listening on ")[1].split()[0].rsplit(":", 1)
    return host, int(port)


def _client_session(address) -> list[dict]:
    """Targets, then FRAMES positions messages: the beads move a little between frames
    (a scan pushes the scanned bead), as a camera would report them."""
    rng = np.random.default_rng(5)
    beads = np.array([[-6.0, 3.0], [15.0, -4.0]])
    replies = []
    with FakeLabVIEW(address, timeout=120.0) as lab:
        lab.send({"type": "targets", "positions": TARGETS})
        for k in range(FRAMES):
            reply = lab.ask({"type": "positions", "frame": k, "positions": beads.tolist()})
            assert reply is not None and reply.get("frame") == k, reply
            assert reply["type"] in ("scan", "idle"), reply
            replies.append(reply)
            if reply["type"] == "scan":  # the scanned bead moves against the scan direction
                c = np.asarray(reply["centre"])
                i = int(np.argmin(np.linalg.norm(beads - c, axis=1)))
                a = reply["angle"]
                beads[i] -= 0.8 * np.array([math.cos(a), math.sin(a)])
            beads += rng.normal(0.0, 0.05, beads.shape)
    return replies


def test_a_served_session_is_recorded_summarised_and_replayed(tmp_path):
    cfg = tmp_path / "lab.toml"
    cfg.write_text(SCENARIO)
    record, summary, replayed = tmp_path / "S.jsonl", tmp_path / "S.json", tmp_path / "R.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "tvflow", "serve", "--port", "0", "--scenario", str(cfg)]
    cmd += ["--record", str(record), "--json", str(summary), "--no-rerun"]
    with subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    ) as proc:
        try:
            replies = _client_session(_listening(proc))
            time.sleep(0.3)  # the last frame's record reaches the file
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        err = proc.stderr.read()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert any(r["type"] == "scan" for r in replies)

    lines = [json.loads(s) for s in record.read_text().splitlines()]
    assert lines[0]["type"] == "header" and lines[0]["command"] == "serve"
    assert lines[-1]["type"] == "end" and lines[-1]["stop_reason"] == "interrupted"
    steps = [s for s in lines if s["type"] == "step"]
    assert len(steps) == FRAMES
    # every recorded decision is the reply the client got
    for s, reply in zip(steps, replies, strict=True):
        segs = s["decision"]["segments"]
        assert (reply["type"] == "scan") == bool(segs)
        if segs:
            assert segs[0]["centre"] == reply["centre"]
            assert segs[0]["angle"] % (2 * math.pi) == pytest.approx(reply["angle"], abs=1e-12)
            assert segs[0]["duration"] == reply["duration"]
    s = json.loads(summary.read_text())
    assert s["steps"] == FRAMES and s["stop_reason"] == "interrupted"
    assert s["bridge_frames"] == FRAMES and s["bridge_overruns"] == 0

    replay = [sys.executable, "-m", "tvflow", "replay", str(record), "--json", str(replayed)]
    out = subprocess.run(
        [*replay, "--no-rerun"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    r = json.loads(replayed.read_text())
    assert r["replay_steps"] == FRAMES
    assert r["replay_matches"] == FRAMES, r["replay_match_history"]
