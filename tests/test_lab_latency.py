"""`tvflow bench latency`: stage-by-stage loop latency on the simulated microscope."""

from __future__ import annotations

import json

import pytest
from tvflow._cli import main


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
