"""`tvflow bench latency`: stage-by-stage loop latency on the simulated microscope."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tvflow._cli import main
from tvflow._latency import SIM_CONFIG


def test_bench_latency_prints_percentiles_and_writes_them(tmp_path, capsys):
    out = tmp_path / "L.json"
    argv = ["bench", "latency", "--hardware", "sim", "--cycles", "8", "--json", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "latency over 8 cycles (sim)" in printed
    assert "p50" in printed and "p99" in printed
    got = json.loads(out.read_text())
    assert got["cycles"] == 8
    stages = got["stages"]
    assert set(stages) == {"exposure", "readout", "detection", "decision", "start", "total"}
    for name, st in stages.items():
        # an idle step starts no waveform: start and total count the scanning steps only
        assert st["count"] == 8 or (name in ("start", "total") and st["count"] >= 1), name
        assert 0 <= st["p50_ms"] <= st["p95_ms"] <= st["p99_ms"] <= st["max_ms"], name
    # the exposure is the camera's ([hardware] exposure, 10 ms by default)
    assert stages["exposure"]["p50_ms"] == pytest.approx(10.0, abs=1e-6)
    # the whole delay holds the exposure and every stage after it
    assert stages["total"]["p50_ms"] >= stages["exposure"]["p50_ms"]


# -- the blink test -------------------------------------------------------------------


def _blink(frame_delay: float, **camera):
    from tvflow.hardware import (
        BlinkSettings,
        SimCameraSettings,
        SimMicroscope,
        blink_test,
    )
    from tvflow.hardware._blink import park_point

    beads = [[-5.0, 3.0], [5.0, -3.0]]
    settings = SimCameraSettings(shape=(128, 128), **camera)
    with SimMicroscope(beads, camera=settings, frame_delay=frame_delay, seed=4) as sim:
        sim.scanner.calibration = sim.true_calibration
        sim.camera.start()
        at = park_point(sim.true_calibration, settings.shape, beads)
        return blink_test(
            sim.camera, sim.scanner, at_um=at, clock=sim.clock, settings=BlinkSettings(blinks=5)
        ), at


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.2])
def test_the_blink_test_measures_the_injected_frame_delay(delay):
    """The simulated camera hands each frame over `frame_delay` after its exposure (on the
    virtual clock: exactly); every blink's latency is that delay within a frame interval."""
    got, at = _blink(delay)
    assert got.seen == 5
    assert got.frame_interval == pytest.approx(delay, abs=1e-9)  # snap takes the delay
    for lat in got.latencies:
        assert abs(lat - delay) <= got.frame_interval + 1e-9
    assert (got.frames_to_spot == 1).all()  # the first frame after the command shows it
    assert got.contrast > 10
    # parked away from both beads, and where the calibration says it shows
    assert min(np.hypot(at[0] - x, at[1] - y) for x, y in [(-5, 3), (5, -3)]) > 10
    d = got.to_dict()
    assert d["seen"] == 5 and d["latency_ms"]["p50"] == pytest.approx(1e3 * delay, abs=1e-6)


def test_a_camera_that_cannot_see_the_spot_reports_no_latency():
    got, _ = _blink(0.05, spot_signal=0.0)
    assert got.seen == 0 and np.isnan(got.latencies).all()
    assert got.to_dict()["latency_ms"]["p50"] is None


BLINK_CONFIG = SIM_CONFIG.replace('clock = "real"', 'clock = "virtual"').replace(
    "[hardware.sim]\n", "[hardware.sim]\nframe_delay_s = 0.04\n"
)
"""The latency bench's own scenario on the virtual clock, frames 40 ms late."""


def test_bench_latency_blink_prints_and_writes_the_latency(tmp_path, capsys):
    cfg, out = tmp_path / "rig.toml", tmp_path / "B.json"
    cfg.write_text(BLINK_CONFIG)
    argv = ["bench", "latency", "--blink", "--blinks", "3", "--hardware", str(cfg)]
    assert main([*argv, "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "spot seen in 3 of 3 blinks" in printed and "p50 40.00 ms" in printed
    got = json.loads(out.read_text())["blink"]
    assert got["seen"] == 3 and got["frame_interval_ms"] == pytest.approx(40.0)
    assert all(abs(v - 40.0) <= got["frame_interval_ms"] for v in got["latency_ms"]["values"])
