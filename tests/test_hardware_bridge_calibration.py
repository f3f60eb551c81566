"""`tvflow serve` with online calibration (its default) answers every frame, also for a
client whose beads do not move as predicted (issue 18, item 2): the step maps of each new
velocity factor are built in the background while the served controller keeps deciding
on the maps it has. Functional only: which replies came, not how fast (the benchmark
`benchmarks/serve_calibration.py` times them)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hardware_fakes import FakeLabVIEW
from tvflow import _cmd_serve

SCENARIO = {
    "seed": 2,
    "flow": {"velocity_factor": 4.0},
    "step": {"duration": 0.5},
    "controller": {
        "method": "best-of-batch",
        "durations": [0.125, 0.25],
        "window": [-40.0, -40.0, 40.0, 40.0],
        "max_candidates": 256,
        "batch": 256,
    },
    "particles": {"positions": [[-6.0, 3.0], [7.0, -4.0], [0.0, 9.0]]},
    "targets": {"positions": [[0.0, 0.0], [10.0, 0.0], [0.0, 12.0]]},
}


@pytest.fixture(scope="module")
def served():
    """A served session as `tvflow serve` builds it (map mode, calibration online), on
    a thread; yields (address, calibration)."""
    from tvflow.engine import scenario_from_dict
    from tvflow.hardware import BridgePlant

    sc = scenario_from_dict(SCENARIO, source="serve-cal.toml")
    parts = _cmd_serve._warm_parts(sc, seed=None, arch="cpu", with_targets=True)
    assert parts.calibration is not None and parts.mode == "map"
    plant = BridgePlant(
        period=sc.period,
        targets=parts.targets,
        scan_length=sc.flow.scan_length,
        default_duration=sc.period,
    )
    server = _cmd_serve._server(plant, "127.0.0.1", 0, None, 60.0, 2)
    runner = _cmd_serve._runner(plant, parts, sc, rerun=None, record=None)
    server.start()
    thread = threading.Thread(target=runner.run, daemon=True)
    thread.start()
    try:
        yield server.address, parts
    finally:
        server.stop()
        thread.join(30)
        parts.calibration.builds.wait(60)


def test_the_prebuild_leaves_the_served_controller_nothing_to_build(served):
    from tvflow.engine._map_builds import maps_ready, scan_counts

    _, parts = served
    ctl = parts.controller
    assert maps_ready(ctl.model, scan_counts(ctl)) or parts.calibration.builds.switches


def test_a_client_whose_beads_do_not_move_as_predicted_gets_scan_or_idle(served):
    address, parts = served
    cal = parts.calibration
    rng = np.random.default_rng(0)
    beads = np.array(SCENARIO["particles"]["positions"], dtype=float)
    replies = []
    with FakeLabVIEW(address, timeout=60.0) as lab:
        for k in range(16):
            # the beads barely move whatever is scanned (stuck, jittering): the estimate
            # of v runs away from the model's, and new maps are asked for
            pts = beads + rng.normal(0.0, 0.3, beads.shape)
            reply = lab.ask({"type": "positions", "frame": k, "positions": pts.tolist()})
            replies.append(reply)
    assert [r["frame"] for r in replies] == list(range(16))
    assert all(r["type"] in ("scan", "idle") for r in replies), replies
    assert cal.rebuilds >= 1  # new models were asked for while the frames came
    assert cal.builds.wait(120) and not cal.builds.errors
    assert cal.builds.builds >= 1  # and built in the background
