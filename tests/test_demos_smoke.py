"""Every demo runs at a tiny size on the CPU, checks its physical outcome, and leaves a
recording that verifies and holds the contract's entities with one row per step."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

pytest.importorskip("rerun")

from test_viz_sink import PER_STEP, assert_contract, read_recording, verify
from tvflow._cmd_demo import DEMOS

PLOTS = {
    "grid3x3-repulsion": ["/plots/pair_distances"],
    "closed-loop-few": ["/plots/action_at_distance/points"],
    "assemble": ["/targets/placed", "/stages"],
}
"""Plot entities a tiny run already holds."""


def run_demo(name: str, tmp_path, *extra: str) -> subprocess.CompletedProcess:
    rrd = tmp_path / f"{name}.rrd"
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "tvflow",
            "demo",
            name,
            "--tiny",
            "--no-png",
            "--rrd",
            str(rrd),
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize("name", sorted(DEMOS))
def test_demo_tiny(name, tmp_path):
    proc = run_demo(name, tmp_path)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    # one check ("the check passed") or several ("all 3 checks passed"), all of them passed
    assert re.search(r"^(all \d+ checks|the check) passed$", proc.stdout, re.M), out
    # a --tiny run is too short to hold: its summary says so instead of printing nan
    assert "nan" not in proc.stdout and "over 0 steps" not in proc.stdout, out
    rrd = tmp_path / f"{name}.rrd"
    verify(rrd)
    ents = read_recording(rrd)
    steps = len(set(ents["/particles"].steps))
    assert steps >= 1
    assert_contract(ents, steps)
    if name.startswith("closed-loop"):
        cam = ents["/camera/image"]
        assert cam.rows == steps and sorted(cam.steps) == list(range(steps))
    for path in PLOTS.get(name, []):
        assert path in ents, f"{path} missing from {name}; have {sorted(ents)}"
    assert set(PER_STEP) <= set(ents)


def test_demo_list():
    proc = subprocess.run(
        [sys.executable, "-m", "tvflow", "demo", "--list"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0
    for name in DEMOS:
        assert name in proc.stdout


def test_unknown_demo_is_an_error():
    proc = subprocess.run(
        [sys.executable, "-m", "tvflow", "demo", "no-such-demo"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "grid3x3-approach" in proc.stderr
