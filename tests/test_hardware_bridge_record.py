"""A served session is a run like any other: `tvflow serve --record S.jsonl --json S.json`
driven by a fake LabVIEW client, then SIGTERM: both files are written and closed, and
`tvflow replay S.jsonl` re-decides every served frame identically, a client's goal
(issue 20: placement, pairs, ... sent in `targets` messages, changed mid-session) too."""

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


def _client_session(address, targets: dict | None = None) -> list[dict]:
    """Targets, then FRAMES positions messages: the beads move a little between frames
    (a scan pushes the scanned bead), as a camera would report them. `targets`: the
    `targets` message to send before frame k, by k (default: TARGETS before frame 0)."""
    rng = np.random.default_rng(5)
    beads = np.array([[-6.0, 3.0], [15.0, -4.0]])
    replies = []
    if targets is None:
        targets = {0: {"type": "targets", "positions": TARGETS}}
    with FakeLabVIEW(address, timeout=120.0) as lab:
        for k in range(FRAMES):
            if k in targets:
                lab.send(targets[k])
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


ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def _serve(tmp_path, targets: dict | None = None) -> tuple[list[dict], object, object]:
    """A served session under SIGTERM: (the replies, the recording's path, the summary's)."""
    cfg = tmp_path / "lab.toml"
    cfg.write_text(SCENARIO)
    record, summary = tmp_path / "S.jsonl", tmp_path / "S.json"
    cmd = [sys.executable, "-m", "tvflow", "serve", "--port", "0", "--scenario", str(cfg)]
    cmd += ["--record", str(record), "--json", str(summary), "--no-rerun"]
    with subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
    ) as proc:
        try:
            replies = _client_session(_listening(proc), targets)
            time.sleep(0.3)  # the last frame's record reaches the file
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        err = proc.stderr.read() if proc.stderr is not None else ""
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert any(r["type"] == "scan" for r in replies)
    return replies, record, summary


def _replay(record, out) -> dict:
    cmd = [sys.executable, "-m", "tvflow", "replay", str(record), "--json", str(out)]
    done = subprocess.run(
        [*cmd, "--no-rerun"], capture_output=True, text=True, timeout=300, env=ENV
    )
    assert done.returncode == 0, done.stderr
    return json.loads(out.read_text())


def test_a_served_session_is_recorded_summarised_and_replayed(tmp_path):
    replies, record, summary = _serve(tmp_path)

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

    r = _replay(record, tmp_path / "R.json")
    assert r["replay_steps"] == FRAMES
    assert r["replay_matches"] == FRAMES, r["replay_match_history"]


CHANGE = 10
"""The frame before which the client sends its second goal."""

GOALS = {
    0: {"type": "targets", "positions": TARGETS, "placement": "rigid"},
    CHANGE: {"type": "targets", "contact": [{"pairs": [[0, 1]], "gap": 1.0}]},
}
"""A rigid pattern (the targets follow the beads), then a contact pair (no positions)."""


def test_a_served_goal_is_recorded_and_replayed_as_the_bridge_steered(tmp_path):
    _, record, _ = _serve(tmp_path, GOALS)
    lines = [json.loads(s) for s in record.read_text().splitlines()]
    kinds = [s["type"] for s in lines]
    # A targets line right after the header, and one before the step of the new goal.
    noted = [s for s in lines if s["type"] == "targets"]
    assert kinds[:3] == ["header", "targets", "step"], kinds[:4]
    assert [s["step"] for s in noted] == [0, CHANGE]
    assert noted[0]["goal"] == {"placement": "rigid"}
    assert noted[0]["positions_um"] == TARGETS
    assert noted[1]["goal"] == {"contact": [{"pairs": [[0, 1]], "gap": 1.0}]}
    assert noted[1]["positions_um"] == []
    steps = [s for s in lines if s["type"] == "step"]
    assert kinds.index("targets", 2) == kinds.index("step") + CHANGE  # just before step 10

    r = _replay(record, tmp_path / "R.json")
    assert r["replay_steps"] == FRAMES
    assert r["replay_matches"] == FRAMES, r["replay_match_history"]
    # The goal is what made those decisions: replayed without its lines, they differ.
    bare = tmp_path / "bare.jsonl"
    bare.write_text("".join(json.dumps(s) + "\n" for s in lines if s["type"] != "targets"))
    r = _replay(bare, tmp_path / "B.json")
    assert r["replay_matches"] < FRAMES, r["replay_match_history"]
    assert len(steps) == FRAMES
